//! Unit-testing a stage without the runtime: [`TestStage`] creates and starts a stage through
//! the same C ABI glue the runtime calls, owns its message memory, and steps it with inputs
//! you set by port name. Dropping it stops the stage (if started) and destroys it.
//!
//! ```
//! # use pliant_sdk::{testing::TestStage, Probe, Tick};
//! # pliant_sdk::inputs! { pub struct In { input: Probe } }
//! # pliant_sdk::outputs! { pub struct Out { output: Probe } }
//! # struct Double;
//! # impl pliant_sdk::Stage for Double {
//! #     type Inputs<'a> = In<'a>; type Outputs<'a> = Out<'a>;
//! #     fn create(_: &str, _: &pliant_sdk::Context) -> Result<Self, pliant_sdk::StageError> { Ok(Double) }
//! #     fn step(&mut self, _: &mut Tick, i: In<'_>, mut o: Out<'_>) -> Result<(), pliant_sdk::StageError> {
//! #         let mut p = *i.input.get(); p.value[0] *= 2.0; o.output.put(p); Ok(())
//! #     }
//! # }
//! let mut t = TestStage::<Double>::new("()").unwrap();
//! t.set_input("input", Probe { value: [1.5, 0.0, 0.0, 0.0, 0.0, 0.0], ..Default::default() });
//! t.step().unwrap();
//! assert_eq!(t.output::<Probe>("output").unwrap().value[0], 3.0);
//! ```

use core::ffi::c_void;
use core::marker::PhantomData;

use crate::abi::{
    ErrorBuf, InputSlot, NEVER_WRITTEN, OutputSlot, PortDesc, STATUS_OK, Status, StrRef, TickInfo,
};
use crate::{Context, InputSet, Message, MotionLimits, OutputSet, Stage, Tick};

const SLOT_WORDS: usize = 64;
const ERROR_CAPACITY: usize = 1024;

/// Port memory for a stage stepped outside the runtime: one 512-byte, 8-aligned slot per
/// port, and the slot tables the C ABI takes, pointing into it. [`TestStage`] uses it, and so
/// do the benchmarks that step a loaded plugin.
pub struct PortMemory {
    memory: Vec<Box<[u64; SLOT_WORDS]>>,
    /// Input slots, in port order.
    pub inputs: Vec<InputSlot>,
    /// Output slots, in port order.
    pub outputs: Vec<OutputSlot>,
}

impl PortMemory {
    /// Slots for `n_in` inputs (each marked `staleness` ticks old) and `n_out` outputs.
    pub fn new(n_in: usize, n_out: usize, staleness: u32) -> PortMemory {
        let mut memory: Vec<Box<[u64; SLOT_WORDS]>> = (0..n_in + n_out)
            .map(|_| Box::new([0u64; SLOT_WORDS]))
            .collect();
        let inputs = (0..n_in)
            .map(|k| InputSlot {
                data: memory[k].as_ptr() as *const u8,
                staleness,
                _pad: 0,
            })
            .collect();
        let outputs = (0..n_out)
            .map(|k| OutputSlot {
                data: memory[n_in + k].as_mut_ptr() as *mut u8,
                produced: 0,
                _pad: 0,
            })
            .collect();
        PortMemory {
            memory,
            inputs,
            outputs,
        }
    }

    /// Puts `value` on input `k`, `staleness` ticks old (the caller checks the type).
    pub fn write_input<T: Message>(&mut self, k: usize, value: T, staleness: u32) {
        assert!(core::mem::size_of::<T>() <= SLOT_WORDS * 8);
        // SAFETY: the slot holds 512 bytes, aligned to 8.
        unsafe { (self.memory[k].as_mut_ptr() as *mut T).write(value) };
        self.inputs[k].staleness = staleness;
    }
}

/// The index of port `name` of type `T` among `ports`; panics with the port list otherwise
/// (a test that names a port the stage does not have is a broken test).
fn port_index<T: Message>(ports: &[PortDesc], name: &str, side: &str) -> usize {
    // SAFETY: port descriptors hold static strings.
    let names: Vec<String> = ports
        .iter()
        .map(|p| unsafe { p.name.to_string_lossy() })
        .collect();
    let k = names
        .iter()
        .position(|n| n == name)
        .unwrap_or_else(|| panic!("the stage has no {side} `{name}`; its {side}s: {names:?}"));
    assert_eq!(
        ports[k].type_id,
        T::TYPE_ID,
        "{side} `{name}` carries {}, not {}",
        crate::type_label(ports[k].type_id),
        crate::type_label(T::TYPE_ID)
    );
    k
}

/// A stage under test, with its own port memory.
pub struct TestStage<S: Stage> {
    handle: *mut c_void,
    ports: PortMemory,
    error: Box<[u8; ERROR_CAPACITY]>,
    started: bool,
    /// The tick handed to the next call (`seq` and the time advance by one period per step;
    /// 1 kHz on the simulated clock unless changed).
    pub tick: Tick,
    /// The stage's named values as its last step set them ([`Stage::VALUES`] order; NaN
    /// where not set).
    values: [f64; crate::abi::MAX_VALUES],
    /// The events the last step said, and how many it said in all.
    events: [crate::abi::EventSlot; crate::abi::EVENTS_PER_STEP],
    events_said: u32,
    _stage: PhantomData<S>,
}

impl<S: Stage> TestStage<S> {
    /// Creates the stage from `config` (RON) and starts it, as the runtime would; the error
    /// text on failure.
    pub fn new(config: &str) -> Result<TestStage<S>, String> {
        Self::new_in(config, Context::new(None, MotionLimits::DEFAULT))
    }

    /// [`TestStage::new`] with a robot description and ceilings of the test's choosing.
    pub fn new_in(config: &str, context: Context<'_>) -> Result<TestStage<S>, String> {
        let mut t = Self::create_in(config, context)?;
        t.start()?;
        Ok(t)
    }

    /// Only creates the stage (what `pliant check` does); call [`TestStage::start`] next.
    /// No robot description and the default ceilings.
    pub fn create(config: &str) -> Result<TestStage<S>, String> {
        Self::create_in(config, Context::new(None, MotionLimits::DEFAULT))
    }

    /// Only creates the stage, with `context` (robot description, ceilings) as the runtime
    /// would hand it.
    pub fn create_in(config: &str, context: Context<'_>) -> Result<TestStage<S>, String> {
        let mut error = Box::new([0u8; ERROR_CAPACITY]);
        let mut buf = ErrorBuf::over(&mut error[..]);
        let mut handle = core::ptr::null_mut();
        let create = crate::abi::CreateContext {
            robot: StrRef::borrow(context.robot.unwrap_or("")),
            limits: context.limits,
            rate_hz: context.rate_hz,
        };
        // SAFETY: valid config string, context, error buffer and out pointer.
        let status = unsafe {
            crate::__glue::create::<S>(StrRef::borrow(config), &create, &mut buf, &mut handle)
        };
        if status != STATUS_OK {
            // SAFETY: the storage is alive.
            return Err(unsafe { buf.message() });
        }
        let n_in = <S::Inputs<'static> as InputSet<'static>>::PORTS.len();
        let n_out = <S::Outputs<'static> as OutputSet<'static>>::PORTS.len();
        Ok(TestStage {
            handle,
            ports: PortMemory::new(n_in, n_out, NEVER_WRITTEN),
            error,
            started: false,
            tick: Tick::simulated(0, 1e-3),
            values: [f64::NAN; crate::abi::MAX_VALUES],
            events: [crate::abi::EventSlot::default(); crate::abi::EVENTS_PER_STEP],
            events_said: 0,
            _stage: PhantomData,
        })
    }

    fn outcome(
        &mut self,
        call: impl FnOnce(*mut c_void, *mut ErrorBuf) -> Status,
    ) -> Result<(), String> {
        let mut buf = ErrorBuf::over(&mut self.error[..]);
        if call(self.handle, &mut buf) == STATUS_OK {
            Ok(())
        } else {
            // SAFETY: the storage is alive.
            Err(unsafe { buf.message() })
        }
    }

    /// The stage itself, to read what it keeps (counts, state) between steps.
    pub fn stage(&self) -> &S {
        // SAFETY: the handle is the `Box<S>` that create made, alive until drop; `&self`
        // keeps any step from running while the reference lives.
        unsafe { &*self.handle.cast::<S>() }
    }

    /// Starts the stage (done by [`TestStage::new`]).
    pub fn start(&mut self) -> Result<(), String> {
        assert!(!self.started, "the stage is already started");
        let tick: TickInfo = *self.tick.info();
        // SAFETY: handle from create, live tick.
        self.outcome(|h, e| unsafe { crate::__glue::start::<S>(h, &tick, e) })?;
        self.started = true;
        Ok(())
    }

    /// Stops the stage (dropping a started `TestStage` does it too, ignoring the error).
    pub fn stop(&mut self) -> Result<(), String> {
        if !self.started {
            return Ok(());
        }
        self.started = false;
        let tick: TickInfo = *self.tick.info();
        // SAFETY: handle from create, started, live tick.
        self.outcome(|h, e| unsafe { crate::__glue::stop::<S>(h, &tick, e) })
    }

    /// Puts `value` on input `name` as fresh.
    pub fn set_input<T: Message>(&mut self, name: &str, value: T) {
        self.set_input_aged(name, value, 0);
    }

    /// Puts `value` on input `name` as `staleness` ticks old.
    pub fn set_input_aged<T: Message>(&mut self, name: &str, value: T, staleness: u32) {
        let k = port_index::<T>(
            <S::Inputs<'static> as InputSet<'static>>::PORTS,
            name,
            "input",
        );
        self.ports.write_input(k, value, staleness);
    }

    /// Marks input `name` as never written.
    pub fn clear_input(&mut self, name: &str) {
        let ports = <S::Inputs<'static> as InputSet<'static>>::PORTS;
        // SAFETY: static strings.
        let k = ports
            .iter()
            .position(|p| unsafe { p.name.to_string_lossy() } == name)
            .unwrap_or_else(|| panic!("the stage has no input `{name}`"));
        self.ports.inputs[k].staleness = NEVER_WRITTEN;
    }

    /// Ages every input by one tick (what happens when nobody writes them).
    pub fn age_inputs(&mut self) {
        for s in self
            .ports
            .inputs
            .iter_mut()
            .filter(|s| s.staleness != NEVER_WRITTEN)
        {
            s.staleness += 1;
        }
    }

    /// One step (advancing the tick first); the stage's error text on failure.
    pub fn step(&mut self) -> Result<(), String> {
        assert!(self.started, "start the stage before stepping it");
        self.tick = self.tick.next();
        for o in self.ports.outputs.iter_mut() {
            o.produced = 0;
        }
        let mut tick: TickInfo = *self.tick.info();
        self.values = [f64::NAN; crate::abi::MAX_VALUES];
        tick.values = self.values.as_mut_ptr();
        tick.n_values = S::VALUES.len().min(crate::abi::MAX_VALUES) as u32;
        tick.events = self.events.as_mut_ptr();
        tick.events_cap = crate::abi::EVENTS_PER_STEP as u32;
        tick.events_said = 0;
        let (inputs, outputs) = (&self.ports.inputs, &mut self.ports.outputs);
        let mut buf = ErrorBuf::over(&mut self.error[..]);
        // SAFETY: handle from create; slots point into our memory with room for each message.
        let status = unsafe {
            crate::__glue::step::<S>(
                self.handle,
                &mut tick,
                inputs.as_ptr(),
                inputs.len(),
                outputs.as_mut_ptr(),
                outputs.len(),
                &mut buf,
            )
        };
        tick.values = core::ptr::null_mut();
        tick.n_values = 0;
        self.events_said = tick.events_said;
        tick.events = core::ptr::null_mut();
        tick.events_cap = 0;
        tick.events_said = 0;
        self.tick = *Tick::from_info(&tick);
        if status == STATUS_OK {
            Ok(())
        } else {
            // SAFETY: the storage is alive.
            Err(unsafe { buf.message() })
        }
    }

    /// What the last step said ([`Tick::event`]), each event rendered from its template as
    /// the runtime renders it; a code the stage does not declare is said as such.
    pub fn said(&self) -> Vec<String> {
        let kept = (self.events_said as usize).min(crate::abi::EVENTS_PER_STEP);
        self.events[..kept]
            .iter()
            .map(|e| match S::EVENTS.get(e.code as usize) {
                Some(t) => crate::events::render(t, &e.values[..e.n_values as usize]),
                None => format!("an event it does not declare (code {})", e.code),
            })
            .collect()
    }

    /// Named value `name` ([`Stage::VALUES`]) as the last step set it; `None` for a name the
    /// stage does not declare or a value it did not set.
    pub fn value(&self, name: &str) -> Option<f64> {
        let k = S::VALUES.iter().position(|n| *n == name)?;
        Some(self.values[k]).filter(|v| !v.is_nan())
    }

    /// Output `name` if the last step produced it.
    pub fn output<T: Message>(&self, name: &str) -> Option<T> {
        let k = port_index::<T>(
            <S::Outputs<'static> as OutputSet<'static>>::PORTS,
            name,
            "output",
        );
        // SAFETY: the slot holds 512 bytes, aligned to 8.
        (self.ports.outputs[k].produced != 0)
            .then(|| unsafe { (self.ports.outputs[k].data as *const T).read() })
    }

    /// Writes `value` into output `name` as another process would (`pliant send` into a port
    /// the stage lists in `injectable`): the stage sees it as the port's
    /// [`crate::Output::current`] value on its next step.
    pub fn inject<T: Message>(&mut self, name: &str, value: T) {
        let k = port_index::<T>(
            <S::Outputs<'static> as OutputSet<'static>>::PORTS,
            name,
            "output",
        );
        assert!(core::mem::size_of::<T>() <= SLOT_WORDS * 8);
        // SAFETY: the slot holds 512 bytes, aligned to 8.
        unsafe { (self.ports.outputs[k].data as *mut T).write(value) };
    }

    /// Whether the last step asked the runtime to stop.
    pub fn stop_requested(&self) -> bool {
        self.tick.stop_requested()
    }
}

impl<S: Stage> Drop for TestStage<S> {
    fn drop(&mut self) {
        let _ = self.stop();
        // SAFETY: handle from create, destroyed once.
        unsafe { crate::__glue::destroy::<S>(self.handle) };
    }
}

/// A global allocator for a test binary that counts the allocations of the thread that asks
/// ([`counted`]): install it with
/// `#[global_allocator] static A: pliant_sdk::testing::CountingAllocator = pliant_sdk::testing::CountingAllocator;`.
/// It forwards to the system allocator.
pub struct CountingAllocator;

std::thread_local! {
    static COUNTING: core::cell::Cell<bool> = const { core::cell::Cell::new(false) };
    static ALLOCATIONS: core::cell::Cell<u64> = const { core::cell::Cell::new(0) };
}

fn note_allocation() {
    let _ = COUNTING.try_with(|c| {
        if c.get() {
            let _ = ALLOCATIONS.try_with(|a| a.set(a.get() + 1));
        }
    });
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl std::alloc::GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        note_allocation();
        // SAFETY: same contract.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: same contract.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, size: usize) -> *mut u8 {
        note_allocation();
        // SAFETY: same contract.
        unsafe { std::alloc::System.realloc(ptr, layout, size) }
    }
}

/// Runs `f`, counting the allocations this thread makes meanwhile (with [`CountingAllocator`]
/// installed; 0 without it).
pub fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    ALLOCATIONS.with(|a| a.set(0));
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    (r, ALLOCATIONS.with(|a| a.get()))
}
