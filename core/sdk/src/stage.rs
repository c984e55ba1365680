//! The safe side of the ABI: the [`Stage`] trait, typed ports and the glue that exports them.

use core::ffi::c_void;
use core::marker::PhantomData;
use std::panic::{AssertUnwindSafe, catch_unwind};

use crate::abi::{
    ErrorBuf, InputSlot, NEVER_WRITTEN, OutputSlot, PortDesc, STATUS_ERROR, STATUS_OK,
    STATUS_PANIC, Staleness, Status, StrRef, TickInfo,
};

/// The tick a stage is called for: its number, its time of validity and the period.
///
/// A view of the ABI's [`TickInfo`] (same memory, no copy) with the operations an author
/// needs; times are in seconds unless the name says otherwise.
#[repr(transparent)]
#[derive(Clone, Copy, Debug, Default)]
pub struct Tick(TickInfo);

impl Tick {
    /// A tick for tests and tools: number `seq` (from 1), period `period_s`, time of validity
    /// `seq · period`, on the simulated clock.
    pub fn simulated(seq: u64, period_s: f64) -> Tick {
        let period_ns = (period_s * 1e9).round() as u64;
        Tick(TickInfo::new(seq, seq * period_ns, period_ns, true))
    }
    /// The next tick of a simulated clock: one period later, no stop asked.
    pub fn next(&self) -> Tick {
        let seq = self.0.seq + 1;
        Tick(TickInfo {
            seq,
            stamp_ns: seq * self.0.period_ns,
            stop_request: 0,
            ..self.0
        })
    }
    /// Views the ABI's tick record.
    pub fn from_info(info: &TickInfo) -> &Tick {
        // SAFETY: repr(transparent) over TickInfo.
        unsafe { &*(info as *const TickInfo).cast::<Tick>() }
    }
    /// Views the ABI's tick record, mutably (a stage may ask to stop).
    pub fn from_info_mut(info: &mut TickInfo) -> &mut Tick {
        // SAFETY: repr(transparent) over TickInfo.
        unsafe { &mut *(info as *mut TickInfo).cast::<Tick>() }
    }
    /// The ABI record behind this view.
    pub fn info(&self) -> &TickInfo {
        &self.0
    }
    /// Sets named value `k` (an index into [`Stage::VALUES`]) for this tick: what the stage
    /// is doing inside (a damping, a gain, a residual), recorded as the channel
    /// `/<stage>/values`, shown by `pliant echo STAGE.values`. A store into host memory: no
    /// allocation, nothing at all when the value table is absent (outside `step`).
    #[inline]
    pub fn set_value(&mut self, k: usize, value: f64) {
        if k < self.0.n_values as usize && !self.0.values.is_null() {
            // SAFETY: the host points `values` at `n_values` f64s for the length of the step.
            unsafe { *self.0.values.add(k) = value };
        }
    }
    /// Says event `k` (an index into [`Stage::EVENTS`]) with its numbers, for the runtime
    /// to say with the stage's name — off the tick, a stage failing the same way every tick
    /// thinned to its first five and then every power of two — and to keep in the run's
    /// summary. A store into host memory: no allocation, no system call; nothing outside
    /// `step`. At most [`crate::abi::EVENTS_PER_STEP`] per step are kept (the rest are
    /// counted), at most [`crate::abi::EVENT_VALUES`] numbers each.
    #[inline]
    pub fn event(&mut self, k: usize, values: &[f64]) {
        if self.0.events.is_null() {
            return;
        }
        let said = self.0.events_said as usize;
        self.0.events_said = self.0.events_said.saturating_add(1);
        if said < self.0.events_cap as usize {
            let n = values.len().min(crate::abi::EVENT_VALUES);
            let mut slot = crate::abi::EventSlot {
                code: k as u32,
                n_values: n as u32,
                values: [0.0; crate::abi::EVENT_VALUES],
            };
            slot.values[..n].copy_from_slice(&values[..n]);
            // SAFETY: the host points `events` at `events_cap` slots for the step.
            unsafe { *self.0.events.add(said) = slot };
        }
    }
    /// Sequence number of this tick, from 1 (0 in `start`: no tick has run yet).
    pub fn seq(&self) -> u64 {
        self.0.seq
    }
    /// Time of validity [s] on the pipeline clock.
    pub fn time(&self) -> f64 {
        self.0.time()
    }
    /// Time of validity [ns] on the pipeline clock.
    pub fn stamp_ns(&self) -> u64 {
        self.0.stamp_ns
    }
    /// Nominal period [s].
    pub fn dt(&self) -> f64 {
        self.0.dt()
    }
    /// Nominal period [ns].
    pub fn period_ns(&self) -> u64 {
        self.0.period_ns
    }
    /// Nominal rate [Hz].
    pub fn rate_hz(&self) -> f64 {
        1e9 / self.0.period_ns.max(1) as f64
    }
    /// True when the clock is simulated (deterministic, as fast as possible): a stage must
    /// not read the wall clock then.
    pub fn is_simulated(&self) -> bool {
        self.0.simulated != 0
    }
    /// Asks the runtime to stop the pipeline after this tick (for example when a simulated
    /// scenario has ended).
    pub fn request_stop(&mut self) {
        self.0.request_stop();
    }
    /// Whether a stage asked to stop during this tick.
    pub fn stop_requested(&self) -> bool {
        self.0.stop_request != 0
    }
}
use crate::limits::MotionLimits;
use crate::msg::Message;

/// Why a stage could not be created or could not step.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StageError {
    /// What went wrong and, where possible, what to do about it.
    pub message: String,
    /// 1-based line and column in the text `origin` names, when the error is about it.
    pub location: Option<(u32, u32)>,
    /// Which text `location` is in: the stage's config or the robot description.
    pub origin: Origin,
}

/// Which text a [`StageError`]'s location refers to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Origin {
    /// The stage's `config: (…)` in the pipeline file.
    #[default]
    Config,
    /// The pipeline's robot description (the file its `robot:` names).
    Robot,
}

impl StageError {
    /// An error with a message and no location.
    pub fn new(message: impl Into<String>) -> Self {
        StageError {
            message: message.into(),
            location: None,
            origin: Origin::Config,
        }
    }
}

/// What the runtime gives a stage's [`Stage::create`] besides its own config: the motion
/// ceilings in force and, for a stage that declares [`Stage::USES_ROBOT`], the pipeline's robot
/// description.
#[derive(Clone, Copy, Debug)]
pub struct Context<'a> {
    pub(crate) robot: Option<&'a str>,
    pub(crate) limits: MotionLimits,
    pub(crate) rate_hz: f64,
}

impl<'a> Context<'a> {
    /// A context with the given robot description text and ceilings (what the runtime builds;
    /// tests use it through [`crate::testing::TestStage::create_in`]).
    pub fn new(robot: Option<&'a str>, limits: MotionLimits) -> Self {
        Context {
            robot,
            limits,
            rate_hz: 1000.0,
        }
    }

    /// The same context for a pipeline running at `rate_hz` (default 1 kHz).
    pub fn at_rate(self, rate_hz: f64) -> Self {
        Context { rate_hz, ..self }
    }

    /// The pipeline's loop rate [Hz]: what a stage checks a bus budget or sizes a buffer by.
    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    /// The motion ceilings in force (the defaults, or the pipeline's `limits:` block).
    pub fn limits(&self) -> &MotionLimits {
        &self.limits
    }

    /// The robot description's text, for a stage that declares [`Stage::USES_ROBOT`].
    pub fn robot_text(&self) -> Result<&'a str, StageError> {
        self.robot.ok_or_else(|| StageError::new(
            "this stage reads the robot description, and the pipeline names none; add `robot: \"robots/thesis_arm.ron\"` to the pipeline",
        ))
    }

    /// The robot description, parsed as `T`; an error is located in the robot file.
    pub fn robot<T: serde::de::DeserializeOwned>(&self) -> Result<T, StageError> {
        parse_robot(self.robot_text()?)
    }
}

impl core::fmt::Display for StageError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for StageError {}

impl From<String> for StageError {
    fn from(message: String) -> Self {
        StageError::new(message)
    }
}

impl From<&str> for StageError {
    fn from(message: &str) -> Self {
        StageError::new(message)
    }
}

/// Parses a stage's RON configuration, keeping the position of any error so the runtime can
/// point at the right line of `pipeline.ron`.
pub fn parse_config<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, StageError> {
    ron::Options::default()
        .from_str(text)
        .map_err(|e: ron::error::SpannedError| StageError {
            message: e.code.to_string(),
            location: Some((e.span.start.line as u32, e.span.start.col as u32)),
            origin: Origin::Config,
        })
}

/// Parses a robot description's text as `T`, like [`parse_config`], with the error located in
/// the robot file ([`Origin::Robot`]).
pub fn parse_robot<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, StageError> {
    parse_config::<T>(text).map_err(|e| StageError {
        origin: Origin::Robot,
        ..e
    })
}

/// A pipeline stage: typed input and output ports, its own state, and one update.
///
/// Declare the port structs with [`crate::inputs!`] and [`crate::outputs!`] and export the
/// stage with [`crate::export_stage!`]. The lifecycle, driven by the runtime:
///
/// 1. [`Stage::create`] once, with the stage's `config` from `pipeline.ron` — parse and
///    validate only: `pliant check` creates stages too, so create must not touch the world;
/// 2. [`Stage::start`] once before the first tick, in wiring order (open files and sockets,
///    enable a drive); an error stops the stages already started and ends the run, naming
///    this stage;
/// 3. [`Stage::step`] once per tick, in wiring order;
/// 4. [`Stage::stop`] once after the last tick, in reverse wiring order — also after Ctrl-C,
///    SIGTERM, a failed start of a later stage, or when the stage is swapped out while the
///    pipeline runs. Only a started stage is stopped.
///
/// A panic in any of them is caught inside the plugin and reported with the stage's name.
///
/// A stage is [`Send`]: the runtime may create and start it on one thread (a live swap's
/// helper) and step it on another (the tick thread), one thread at a time. A stage holding
/// an `Rc`, a `RefCell` shared with another value, or a raw pointer does not compile; hold an
/// `Arc`, a `Mutex`, or plain owned data instead:
///
/// ```compile_fail
/// use pliant_sdk::{Context, Stage, StageError, Tick};
/// pliant_sdk::inputs! { pub struct NoInputs {} }
/// pliant_sdk::outputs! { pub struct NoOutputs {} }
/// struct Counter(std::rc::Rc<u64>); // not Send
/// impl Stage for Counter {
///     type Inputs<'a> = NoInputs<'a>;
///     type Outputs<'a> = NoOutputs<'a>;
///     fn create(_: &str, _: &Context<'_>) -> Result<Self, StageError> {
///         Ok(Counter(std::rc::Rc::new(0)))
///     }
///     fn step(&mut self, _: &mut Tick, _: NoInputs<'_>, _: NoOutputs<'_>) -> Result<(), StageError> {
///         Ok(())
///     }
/// }
/// ```
///
/// The same stage with an `Arc` compiles:
///
/// ```
/// use pliant_sdk::{Context, Stage, StageError, Tick};
/// pliant_sdk::inputs! { pub struct NoInputs {} }
/// pliant_sdk::outputs! { pub struct NoOutputs {} }
/// struct Counter(std::sync::Arc<u64>);
/// impl Stage for Counter {
///     type Inputs<'a> = NoInputs<'a>;
///     type Outputs<'a> = NoOutputs<'a>;
///     fn create(_: &str, _: &Context<'_>) -> Result<Self, StageError> {
///         Ok(Counter(std::sync::Arc::new(0)))
///     }
///     fn step(&mut self, _: &mut Tick, _: NoInputs<'_>, _: NoOutputs<'_>) -> Result<(), StageError> {
///         Ok(())
///     }
/// }
/// ```
pub trait Stage: Sized + Send + 'static {
    /// The input ports, declared with [`crate::inputs!`].
    type Inputs<'a>: InputSet<'a>;
    /// The output ports, declared with [`crate::outputs!`].
    type Outputs<'a>: OutputSet<'a>;
    /// True for a stage that reads the pipeline's robot description
    /// ([`Context::robot`]); the runtime hands it only to such stages, and refuses a pipeline
    /// that has none. Default: false.
    const USES_ROBOT: bool = false;
    /// Names of the values the stage publishes each tick besides its ports, with their unit in
    /// the name (`"damping_n_s_per_m"`): set with [`Tick::set_value`], by index. They do not
    /// count in the swap's port check. At most [`crate::abi::MAX_VALUES`]. Default: none.
    const VALUES: &'static [&'static str] = &[];
    /// What the stage says from `step` besides failing, each a template whose `{}` take the
    /// numbers given to [`Tick::event`] in order (`{x}`: an integer in hexadecimal, `{n}`:
    /// 1-based, for a joint or node index given 0-based) — for example
    /// `"every drive holds: θ{n} sent an emergency, error code {x}"`. Never `eprintln!` from
    /// `step`: that formats and writes on the tick. At most [`crate::abi::MAX_EVENTS`].
    /// Default: none.
    const EVENTS: &'static [&'static str] = &[];
    /// Builds the stage from its RON configuration text (`()` when the file gives none) and
    /// the [`Context`]: parse and check every setting (see [`crate::Fields`]), touch nothing.
    fn create(config: &str, context: &Context<'_>) -> Result<Self, StageError>;
    /// Acquires what the stage needs to run. `tick` describes the first tick to come
    /// (`seq() == 0`; period and clock as they will be). A thread started here (a writer, a
    /// device's reader) runs off the CPU a pinned loop runs on, at the normal priority: start
    /// threads here rather than in `create`. Default: nothing to do.
    fn start(&mut self, tick: &Tick) -> Result<(), StageError> {
        let _ = tick;
        Ok(())
    }
    /// One update. Outputs not written keep last tick's value and are marked stale; an error
    /// marks every output of this tick stale and is reported with the stage's name.
    fn step(
        &mut self,
        tick: &mut Tick,
        inputs: Self::Inputs<'_>,
        outputs: Self::Outputs<'_>,
    ) -> Result<(), StageError>;
    /// Releases what [`Stage::start`] acquired (flush and close files, disable a drive).
    /// `tick` is the last tick that ran. An error is reported with the stage's name; the
    /// other stages are stopped regardless. Default: nothing to do.
    fn stop(&mut self, tick: &Tick) -> Result<(), StageError> {
        let _ = tick;
        Ok(())
    }
}

/// A typed, read-only input port for one step.
pub struct Input<'a, T: Message> {
    value: &'a T,
    staleness: Staleness,
}

impl<'a, T: Message> Input<'a, T> {
    /// Binds a slot.
    ///
    /// # Safety
    /// `slot.data` must point to a live, aligned `T` for `'a`.
    #[doc(hidden)]
    pub unsafe fn bind(slot: &'a InputSlot) -> Self {
        // SAFETY: per contract.
        Input {
            value: unsafe { &*slot.data.cast::<T>() },
            staleness: slot.staleness,
        }
    }
    /// The latest value, whatever its age (check [`Input::staleness`]).
    pub fn get(&self) -> &'a T {
        self.value
    }
    /// The value if it was written this tick (or, for a feedback edge, on the previous tick).
    pub fn fresh(&self) -> Option<&'a T> {
        (self.staleness == 0).then_some(self.value)
    }
    /// The latest value if it was ever written, whatever its age (see [`Input::staleness`]).
    pub fn latest(&self) -> Option<&'a T> {
        (self.staleness != NEVER_WRITTEN).then_some(self.value)
    }
    /// Ticks since the value was written: 0 = fresh; `None` = never written.
    pub fn staleness(&self) -> Option<u32> {
        (self.staleness != NEVER_WRITTEN).then_some(self.staleness)
    }
    /// True when the value was written this tick (see [`Input::fresh`]).
    pub fn is_fresh(&self) -> bool {
        self.staleness == 0
    }
}

/// A typed output port for one step, pointing straight into shared memory.
pub struct Output<'a, T: Message> {
    slot: &'a mut OutputSlot,
    _type: PhantomData<T>,
}

impl<'a, T: Message> Output<'a, T> {
    /// Binds a slot.
    ///
    /// # Safety
    /// `slot.data` must point to a live, aligned `T` for `'a`.
    #[doc(hidden)]
    pub unsafe fn bind(slot: &'a mut OutputSlot) -> Self {
        Output {
            slot,
            _type: PhantomData,
        }
    }
    /// Publishes `value` for this tick (the runtime stamps its header).
    pub fn put(&mut self, value: T) {
        // SAFETY: data points to a live T (bind contract).
        unsafe { self.slot.data.cast::<T>().write(value) };
        self.slot.produced = 1;
    }
    /// Edits the value in place (it starts as last tick's value) and publishes it.
    pub fn get_mut(&mut self) -> &mut T {
        self.slot.produced = 1;
        // SAFETY: data points to a live T (bind contract).
        unsafe { &mut *self.slot.data.cast::<T>() }
    }
    /// The value as it stands: last tick's, until written.
    pub fn current(&self) -> &T {
        // SAFETY: data points to a live T (bind contract).
        unsafe { &*self.slot.data.cast::<T>() }
    }
}

/// A struct of [`Input`] ports; generated by [`crate::inputs!`].
///
/// # Safety
/// `PORTS` must list the fields in order with their message types; `bind` must bind them.
pub unsafe trait InputSet<'a>: Sized {
    /// One descriptor per field, in declaration order.
    const PORTS: &'static [PortDesc];
    /// Binds the slots (exactly `PORTS.len()` of them).
    ///
    /// # Safety
    /// Each slot must point to a live message of the declared type.
    unsafe fn bind(slots: &'a [InputSlot]) -> Self;
}

/// A struct of [`Output`] ports; generated by [`crate::outputs!`].
///
/// # Safety
/// `PORTS` must list the fields in order with their message types; `bind` must bind them.
pub unsafe trait OutputSet<'a>: Sized {
    /// One descriptor per field, in declaration order.
    const PORTS: &'static [PortDesc];
    /// Binds the slots (exactly `PORTS.len()` of them).
    ///
    /// # Safety
    /// Each slot must point to a live message of the declared type.
    unsafe fn bind(slots: &'a mut [OutputSlot]) -> Self;
}

/// Declares a stage's input ports as a struct of [`Input`]s.
///
/// ```
/// pliant_sdk::inputs! {
///     /// What the calibration stage reads.
///     pub struct CalibrationInputs { counts: pliant_sdk::RawCounts }
/// }
/// ```
#[macro_export]
macro_rules! inputs {
    ($(#[$meta:meta])* $vis:vis struct $name:ident { $($(#[$fmeta:meta])* $field:ident : $ty:ty),* $(,)? }) => {
        $(#[$meta])*
        $vis struct $name<'a> {
            $($(#[$fmeta])* pub $field: $crate::Input<'a, $ty>,)*
            #[doc(hidden)]
            pub _life: ::core::marker::PhantomData<&'a ()>,
        }
        // SAFETY: PORTS and bind follow the field order.
        unsafe impl<'a> $crate::InputSet<'a> for $name<'a> {
            const PORTS: &'static [$crate::abi::PortDesc] =
                &[$($crate::abi::PortDesc::of::<$ty>(stringify!($field))),*];
            #[allow(unused_variables, unused_mut)]
            unsafe fn bind(slots: &'a [$crate::abi::InputSlot]) -> Self {
                let mut slots = slots.iter();
                $name {
                    // SAFETY: the host passes PORTS.len() slots of the declared types.
                    $($field: unsafe { $crate::Input::bind(slots.next().expect("host passed too few inputs")) },)*
                    _life: ::core::marker::PhantomData,
                }
            }
        }
    };
}

/// Declares a stage's output ports as a struct of [`Output`]s.
///
/// ```
/// pliant_sdk::outputs! {
///     /// What the calibration stage writes.
///     pub struct CalibrationOutputs { wrench: pliant_sdk::Wrench }
/// }
/// ```
#[macro_export]
macro_rules! outputs {
    ($(#[$meta:meta])* $vis:vis struct $name:ident { $($(#[$fmeta:meta])* $field:ident : $ty:ty),* $(,)? }) => {
        $(#[$meta])*
        $vis struct $name<'a> {
            $($(#[$fmeta])* pub $field: $crate::Output<'a, $ty>,)*
            #[doc(hidden)]
            pub _life: ::core::marker::PhantomData<&'a ()>,
        }
        // SAFETY: PORTS and bind follow the field order.
        unsafe impl<'a> $crate::OutputSet<'a> for $name<'a> {
            const PORTS: &'static [$crate::abi::PortDesc] =
                &[$($crate::abi::PortDesc::of::<$ty>(stringify!($field))),*];
            #[allow(unused_variables, unused_mut)]
            unsafe fn bind(slots: &'a mut [$crate::abi::OutputSlot]) -> Self {
                let mut slots = slots.iter_mut();
                $name {
                    // SAFETY: the host passes PORTS.len() slots of the declared types.
                    $($field: unsafe { $crate::Output::bind(slots.next().expect("host passed too few outputs")) },)*
                    _life: ::core::marker::PhantomData,
                }
            }
        }
    };
}

/// Exports a [`Stage`] as a pliant plugin: `export_stage!(MyStage, "my_stage");`
///
/// Generates the static [`crate::abi::PluginHeader`] and the `pliant_stage_entry` symbol.
/// The crate must be a `cdylib` built with `panic = "unwind"` (the default).
#[macro_export]
macro_rules! export_stage {
    ($stage:ty, $name:expr) => {
        const _: () = {
            static DESC: $crate::abi::StageDesc = $crate::abi::StageDesc {
                name: $crate::abi::StrRef::new($name),
                version: $crate::abi::StrRef::new(env!("CARGO_PKG_VERSION")),
                inputs:
                    <<$stage as $crate::Stage>::Inputs<'static> as $crate::InputSet<'static>>::PORTS
                        .as_ptr(),
                n_inputs: <<$stage as $crate::Stage>::Inputs<'static> as $crate::InputSet<
                    'static,
                >>::PORTS
                    .len(),
                outputs: <<$stage as $crate::Stage>::Outputs<'static> as $crate::OutputSet<
                    'static,
                >>::PORTS
                    .as_ptr(),
                n_outputs: <<$stage as $crate::Stage>::Outputs<'static> as $crate::OutputSet<
                    'static,
                >>::PORTS
                    .len(),
                uses: if <$stage as $crate::Stage>::USES_ROBOT {
                    $crate::abi::USES_ROBOT
                } else {
                    0
                },
                _pad: 0,
                values: VALUE_NAMES.as_ptr(),
                n_values: N_VALUES,
                events: EVENT_TEMPLATES.as_ptr(),
                n_events: N_EVENTS,
            };
            const N_EVENTS: usize = <$stage as $crate::Stage>::EVENTS.len();
            static EVENT_TEMPLATES: [$crate::abi::StrRef; N_EVENTS] =
                $crate::abi::str_refs::<N_EVENTS>(<$stage as $crate::Stage>::EVENTS);
            const N_VALUES: usize = <$stage as $crate::Stage>::VALUES.len();
            static VALUE_NAMES: [$crate::abi::StrRef; N_VALUES] =
                $crate::abi::str_refs::<N_VALUES>(<$stage as $crate::Stage>::VALUES);
            static HEADER: $crate::abi::PluginHeader = $crate::abi::PluginHeader {
                magic: $crate::abi::MAGIC,
                abi_version: $crate::abi::ABI_VERSION,
                panic_unwind: cfg!(panic = "unwind") as u32,
                sdk_version: $crate::abi::StrRef::new($crate::abi::SDK_VERSION),
                target: $crate::abi::StrRef::new($crate::abi::TARGET),
                desc: &DESC,
                create: $crate::__glue::create::<$stage>,
                step: $crate::__glue::step::<$stage>,
                destroy: $crate::__glue::destroy::<$stage>,
                start: $crate::__glue::start::<$stage>,
                stop: $crate::__glue::stop::<$stage>,
            };
            /// The pliant plugin entry point.
            #[unsafe(no_mangle)]
            pub extern "C" fn pliant_stage_entry() -> *const $crate::abi::PluginHeader {
                &HEADER
            }
        };
    };
}

std::thread_local! {
    /// Where the last panic on this thread happened, recorded by the plugin's panic hook.
    static PANIC_LOCATION: core::cell::RefCell<Option<String>> = const { core::cell::RefCell::new(None) };
    /// True while the runtime's call into the stage runs on this thread.
    static IN_STAGE_CALL: core::cell::Cell<bool> = const { core::cell::Cell::new(false) };
}

/// Replaces this plugin's panic hook (each cdylib has its own std, so the host's hook is not
/// touched) with one that records the location instead of printing: the runtime reports the
/// panic once, with the stage's name.
fn install_panic_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if IN_STAGE_CALL.with(|c| c.get()) {
                let loc = info
                    .location()
                    .map(|l| format!("{}:{}:{}", l.file(), l.line(), l.column()));
                PANIC_LOCATION.with(|p| *p.borrow_mut() = loc);
            } else {
                // Not a stage call (a test's own assertion, a thread of the plugin): as before.
                previous(info);
            }
        }));
    });
}

/// Runs `f` as a stage call: a panic in it is recorded, not printed, and returned as Err.
fn guarded<R>(f: impl FnOnce() -> R) -> std::thread::Result<R> {
    install_panic_hook();
    IN_STAGE_CALL.with(|c| c.set(true));
    let r = catch_unwind(AssertUnwindSafe(f));
    IN_STAGE_CALL.with(|c| c.set(false));
    r
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    let text = if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(no message)".to_string()
    };
    match PANIC_LOCATION.with(|p| p.borrow_mut().take()) {
        Some(loc) => format!("panicked at {loc}: {text}"),
        None => format!("panicked: {text}"),
    }
}

/// The generic `extern "C"` functions behind [`export_stage!`]. Every one catches panics.
#[doc(hidden)]
pub mod __glue {
    use super::*;

    /// The plugin header of stage `S` for a host that links the stage into its own binary
    /// instead of loading a library (the runtime's unit tests): the same table
    /// [`export_stage!`] exports, built at run time and leaked (it lives as long as the
    /// process, like a loaded plugin).
    pub fn static_header<S: Stage>(
        name: &'static str,
        version: &'static str,
    ) -> &'static crate::abi::PluginHeader {
        let inputs = <S::Inputs<'static> as InputSet<'static>>::PORTS;
        let outputs = <S::Outputs<'static> as OutputSet<'static>>::PORTS;
        let desc: &'static crate::abi::StageDesc = Box::leak(Box::new(crate::abi::StageDesc {
            name: StrRef::new(name),
            version: StrRef::new(version),
            inputs: inputs.as_ptr(),
            n_inputs: inputs.len(),
            outputs: outputs.as_ptr(),
            n_outputs: outputs.len(),
            uses: if S::USES_ROBOT {
                crate::abi::USES_ROBOT
            } else {
                0
            },
            _pad: 0,
            values: Box::leak(
                S::VALUES
                    .iter()
                    .map(|n| StrRef::new(n))
                    .collect::<Vec<_>>()
                    .into_boxed_slice(),
            )
            .as_ptr(),
            n_values: S::VALUES.len(),
            events: Box::leak(
                S::EVENTS
                    .iter()
                    .map(|n| StrRef::new(n))
                    .collect::<Vec<_>>()
                    .into_boxed_slice(),
            )
            .as_ptr(),
            n_events: S::EVENTS.len(),
        }));
        Box::leak(Box::new(crate::abi::PluginHeader {
            magic: crate::abi::MAGIC,
            abi_version: crate::abi::ABI_VERSION,
            panic_unwind: cfg!(panic = "unwind") as u32,
            sdk_version: StrRef::new(crate::abi::SDK_VERSION),
            target: StrRef::new(crate::abi::TARGET),
            desc,
            create: create::<S>,
            step: step::<S>,
            destroy: destroy::<S>,
            start: start::<S>,
            stop: stop::<S>,
        }))
    }

    /// # Safety
    /// Called by the runtime only, with a valid config string, error buffer and out pointer.
    pub unsafe extern "C" fn create<S: Stage>(
        config: StrRef,
        context: *const crate::abi::CreateContext,
        error: *mut ErrorBuf,
        handle: *mut *mut c_void,
    ) -> Status {
        let result = guarded(|| {
            // SAFETY: the host passes live UTF-8 strings and a live context.
            let (text, robot, limits) = unsafe {
                let c = &*context;
                (
                    config.to_string_lossy(),
                    c.robot.to_string_lossy(),
                    c.limits,
                )
            };
            let robot = (S::USES_ROBOT && !robot.is_empty()).then_some(robot.as_str());
            // SAFETY: as above.
            let rate_hz = unsafe { (*context).rate_hz };
            S::create(&text, &Context::new(robot, limits).at_rate(rate_hz))
        });
        // SAFETY: host-owned buffers valid for the call.
        unsafe {
            match result {
                Ok(Ok(stage)) => {
                    *handle = Box::into_raw(Box::new(stage)).cast();
                    STATUS_OK
                }
                Ok(Err(e)) => {
                    let (line, col) = e.location.unwrap_or((0, 0));
                    (*error).write(&e.message, line, col);
                    (*error).origin = match e.origin {
                        Origin::Config => crate::abi::ORIGIN_CONFIG,
                        Origin::Robot => crate::abi::ORIGIN_ROBOT,
                    };
                    STATUS_ERROR
                }
                Err(payload) => {
                    (*error).write(&panic_message(&*payload), 0, 0);
                    STATUS_PANIC
                }
            }
        }
    }

    /// # Safety
    /// Called by the runtime only, with a handle from `create` and slots matching the ports.
    pub unsafe extern "C" fn step<S: Stage>(
        handle: *mut c_void,
        tick: *mut TickInfo,
        inputs: *const InputSlot,
        n_inputs: usize,
        outputs: *mut OutputSlot,
        n_outputs: usize,
        error: *mut ErrorBuf,
    ) -> Status {
        let result = guarded(|| {
            // SAFETY: the host passes the handle from create and slot arrays of the stated length.
            unsafe {
                let stage = &mut *handle.cast::<S>();
                let inputs = core::slice::from_raw_parts(inputs, n_inputs);
                let outputs = core::slice::from_raw_parts_mut(outputs, n_outputs);
                stage.step(
                    Tick::from_info_mut(&mut *tick),
                    S::Inputs::bind(inputs),
                    S::Outputs::bind(outputs),
                )
            }
        });
        // SAFETY: host-owned buffer valid for the call.
        unsafe { status_of(result, error) }
    }

    /// Writes the outcome of a call that returns `Result<(), StageError>` into the status
    /// and error buffer.
    ///
    /// # Safety
    /// `error` must be a live host-owned buffer.
    unsafe fn status_of(
        result: std::thread::Result<Result<(), StageError>>,
        error: *mut ErrorBuf,
    ) -> Status {
        // SAFETY: per the contract.
        unsafe {
            match result {
                Ok(Ok(())) => STATUS_OK,
                Ok(Err(e)) => {
                    (*error).write(&e.message, 0, 0);
                    STATUS_ERROR
                }
                Err(payload) => {
                    (*error).write(&panic_message(&*payload), 0, 0);
                    STATUS_PANIC
                }
            }
        }
    }

    /// # Safety
    /// Called by the runtime only, once, with a handle from `create` and a valid tick.
    pub unsafe extern "C" fn start<S: Stage>(
        handle: *mut c_void,
        tick: *const TickInfo,
        error: *mut ErrorBuf,
    ) -> Status {
        // SAFETY: per the contract.
        unsafe { lifecycle(handle, tick, error, S::start) }
    }

    /// # Safety
    /// Called by the runtime only, once after a successful `start`, with a valid tick.
    pub unsafe extern "C" fn stop<S: Stage>(
        handle: *mut c_void,
        tick: *const TickInfo,
        error: *mut ErrorBuf,
    ) -> Status {
        // SAFETY: per the contract.
        unsafe { lifecycle(handle, tick, error, S::stop) }
    }

    /// One lifecycle call (`start` or `stop`) of stage `S`, guarded.
    ///
    /// # Safety
    /// `handle` comes from `create`; `tick` and `error` are live host memory.
    unsafe fn lifecycle<S: Stage>(
        handle: *mut c_void,
        tick: *const TickInfo,
        error: *mut ErrorBuf,
        call: fn(&mut S, &Tick) -> Result<(), StageError>,
    ) -> Status {
        // SAFETY: the host passes the handle from create and a live tick.
        let result = guarded(|| unsafe { call(&mut *handle.cast::<S>(), Tick::from_info(&*tick)) });
        // SAFETY: host-owned buffer valid for the call.
        unsafe { status_of(result, error) }
    }

    /// # Safety
    /// Called by the runtime only, once, with a handle from `create`.
    pub unsafe extern "C" fn destroy<S: Stage>(handle: *mut c_void) -> Status {
        let result = guarded(|| {
            // SAFETY: handle came from Box::into_raw in create.
            drop(unsafe { Box::from_raw(handle.cast::<S>()) });
        });
        if result.is_ok() {
            STATUS_OK
        } else {
            STATUS_PANIC
        }
    }
}
