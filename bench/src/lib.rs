//! Support for pliant's criterion benchmarks: a stage plugin loaded from the release build and
//! stepped through the runtime's own call path, with hand-made input and output slots.
//!
//! `cargo build --release && cargo bench -p pliant-bench` runs them.

use std::sync::Arc;

use pliant_runtime::plugin::{self, Plugin, PluginSearch, StageInstance};
use pliant_sdk::Message;
use pliant_sdk::abi::TickInfo;
use pliant_sdk::testing::PortMemory;

/// One loaded stage with its own message memory.
pub struct Harness {
    instance: StageInstance,
    ports: PortMemory,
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
    /// Loads plugin `name`, creates it with `config` (RON) and starts it (it is stopped when
    /// the harness is dropped).
    pub fn new(name: &str, config: &str) -> Harness {
        let p = plugin(name);
        let (n_in, n_out) = (p.inputs.len(), p.outputs.len());
        let mut instance = StageInstance::create(
            p,
            config,
            Some(pliant_arm::THESIS_ARM_RON),
            &pliant_sdk::MotionLimits::DEFAULT,
            1000.0,
        )
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        let tick = TickInfo::new(0, 0, 1_000_000, true);
        instance
            .start(&tick)
            .unwrap_or_else(|e| panic!("{name}: start: {e}"));
        Harness {
            instance,
            ports: PortMemory::new(n_in, n_out, 0),
            tick,
        }
    }

    /// Puts `value` on input `k` (plugin port order), fresh.
    pub fn set_input<T: Message>(&mut self, k: usize, value: T) {
        assert_eq!(
            self.instance.plugin.inputs[k].type_id,
            T::TYPE_ID,
            "input {k} of {} is not a {}",
            self.instance.plugin.name,
            T::TYPE_NAME
        );
        self.ports.write_input(k, value, 0);
    }

    /// One step; panics if the stage fails.
    #[inline]
    pub fn step(&mut self) {
        self.tick.seq += 1;
        self.tick.stamp_ns += self.tick.period_ns;
        // SAFETY: slots point into our memory with room for every message of the ports.
        let stepped = unsafe {
            self.instance
                .step(&mut self.tick, &self.ports.inputs, &mut self.ports.outputs)
        };
        if let Err(e) = stepped {
            panic!(
                "{}: {e:?}: {}",
                self.instance.plugin.name,
                self.instance.step_message()
            );
        }
    }
}

/// Path of a file in the repository (benchmarks run with the bench crate as working directory).
pub fn repo_path(rel: &str) -> String {
    format!("{}/../{rel}", env!("CARGO_MANIFEST_DIR"))
}
pub mod uds;
