//! Support for pliant's criterion benchmarks: a stage plugin loaded from the release build and
//! stepped through the runtime's own call path, with hand-made input and output slots.
//!
//! `cargo build --release && cargo bench -p pliant-bench` runs them.

use std::sync::Arc;

use pliant_runtime::plugin::{self, Plugin, PluginSearch, StageInstance};
use pliant_sdk::Message;
use pliant_sdk::abi::{InputSlot, OutputSlot, TickInfo};

/// One loaded stage with its own message memory.
pub struct Harness {
    instance: StageInstance,
    inputs: Vec<InputSlot>,
    outputs: Vec<OutputSlot>,
    memory: Vec<Box<[u64; 64]>>,
    /// The tick handed to each step (seq and time advance every call).
    pub tick: TickInfo,
}

/// Loads plugin `name` from the build's plugin directory.
pub fn plugin(name: &str) -> Arc<Plugin> {
    let search = PluginSearch::from_env();
    let path = search
        .resolve(name, std::path::Path::new("."))
        .unwrap_or_else(|e| panic!("{e} — build the plugins first: cargo build --release"));
    plugin::load(&path).unwrap_or_else(|e| panic!("{name}: {e}"))
}

impl Harness {
    /// Loads plugin `name` and creates it with `config` (RON).
    pub fn new(name: &str, config: &str) -> Harness {
        let p = plugin(name);
        let (n_in, n_out) = (p.inputs.len(), p.outputs.len());
        let instance = StageInstance::create(p, config).unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut memory: Vec<Box<[u64; 64]>> =
            (0..n_in + n_out).map(|_| Box::new([0u64; 64])).collect();
        let inputs = (0..n_in)
            .map(|k| InputSlot {
                data: memory[k].as_ptr() as *const u8,
                staleness: 0,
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
        Harness {
            instance,
            inputs,
            outputs,
            memory,
            tick: TickInfo {
                seq: 1,
                stamp_ns: 1_000_000,
                period_ns: 1_000_000,
                stop_request: 0,
                simulated: 1,
            },
        }
    }

    /// Puts `value` on input `k` (plugin port order), fresh.
    pub fn set_input<T: Message>(&mut self, k: usize, value: T) {
        assert!(core::mem::size_of::<T>() <= 64 * 8);
        assert_eq!(
            self.instance.plugin.inputs[k].type_id,
            T::TYPE_ID,
            "input {k} of {} is not a {}",
            self.instance.plugin.name,
            T::TYPE_NAME
        );
        // SAFETY: the slot's memory holds 512 bytes, aligned to 8.
        unsafe { (self.memory[k].as_mut_ptr() as *mut T).write(value) };
        self.inputs[k].staleness = 0;
    }

    /// One step; panics if the stage fails.
    #[inline]
    pub fn step(&mut self) {
        self.tick.seq += 1;
        self.tick.stamp_ns += self.tick.period_ns;
        // SAFETY: slots point into our memory with room for every message of the ports.
        unsafe {
            self.instance
                .step(&mut self.tick, &self.inputs, &mut self.outputs)
        }
        .unwrap_or_else(|e| panic!("{}: {e}", self.instance.plugin.name));
    }
}

/// Path of a file in the repository (benchmarks run with the bench crate as working directory).
pub fn repo_path(rel: &str) -> String {
    format!("{}/../{rel}", env!("CARGO_MANIFEST_DIR"))
}
pub mod uds;
