//! Unit-testing a stage without the runtime: [`TestStage`] creates a stage through the same
//! C ABI glue the runtime calls, owns its message memory, and steps it with inputs you set.
//!
//! ```
//! # use pliant_sdk::{testing::TestStage, Probe};
//! # pliant_sdk::inputs! { pub struct In { input: Probe } }
//! # pliant_sdk::outputs! { pub struct Out { output: Probe } }
//! # struct Double;
//! # impl pliant_sdk::Stage for Double {
//! #     type Inputs<'a> = In<'a>; type Outputs<'a> = Out<'a>;
//! #     fn create(_: &str) -> Result<Self, pliant_sdk::StageError> { Ok(Double) }
//! #     fn step(&mut self, _: &mut pliant_sdk::TickInfo, i: In<'_>, mut o: Out<'_>) -> Result<(), pliant_sdk::StageError> {
//! #         let mut p = *i.input.get(); p.value[0] *= 2.0; o.output.put(p); Ok(())
//! #     }
//! # }
//! let mut t = TestStage::<Double>::new("()").unwrap();
//! t.set_input(0, Probe { value: [1.5, 0.0, 0.0, 0.0, 0.0, 0.0], ..Default::default() });
//! t.step().unwrap();
//! assert_eq!(t.output::<Probe>(0).unwrap().value[0], 3.0);
//! ```

use core::ffi::c_void;
use core::marker::PhantomData;

use crate::abi::{ErrorBuf, InputSlot, NEVER_WRITTEN, OutputSlot, STATUS_OK, StrRef, TickInfo};
use crate::{InputSet, Message, OutputSet, Stage};

const SLOT_WORDS: usize = 64;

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

/// A stage under test, with its own port memory.
pub struct TestStage<S: Stage> {
    handle: *mut c_void,
    ports: PortMemory,
    error: Box<[u8; 1024]>,
    /// The tick handed to the next step (`seq` and `stamp_ns` advance by one period per step).
    pub tick: TickInfo,
    _stage: PhantomData<S>,
}

impl<S: Stage> TestStage<S> {
    /// Creates the stage from `config` (RON), as the runtime would; the error text on failure.
    pub fn new(config: &str) -> Result<TestStage<S>, String> {
        let mut error = Box::new([0u8; 1024]);
        let mut buf = ErrorBuf {
            ptr: error.as_mut_ptr(),
            cap: 1024,
            len: 0,
            line: 0,
            column: 0,
        };
        let mut handle = core::ptr::null_mut();
        // SAFETY: valid config string, error buffer and out pointer.
        let status =
            unsafe { crate::__glue::create::<S>(StrRef::borrow(config), &mut buf, &mut handle) };
        if status != STATUS_OK {
            return Err(String::from_utf8_lossy(&error[..buf.len]).into_owned());
        }
        let n_in = <S::Inputs<'static> as InputSet<'static>>::PORTS.len();
        let n_out = <S::Outputs<'static> as OutputSet<'static>>::PORTS.len();
        let ports = PortMemory::new(n_in, n_out, NEVER_WRITTEN);
        let tick = TickInfo {
            seq: 0,
            stamp_ns: 0,
            period_ns: 1_000_000,
            stop_request: 0,
            simulated: 1,
        };
        Ok(TestStage {
            handle,
            ports,
            error,
            tick,
            _stage: PhantomData,
        })
    }

    /// Puts `value` on input `k` (port order) as fresh.
    pub fn set_input<T: Message>(&mut self, k: usize, value: T) {
        self.set_input_aged(k, value, 0);
    }

    /// Puts `value` on input `k` as `staleness` ticks old.
    pub fn set_input_aged<T: Message>(&mut self, k: usize, value: T, staleness: u32) {
        assert_eq!(
            <S::Inputs<'static> as InputSet<'static>>::PORTS[k].type_id,
            T::TYPE_ID,
            "input {k} takes another type"
        );
        self.ports.write_input(k, value, staleness);
    }

    /// Marks input `k` as never written.
    pub fn clear_input(&mut self, k: usize) {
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
        let mut buf = ErrorBuf {
            ptr: self.error.as_mut_ptr(),
            cap: 1024,
            len: 0,
            line: 0,
            column: 0,
        };
        self.tick.seq += 1;
        self.tick.stamp_ns = self.tick.seq * self.tick.period_ns;
        self.tick.stop_request = 0;
        for o in self.ports.outputs.iter_mut() {
            o.produced = 0;
        }
        // SAFETY: handle from create; slots point into our memory with room for each message.
        let status = unsafe {
            crate::__glue::step::<S>(
                self.handle,
                &mut self.tick,
                self.ports.inputs.as_ptr(),
                self.ports.inputs.len(),
                self.ports.outputs.as_mut_ptr(),
                self.ports.outputs.len(),
                &mut buf,
            )
        };
        if status == STATUS_OK {
            Ok(())
        } else {
            Err(String::from_utf8_lossy(&self.error[..buf.len]).into_owned())
        }
    }

    /// Output `k` if the last step produced it.
    pub fn output<T: Message>(&self, k: usize) -> Option<T> {
        assert_eq!(
            <S::Outputs<'static> as OutputSet<'static>>::PORTS[k].type_id,
            T::TYPE_ID,
            "output {k} is another type"
        );
        // SAFETY: the slot holds 512 bytes, aligned to 8.
        (self.ports.outputs[k].produced != 0)
            .then(|| unsafe { (self.ports.outputs[k].data as *const T).read() })
    }

    /// Whether the last step asked the runtime to stop.
    pub fn stop_requested(&self) -> bool {
        self.tick.stop_request != 0
    }
}

impl<S: Stage> Drop for TestStage<S> {
    fn drop(&mut self) {
        // SAFETY: handle from create, destroyed once.
        unsafe { crate::__glue::destroy::<S>(self.handle) };
    }
}
