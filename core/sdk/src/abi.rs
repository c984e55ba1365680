//! The C ABI between the runtime and a stage plugin.
//!
//! A plugin is a cdylib exporting one symbol, [`ENTRY_SYMBOL`], an `extern "C"` function
//! returning a pointer to a static [`PluginHeader`]. The header's first two fields (magic and
//! ABI version) keep their place in every ABI version, so the host can refuse a plugin built
//! against another ABI before it reads anything else.
//!
//! Ownership: the host owns the configuration text, the error buffers and all message memory;
//! the plugin owns only its stage handle, freed by `destroy`. Everything the header points to
//! is static data of the plugin, valid for as long as the library is loaded (the runtime never
//! unloads plugins). Every function of the table catches panics inside the plugin.
//!
//! Plugin authors do not use this module directly: [`crate::export_stage!`] generates it all.

use core::ffi::c_void;

/// `b"PLIANT\0\x01"` as a big-endian number: the first field of every [`PluginHeader`].
pub const MAGIC: u64 = u64::from_be_bytes(*b"PLIANT\0\x01");
/// The ABI version this SDK speaks. The runtime loads only plugins with the same number.
///
/// History: 1 — `create`, `step`, `destroy`; 2 — adds the lifecycle calls `start` and `stop`;
/// 3 — `create` takes a [`CreateContext`]; 4 — a stage's named values ([`StageDesc::values`],
/// [`TickInfo::values`]); 5 — a stage's events ([`StageDesc::events`], [`TickInfo::events`]).
pub const ABI_VERSION: u32 = 5;

/// The most named values a stage may declare (`Stage::VALUES`).
pub const MAX_VALUES: usize = 16;
/// The most events a stage may declare (`Stage::EVENTS`).
pub const MAX_EVENTS: usize = 32;
/// The most events a stage may say in one step (more are counted, not kept).
pub const EVENTS_PER_STEP: usize = 8;
/// The numbers one event carries.
pub const EVENT_VALUES: usize = 4;

/// One event a stage said in a step ([`crate::Tick::event`]): which of its declared events,
/// and its numbers. Host memory, written by the stage: no allocation.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EventSlot {
    /// Index into the stage's [`StageDesc::events`].
    pub code: u32,
    /// How many of `values` count.
    pub n_values: u32,
    /// The numbers, in the template's order.
    pub values: [f64; EVENT_VALUES],
}

/// `names` as a static table of [`StrRef`]s (for `export_stage!`).
pub const fn str_refs<const N: usize>(names: &[&'static str]) -> [StrRef; N] {
    let mut out = [StrRef::new(""); N];
    let mut k = 0;
    while k < N {
        out[k] = StrRef::new(names[k]);
        k += 1;
    }
    out
}
/// Name of the one symbol a plugin exports (without the trailing NUL).
pub const ENTRY_SYMBOL: &str = "pliant_stage_entry";
/// Version of the SDK crate a plugin was built with.
pub const SDK_VERSION: &str = env!("CARGO_PKG_VERSION");
/// Target triple of the build, for example `x86_64-unknown-linux-gnu`.
pub const TARGET: &str = env!("PLIANT_SDK_TARGET");

/// Type of the exported entry function.
pub type EntryFn = unsafe extern "C" fn() -> *const PluginHeader;

/// A borrowed UTF-8 string: pointer and length.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct StrRef {
    /// First byte.
    pub ptr: *const u8,
    /// Length in bytes.
    pub len: usize,
}

impl StrRef {
    /// Borrows a static string.
    pub const fn new(s: &'static str) -> Self {
        StrRef {
            ptr: s.as_ptr(),
            len: s.len(),
        }
    }
    /// Borrows any string for the duration of a call.
    pub fn borrow(s: &str) -> Self {
        StrRef {
            ptr: s.as_ptr(),
            len: s.len(),
        }
    }
    /// Reads the string back.
    ///
    /// # Safety
    /// `ptr`/`len` must describe live memory. Invalid UTF-8 is replaced, never trusted.
    pub unsafe fn to_string_lossy(&self) -> String {
        if self.ptr.is_null() {
            return String::new();
        }
        // SAFETY: caller guarantees the memory is live.
        let bytes = unsafe { core::slice::from_raw_parts(self.ptr, self.len) };
        String::from_utf8_lossy(bytes).into_owned()
    }
}

/// One input or output port of a stage.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct PortDesc {
    /// Port name, unique among the stage's inputs (or outputs).
    pub name: StrRef,
    /// [`crate::Message::TYPE_ID`] of the port's message type.
    pub type_id: u64,
    /// [`crate::Message::TYPE_NAME`].
    pub type_name: StrRef,
    /// Size of the message in bytes.
    pub size: u32,
    /// Alignment of the message in bytes.
    pub align: u32,
}

impl PortDesc {
    /// Describes a port named `name` carrying `T`.
    pub const fn of<T: crate::Message>(name: &'static str) -> Self {
        PortDesc {
            name: StrRef::new(name),
            type_id: T::TYPE_ID,
            type_name: StrRef::new(T::TYPE_NAME),
            size: core::mem::size_of::<T>() as u32,
            align: core::mem::align_of::<T>() as u32,
        }
    }
}

/// What a stage is: its name, version and ports.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct StageDesc {
    /// Stage (plugin) name.
    pub name: StrRef,
    /// Version of the plugin crate.
    pub version: StrRef,
    /// Input ports.
    pub inputs: *const PortDesc,
    /// Number of input ports.
    pub n_inputs: usize,
    /// Output ports.
    pub outputs: *const PortDesc,
    /// Number of output ports.
    pub n_outputs: usize,
    /// What the stage reads besides its own config (ABI 3): [`USES_ROBOT`] or 0.
    pub uses: u32,
    #[doc(hidden)]
    pub _pad: u32,
    /// Names of the values the stage publishes per tick besides its ports (ABI 4).
    pub values: *const StrRef,
    /// Number of names (at most [`MAX_VALUES`]).
    pub n_values: usize,
    /// The templates of the events the stage says from `step` (ABI 5; see
    /// [`crate::events::render`]).
    pub events: *const StrRef,
    /// Number of templates (at most [`MAX_EVENTS`]).
    pub n_events: usize,
}

/// [`StageDesc::uses`]: the stage reads the pipeline's robot description.
pub const USES_ROBOT: u32 = 1;
/// [`StageDesc::uses`]: the stage reads its config, and the robot description, as flat
/// settings ([`crate::flat`]: one `key = value` line per scalar) instead of RON: for stages in
/// C and C++. An error it reports at line N of that text is about line N's key; the runtime
/// locates the key in the RON text.
pub const USES_FLAT_SETTINGS: u32 = 2;
/// [`StageDesc::uses`]: the stage's ports depend on its config (a stage whose ports a script
/// declares, as a Python stage's class does). Its descriptor's port tables are empty; the
/// plugin also exports [`PORTS_SYMBOL`], a [`PortsFn`] the runtime calls with the stage's
/// config when it plans the stage (and when it admits it in a swap), before `create`.
pub const USES_CONFIG_PORTS: u32 = 4;
/// [`StageDesc::uses`]: the stage may stall the thread it runs on (an interpreter lock, a
/// garbage collector — a Python stage): unless the pipeline file places it, the plan runs it
/// in a process group of its own, named after the stage, so it never delays the loop's process.
pub const USES_OWN_PROCESS: u32 = 8;
/// The function a plugin with [`USES_CONFIG_PORTS`] exports besides [`ENTRY_SYMBOL`].
pub const PORTS_SYMBOL: &str = "pliant_stage_ports";
/// The most inputs, and the most outputs, a [`PortTable`] holds.
pub const MAX_PORTS: usize = 32;

/// Host-owned room for the ports a [`PortsFn`] declares: `capacity` descriptors for inputs and
/// as many for outputs; the plugin fills them and sets the counts. The strings a descriptor
/// points to are the plugin's and must stay valid while the library is loaded.
#[repr(C)]
#[derive(Debug)]
pub struct PortTable {
    /// Room for the input ports.
    pub inputs: *mut PortDesc,
    /// Input ports written (set by the plugin).
    pub n_inputs: usize,
    /// Room for the output ports.
    pub outputs: *mut PortDesc,
    /// Output ports written (set by the plugin).
    pub n_outputs: usize,
    /// Descriptors each of `inputs` and `outputs` has room for ([`MAX_PORTS`]).
    pub capacity: usize,
}

/// `ports(config, context, error, table)`: the ports of the stage `config` describes (see
/// [`USES_CONFIG_PORTS`]); refuses a config as `create` does (the error located in it).
pub type PortsFn = unsafe extern "C" fn(
    config: StrRef,
    context: *const CreateContext,
    error: *mut ErrorBuf,
    ports: *mut PortTable,
) -> Status;

/// What the runtime hands `create` besides the stage's own config (ABI 3).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct CreateContext {
    /// The text of the pipeline's robot description (RON) for a stage that declares
    /// [`USES_ROBOT`]; empty otherwise.
    pub robot: StrRef,
    /// The motion ceilings in force.
    pub limits: crate::limits::MotionLimits,
    /// The pipeline's loop rate [Hz] (what a stage sizes a bus or a buffer by).
    pub rate_hz: f64,
}

// SAFETY: all pointers in these descriptors point to immutable static data.
unsafe impl Sync for StrRef {}
unsafe impl Sync for PortDesc {}
unsafe impl Sync for StageDesc {}
unsafe impl Sync for PluginHeader {}

/// Status returned by every table function.
pub type Status = u32;
/// The call succeeded.
pub const STATUS_OK: Status = 0;
/// The call failed; the error buffer holds the reason.
pub const STATUS_ERROR: Status = 1;
/// The stage panicked; the error buffer holds the panic message.
pub const STATUS_PANIC: Status = 2;

/// Host-owned buffer a plugin writes an error message into.
#[repr(C)]
#[derive(Debug)]
pub struct ErrorBuf {
    /// Start of the buffer.
    pub ptr: *mut u8,
    /// Capacity in bytes.
    pub cap: usize,
    /// Bytes written (set by the plugin).
    pub len: usize,
    /// 1-based line in the configuration text the error refers to, or 0.
    pub line: u32,
    /// 1-based column in the configuration text, or 0.
    pub column: u32,
    /// Which text `line` and `column` refer to: [`ORIGIN_CONFIG`] or [`ORIGIN_ROBOT`] (ABI 3).
    pub origin: u32,
    #[doc(hidden)]
    pub _pad: u32,
}

/// [`ErrorBuf::origin`]: the location is in the stage's configuration text.
pub const ORIGIN_CONFIG: u32 = 0;
/// [`ErrorBuf::origin`]: the location is in the robot description.
pub const ORIGIN_ROBOT: u32 = 1;

impl ErrorBuf {
    /// An empty buffer over host-owned `storage` (the host keeps `storage` alive for the call).
    pub fn over(storage: &mut [u8]) -> ErrorBuf {
        ErrorBuf {
            ptr: storage.as_mut_ptr(),
            cap: storage.len(),
            len: 0,
            line: 0,
            column: 0,
            origin: ORIGIN_CONFIG,
            _pad: 0,
        }
    }

    /// The message the plugin wrote (lossy UTF-8: a plugin's bytes are never trusted).
    ///
    /// # Safety
    /// The buffer's storage must still be alive.
    pub unsafe fn message(&self) -> String {
        // SAFETY: ptr is valid for cap bytes and len ≤ cap is enforced by `write`.
        let bytes = unsafe { core::slice::from_raw_parts(self.ptr, self.len.min(self.cap)) };
        String::from_utf8_lossy(bytes).into_owned()
    }

    /// The 1-based (line, column) in the configuration text, if the plugin gave one.
    pub fn location(&self) -> Option<(u32, u32)> {
        (self.line > 0).then_some((self.line, self.column.max(1)))
    }

    /// Writes `message` (truncated at a character boundary to fit) and a location.
    ///
    /// # Safety
    /// `self.ptr` must be valid for `self.cap` bytes.
    pub unsafe fn write(&mut self, message: &str, line: u32, column: u32) {
        let mut n = message.len().min(self.cap);
        while n > 0 && !message.is_char_boundary(n) {
            n -= 1;
        }
        // SAFETY: n ≤ cap, buffer valid per the contract.
        unsafe { core::ptr::copy_nonoverlapping(message.as_ptr(), self.ptr, n) };
        self.len = n;
        self.line = line;
        self.column = column;
    }
}

/// Facts about the current tick, handed to every `step`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct TickInfo {
    /// Sequence number of this tick, from 1.
    pub seq: u64,
    /// Time of validity of this tick [ns] on the pipeline clock.
    pub stamp_ns: u64,
    /// Nominal period [ns].
    pub period_ns: u64,
    /// Set to non-zero by a stage to ask the runtime to stop after this tick
    /// (for example when a simulated scenario has ended).
    pub stop_request: u32,
    /// Non-zero when the clock is simulated (deterministic, as fast as possible).
    pub simulated: u32,
    /// Where the stage being stepped writes its named values this tick (ABI 4; null when
    /// nobody keeps them, or outside `step`).
    pub values: *mut f64,
    /// How many values `values` holds.
    pub n_values: u32,
    #[doc(hidden)]
    pub _pad: u32,
    /// Where the stage being stepped writes the events it says this tick (ABI 5; null when
    /// nobody takes them, or outside `step`).
    pub events: *mut EventSlot,
    /// How many slots `events` has.
    pub events_cap: u32,
    /// How many events the stage said this step (more than `events_cap`: the rest were
    /// counted, not kept).
    pub events_said: u32,
}

impl TickInfo {
    /// A tick record with no value table.
    pub const fn new(seq: u64, stamp_ns: u64, period_ns: u64, simulated: bool) -> TickInfo {
        TickInfo {
            seq,
            stamp_ns,
            period_ns,
            stop_request: 0,
            simulated: simulated as u32,
            values: core::ptr::null_mut(),
            n_values: 0,
            _pad: 0,
            events: core::ptr::null_mut(),
            events_cap: 0,
            events_said: 0,
        }
    }
}

impl TickInfo {
    /// Nominal period [s].
    pub fn dt(&self) -> f64 {
        self.period_ns as f64 * 1e-9
    }
    /// Time of validity [s].
    pub fn time(&self) -> f64 {
        self.stamp_ns as f64 * 1e-9
    }
    /// Asks the runtime to stop the pipeline after this tick.
    pub fn request_stop(&mut self) {
        self.stop_request = 1;
    }
}

/// How old an input's value is, in ticks.
pub type Staleness = u32;
/// The input has never been written.
pub const NEVER_WRITTEN: Staleness = u32::MAX;

/// One input of a step call.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct InputSlot {
    /// The message (in shared memory, read-only).
    pub data: *const u8,
    /// 0 = written this tick (or, on a feedback edge, on the previous tick);
    /// n = that many ticks older; [`NEVER_WRITTEN`].
    pub staleness: Staleness,
    #[doc(hidden)]
    pub _pad: u32,
}

/// One output of a step call.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct OutputSlot {
    /// Where the message goes (in shared memory; holds last tick's value on entry).
    pub data: *mut u8,
    /// Set to non-zero by the stage when it produced a value this tick.
    pub produced: u32,
    #[doc(hidden)]
    pub _pad: u32,
}

/// `create(config, context, error, handle_out)`: builds a stage from its RON configuration
/// text and what the runtime gives every stage (robot description, motion ceilings).
pub type CreateFn = unsafe extern "C" fn(
    config: StrRef,
    context: *const CreateContext,
    error: *mut ErrorBuf,
    handle: *mut *mut c_void,
) -> Status;
/// `step(handle, tick, inputs, n_inputs, outputs, n_outputs, error)`: one update.
pub type StepFn = unsafe extern "C" fn(
    handle: *mut c_void,
    tick: *mut TickInfo,
    inputs: *const InputSlot,
    n_inputs: usize,
    outputs: *mut OutputSlot,
    n_outputs: usize,
    error: *mut ErrorBuf,
) -> Status;
/// `destroy(handle)`: frees the stage.
pub type DestroyFn = unsafe extern "C" fn(handle: *mut c_void) -> Status;
/// `start(handle, tick, error)`: acquires what the stage needs to run (files, sockets, an
/// enabled drive), once, before its first `step`. `tick` describes the first tick to come.
pub type StartFn = unsafe extern "C" fn(
    handle: *mut c_void,
    tick: *const TickInfo,
    error: *mut ErrorBuf,
) -> Status;
/// `stop(handle, tick, error)`: releases it again, once, after the stage's last `step` (also
/// after a failed start of a later stage, or a signal). `tick` is the last tick that ran.
pub type StopFn = unsafe extern "C" fn(
    handle: *mut c_void,
    tick: *const TickInfo,
    error: *mut ErrorBuf,
) -> Status;

/// The static header a plugin's entry function returns.
#[repr(C)]
#[derive(Debug)]
pub struct PluginHeader {
    /// Always [`MAGIC`].
    pub magic: u64,
    /// [`ABI_VERSION`] of the SDK the plugin was built with.
    pub abi_version: u32,
    /// 1 when the plugin was built with `panic = "unwind"` (required), 0 for `abort`.
    pub panic_unwind: u32,
    /// [`SDK_VERSION`] the plugin was built with.
    pub sdk_version: StrRef,
    /// [`TARGET`] the plugin was built for.
    pub target: StrRef,
    /// The stage's name, version and ports.
    pub desc: *const StageDesc,
    /// See [`CreateFn`].
    pub create: CreateFn,
    /// See [`StepFn`].
    pub step: StepFn,
    /// See [`DestroyFn`].
    pub destroy: DestroyFn,
    /// See [`StartFn`] (ABI 2).
    pub start: StartFn,
    /// See [`StopFn`] (ABI 2).
    pub stop: StopFn,
}
