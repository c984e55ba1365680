//! A plugin built against an ABI version the runtime does not speak (999). Its header is
//! written by hand; the runtime must refuse it by name before calling anything in it.

use pliant_sdk::abi::{MAGIC, PluginHeader, SDK_VERSION, StrRef, TARGET};

mod inner {
    use pliant_sdk::{Probe, Stage, StageError, TickInfo, inputs, outputs};
    inputs! { pub struct In {} }
    outputs! { pub struct Out { sample: Probe } }
    pub struct Never;
    impl Stage for Never {
        type Inputs<'a> = In<'a>;
        type Outputs<'a> = Out<'a>;
        fn create(_: &str) -> Result<Self, StageError> {
            Ok(Never)
        }
        fn step(&mut self, _: &mut TickInfo, _: In<'_>, _: Out<'_>) -> Result<(), StageError> {
            unreachable!("a runtime must not step a plugin of another ABI")
        }
    }
}

static HEADER: PluginHeader = PluginHeader {
    magic: MAGIC,
    abi_version: 999,
    panic_unwind: 1,
    sdk_version: StrRef::new(SDK_VERSION),
    target: StrRef::new(TARGET),
    desc: core::ptr::null(),
    create: pliant_sdk::__glue::create::<inner::Never>,
    step: pliant_sdk::__glue::step::<inner::Never>,
    destroy: pliant_sdk::__glue::destroy::<inner::Never>,
};

/// Entry point with a header of ABI version 999.
#[unsafe(no_mangle)]
pub extern "C" fn pliant_stage_entry() -> *const PluginHeader {
    &HEADER
}
