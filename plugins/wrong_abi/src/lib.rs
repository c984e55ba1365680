//! A plugin as the SDK of ABI version 1 built it (before the lifecycle calls `start` and
//! `stop` existed). Its header is written by hand in the version-1 layout; the runtime must
//! refuse it by name, telling the user to rebuild it against the current SDK, before calling
//! anything in it.

use core::ffi::c_void;

use pliant_sdk::abi::{
    DestroyFn, MAGIC, SDK_VERSION, STATUS_ERROR, StageDesc, Status, StepFn, StrRef, TARGET,
};

/// The header of ABI version 1, field for field.
#[repr(C)]
pub struct PluginHeaderV1 {
    magic: u64,
    abi_version: u32,
    panic_unwind: u32,
    sdk_version: StrRef,
    target: StrRef,
    desc: *const StageDesc,
    create: CreateFnV1,
    step: StepFn,
    destroy: DestroyFn,
}

/// ABI 1's `create`: no context argument.
type CreateFnV1 =
    unsafe extern "C" fn(StrRef, *mut pliant_sdk::abi::ErrorBuf, *mut *mut c_void) -> Status;

// SAFETY: static, immutable data.
unsafe impl Sync for PluginHeaderV1 {}

unsafe extern "C" fn create(
    _: StrRef,
    _: *mut pliant_sdk::abi::ErrorBuf,
    _: *mut *mut c_void,
) -> Status {
    unreachable!("a runtime must not call into a plugin of another ABI")
}
unsafe extern "C" fn step(
    _: *mut c_void,
    _: *mut pliant_sdk::abi::TickInfo,
    _: *const pliant_sdk::abi::InputSlot,
    _: usize,
    _: *mut pliant_sdk::abi::OutputSlot,
    _: usize,
    _: *mut pliant_sdk::abi::ErrorBuf,
) -> Status {
    STATUS_ERROR
}
unsafe extern "C" fn destroy(_: *mut c_void) -> Status {
    STATUS_ERROR
}

static HEADER: PluginHeaderV1 = PluginHeaderV1 {
    magic: MAGIC,
    abi_version: 1,
    panic_unwind: 1,
    sdk_version: StrRef::new(SDK_VERSION),
    target: StrRef::new(TARGET),
    desc: core::ptr::null(),
    create,
    step,
    destroy,
};

/// Entry point with a header of ABI version 1.
#[unsafe(no_mangle)]
pub extern "C" fn pliant_stage_entry() -> *const PluginHeaderV1 {
    &HEADER
}
