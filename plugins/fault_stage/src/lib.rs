//! `fault_stage`: a stage that misbehaves on purpose, to test how the runtime copes.
//! Otherwise it relays its [`Probe`] input like `probe_relay`.

use pliant_sdk::{Probe, Stage, StageError, Tick, inputs, outputs, parse_config};

/// What goes wrong.
#[derive(serde::Deserialize, Default, Clone, Copy, Debug)]
pub enum Fault {
    /// Nothing: a plain relay.
    #[default]
    None,
    /// `create` panics.
    PanicInCreate,
    /// `step` panics at this tick and (if the runtime called it again) every later one.
    PanicAtTick(u64),
    /// `step` returns an error at this tick only.
    ErrorAtTick(u64),
    /// `step` returns an error on every tick from this one on.
    ErrorFromTick(u64),
    /// `step` writes garbage into its output and then fails at this tick.
    ScribbleThenError(u64),
    /// `step` dereferences a null pointer at this tick: the process dies of SIGSEGV.
    SegfaultAtTick(u64),
    /// `step` never returns from this tick on (an endless loop).
    HangAtTick(u64),
    /// `start` returns an error.
    FailStart,
    /// `start` panics.
    PanicInStart,
    /// `stop` returns an error.
    FailStop,
    /// `stop` panics.
    PanicInStop,
    /// `step` allocates (and frees) this many heap blocks every tick: what an allocation
    /// counter must see.
    AllocateEveryStep(u32),
    /// `step` says an event every tick (`Tick::event`), with the tick's number.
    SayEveryStep,
}

/// Configuration of `fault_stage`.
#[derive(serde::Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct FaultConfig {
    /// The fault to inject.
    pub fault: Fault,
    /// A file to append the lifecycle calls to (`start NAME seq`, `stop NAME seq`), so a
    /// test can see which stages were started and stopped, and in which order.
    pub journal: Option<String>,
    /// The name written in the journal.
    pub name: String,
}

inputs! {
    /// The signal to pass on.
    pub struct FaultInputs { input: Probe }
}
outputs! {
    /// The signal, while no fault fires.
    pub struct FaultOutputs { output: Probe }
}

/// The stage.
pub struct FaultStage {
    fault: Fault,
    journal: Option<String>,
    name: String,
}

impl FaultStage {
    fn note(&self, what: &str, tick: &Tick) {
        if let Some(path) = &self.journal {
            use std::io::Write;
            let line = format!("{what} {} {}\n", self.name, tick.seq());
            let file = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path);
            if let Ok(mut f) = file {
                let _ = f.write_all(line.as_bytes());
            }
        }
    }
}

impl Stage for FaultStage {
    type Inputs<'a> = FaultInputs<'a>;
    type Outputs<'a> = FaultOutputs<'a>;
    const EVENTS: &'static [&'static str] = &["said at tick {}"];

    fn create(config: &str, _context: &pliant_sdk::Context<'_>) -> Result<Self, StageError> {
        let config: FaultConfig = parse_config(config)?;
        if let Fault::PanicInCreate = config.fault {
            panic!("fault_stage was told to panic in create");
        }
        Ok(FaultStage {
            fault: config.fault,
            journal: config.journal,
            name: config.name,
        })
    }

    fn start(&mut self, tick: &Tick) -> Result<(), StageError> {
        match self.fault {
            Fault::FailStart => Err("told to fail in start (a device that does not answer)".into()),
            Fault::PanicInStart => panic!("fault_stage was told to panic in start"),
            _ => {
                self.note("start", tick);
                Ok(())
            }
        }
    }

    fn stop(&mut self, tick: &Tick) -> Result<(), StageError> {
        self.note("stop", tick);
        match self.fault {
            Fault::FailStop => Err("told to fail in stop".into()),
            Fault::PanicInStop => panic!("fault_stage was told to panic in stop"),
            _ => Ok(()),
        }
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        inputs: FaultInputs<'_>,
        mut outputs: FaultOutputs<'_>,
    ) -> Result<(), StageError> {
        match self.fault {
            Fault::PanicAtTick(n) if tick.seq() >= n => {
                panic!("fault_stage was told to panic at tick {n}")
            }
            Fault::ErrorAtTick(n) if tick.seq() == n => {
                return Err(format!("told to fail at tick {n}").into());
            }
            Fault::ErrorFromTick(n) if tick.seq() >= n => {
                return Err(format!("told to fail from tick {n} on").into());
            }
            Fault::ScribbleThenError(n) if tick.seq() == n => {
                outputs.output.put(Probe {
                    value: [f64::NAN; 6],
                    ..Default::default()
                });
                return Err("scribbled over its output, then failed".into());
            }
            Fault::SegfaultAtTick(n) if tick.seq() >= n => {
                // SAFETY: none — this is the point: a plugin bug that kills its process.
                unsafe { core::ptr::write_volatile(core::ptr::null_mut::<u64>(), 0xdead) };
            }
            Fault::HangAtTick(n) if tick.seq() >= n => {
                // Said first, so a test knows the step now hangs (`hang NAME SEQ`).
                self.note("hang", tick);
                loop {
                    std::thread::sleep(std::time::Duration::from_millis(100));
                }
            }
            Fault::SayEveryStep => tick.event(0, &[tick.seq() as f64]),
            Fault::AllocateEveryStep(n) => {
                for k in 0..n {
                    let block = vec![k as u8; 64 + k as usize];
                    core::hint::black_box(&block);
                }
            }
            _ => {}
        }
        if let Some(input) = inputs.input.fresh() {
            outputs.output.put(*input);
        }
        Ok(())
    }
}

pliant_sdk::export_stage!(FaultStage, "fault_stage");
