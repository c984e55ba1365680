//! Test support inside the runtime crate: stages linked into the test binary (no plugin
//! library has to be built first) and plans built from pipeline text with them.

use std::sync::Arc;

use pliant_sdk::{Probe, Stage, StageError, Tick, inputs, outputs};

use crate::config::PipelineFile;
use crate::graph::Plan;
use crate::plugin::{Plugin, PluginSearch};

inputs! { pub struct NoInputs {} }
outputs! { pub struct SampleOut { sample: Probe } }
inputs! { pub struct OneInput { input: Probe } }
outputs! { pub struct OneOutput { output: Probe } }
inputs! { pub struct TwoInputs { a: Probe, b: Probe } }

/// `source`: every value is the tick number.
pub struct Source;
impl Stage for Source {
    type Inputs<'a> = NoInputs<'a>;
    type Outputs<'a> = SampleOut<'a>;
    fn create(_: &str, _: &pliant_sdk::Context<'_>) -> Result<Self, StageError> {
        Ok(Source)
    }
    fn step(
        &mut self,
        t: &mut Tick,
        _: NoInputs<'_>,
        mut o: SampleOut<'_>,
    ) -> Result<(), StageError> {
        o.sample.put(Probe {
            value: [t.seq() as f64; 6],
            ..Default::default()
        });
        Ok(())
    }
}

/// `relay`: passes its input on while it is fresh.
pub struct Relay;
impl Stage for Relay {
    type Inputs<'a> = OneInput<'a>;
    type Outputs<'a> = OneOutput<'a>;
    fn create(_: &str, _: &pliant_sdk::Context<'_>) -> Result<Self, StageError> {
        Ok(Relay)
    }
    fn step(
        &mut self,
        _: &mut Tick,
        i: OneInput<'_>,
        mut o: OneOutput<'_>,
    ) -> Result<(), StageError> {
        if let Some(v) = i.input.fresh() {
            o.output.put(*v);
        }
        Ok(())
    }
}

/// `pair`: the sum of two inputs.
pub struct Pair;
impl Stage for Pair {
    type Inputs<'a> = TwoInputs<'a>;
    type Outputs<'a> = OneOutput<'a>;
    fn create(_: &str, _: &pliant_sdk::Context<'_>) -> Result<Self, StageError> {
        Ok(Pair)
    }
    fn step(
        &mut self,
        _: &mut Tick,
        i: TwoInputs<'_>,
        mut o: OneOutput<'_>,
    ) -> Result<(), StageError> {
        let mut v = *i.a.get();
        for (x, y) in v.value.iter_mut().zip(i.b.get().value) {
            *x += y;
        }
        o.output.put(v);
        Ok(())
    }
}

/// `spawner`: passes its input on, and starts a thread of its own in `start` (named
/// `stage thread`, parked until `stop`) — as a log writer or a device's reader does.
#[derive(Default)]
pub struct Spawner {
    thread: Option<std::thread::JoinHandle<()>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
}
impl Stage for Spawner {
    type Inputs<'a> = OneInput<'a>;
    type Outputs<'a> = OneOutput<'a>;
    fn create(_: &str, _: &pliant_sdk::Context<'_>) -> Result<Self, StageError> {
        Ok(Spawner::default())
    }
    fn start(&mut self, _: &Tick) -> Result<(), StageError> {
        let stop = self.stop.clone();
        let (running_tx, running_rx) = std::sync::mpsc::channel();
        self.thread = Some(
            std::thread::Builder::new()
                .name("stage thread".into())
                .spawn(move || {
                    let _ = running_tx.send(());
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        std::thread::park();
                    }
                })
                .map_err(|e| e.to_string())?,
        );
        // Running, so named: a thread takes its name when it first runs.
        running_rx.recv().map_err(|e| e.to_string())?;
        Ok(())
    }
    fn step(&mut self, t: &mut Tick, i: OneInput<'_>, o: OneOutput<'_>) -> Result<(), StageError> {
        Relay.step(t, i, o)
    }
    fn stop(&mut self, _: &Tick) -> Result<(), StageError> {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
        Ok(())
    }
}

/// `talker`: passes its input on, and says how far each tick is from the last multiple of
/// ten (event 0) and, at every tenth tick, that it reached it (event 1) — nine times in that
/// step, beyond what one step keeps; at tick 15 it says an event it does not declare (7).
pub struct Talker;
impl Stage for Talker {
    type Inputs<'a> = OneInput<'a>;
    type Outputs<'a> = OneOutput<'a>;
    const EVENTS: &'static [&'static str] = &["{} ticks past a tenth (joint θ{n})", "reached {x}"];
    fn create(_: &str, _: &pliant_sdk::Context<'_>) -> Result<Self, StageError> {
        Ok(Talker)
    }
    fn step(
        &mut self,
        t: &mut Tick,
        i: OneInput<'_>,
        mut o: OneOutput<'_>,
    ) -> Result<(), StageError> {
        let past = t.seq() % 10;
        if past == 0 {
            for _ in 0..9 {
                t.event(1, &[t.seq() as f64]);
            }
        } else if t.seq() == 15 {
            t.event(7, &[15.0]);
        } else {
            t.event(0, &[past as f64, 0.0]);
        }
        if let Some(v) = i.input.fresh() {
            o.output.put(*v);
        }
        Ok(())
    }
}

/// `fanout`: a stage whose ports its config says ([`pliant_sdk::abi::USES_CONFIG_PORTS`]),
/// written against the raw ABI as a script host (a Python stage) is. `(outputs: N)` (1…8,
/// default 2) gives input `input` and outputs `out0`…; each step, output k is the fresh input
/// with k added to its values.
pub mod fanout {
    use core::ffi::c_void;

    use pliant_sdk::abi::{
        CreateContext, ErrorBuf, InputSlot, OutputSlot, PluginHeader, PortDesc, PortTable,
        STATUS_ERROR, STATUS_OK, StageDesc, Status, StrRef, TickInfo,
    };
    use pliant_sdk::{Fields, Probe};

    const NAMES: [&str; 8] = [
        "out0", "out1", "out2", "out3", "out4", "out5", "out6", "out7",
    ];

    #[derive(serde::Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Config {
        outputs: usize,
    }
    impl Default for Config {
        fn default() -> Self {
            Config { outputs: 2 }
        }
    }

    /// How many outputs `config` asks for, or the error (located) to write.
    fn outputs(config: &str) -> Result<usize, pliant_sdk::StageError> {
        let c: Config = pliant_sdk::parse_config(config)?;
        if c.outputs == 0 || c.outputs > NAMES.len() {
            return Err(Fields::of(config)
                .error("outputs", format!("`outputs` = {} is not 1…8", c.outputs)));
        }
        Ok(c.outputs)
    }

    /// Writes `e` into the host's buffer.
    unsafe fn refuse(error: *mut ErrorBuf, e: pliant_sdk::StageError) -> Status {
        let (line, column) = e.location.unwrap_or((0, 0));
        // SAFETY: the host's buffer, valid for the call.
        unsafe { (*error).write(&e.message, line, column) };
        STATUS_ERROR
    }

    fn probe(name: &'static str) -> PortDesc {
        PortDesc::of::<Probe>(name)
    }

    /// The ports for `config`.
    pub unsafe extern "C" fn ports(
        config: StrRef,
        _: *const CreateContext,
        error: *mut ErrorBuf,
        table: *mut PortTable,
    ) -> Status {
        // SAFETY: the host's config text, valid for the call.
        let text = unsafe { config.to_string_lossy() };
        match outputs(&text) {
            Err(e) => unsafe { refuse(error, e) },
            Ok(n) => {
                // SAFETY: the host's table, with room for `capacity` descriptors each.
                let t = unsafe { &mut *table };
                unsafe { *t.inputs = probe("input") };
                t.n_inputs = 1;
                for (k, name) in NAMES[..n].iter().enumerate() {
                    unsafe { *t.outputs.add(k) = probe(name) };
                }
                t.n_outputs = n;
                STATUS_OK
            }
        }
    }

    unsafe extern "C" fn create(
        config: StrRef,
        _: *const CreateContext,
        error: *mut ErrorBuf,
        handle: *mut *mut c_void,
    ) -> Status {
        // SAFETY: as in `ports`.
        match outputs(&unsafe { config.to_string_lossy() }) {
            Err(e) => unsafe { refuse(error, e) },
            Ok(n) => {
                // SAFETY: the host's out pointer.
                unsafe { *handle = Box::into_raw(Box::new(n)).cast() };
                STATUS_OK
            }
        }
    }

    unsafe extern "C" fn step(
        _: *mut c_void,
        _: *mut TickInfo,
        inputs: *const InputSlot,
        n_inputs: usize,
        outputs: *mut OutputSlot,
        n_outputs: usize,
        _: *mut ErrorBuf,
    ) -> Status {
        // SAFETY: the runtime's slots, as many as the ports it was told.
        let (ins, outs) = unsafe {
            (
                core::slice::from_raw_parts(inputs, n_inputs),
                core::slice::from_raw_parts_mut(outputs, n_outputs),
            )
        };
        if ins[0].staleness != 0 {
            return STATUS_OK;
        }
        // SAFETY: the input is a Probe (its port's type).
        let input = unsafe { core::ptr::read(ins[0].data.cast::<Probe>()) };
        for (k, out) in outs.iter_mut().enumerate() {
            let mut v = input;
            for x in &mut v.value {
                *x += k as f64;
            }
            // SAFETY: the output is a Probe's room in the frame.
            unsafe { core::ptr::write(out.data.cast::<Probe>(), v) };
            out.produced = 1;
        }
        STATUS_OK
    }

    unsafe extern "C" fn destroy(handle: *mut c_void) -> Status {
        // SAFETY: the box `create` made.
        drop(unsafe { Box::from_raw(handle.cast::<usize>()) });
        STATUS_OK
    }

    unsafe extern "C" fn lifecycle(_: *mut c_void, _: *const TickInfo, _: *mut ErrorBuf) -> Status {
        STATUS_OK
    }

    /// Its header: no fixed ports, `USES_CONFIG_PORTS`.
    pub fn header() -> &'static PluginHeader {
        header_of("fanout", pliant_sdk::abi::USES_CONFIG_PORTS)
    }

    /// The same stage as plugin `name`, with descriptor flags `uses` (`fanout_apart`: one that
    /// may stall its thread, so it runs in a process of its own unless placed).
    pub fn header_of(name: &'static str, uses: u32) -> &'static PluginHeader {
        let desc: &'static StageDesc = Box::leak(Box::new(StageDesc {
            name: StrRef::new(name),
            version: StrRef::new("0"),
            inputs: core::ptr::null(),
            n_inputs: 0,
            outputs: core::ptr::null(),
            n_outputs: 0,
            uses,
            _pad: 0,
            values: core::ptr::null(),
            n_values: 0,
            events: core::ptr::null(),
            n_events: 0,
        }));
        Box::leak(Box::new(PluginHeader {
            magic: pliant_sdk::abi::MAGIC,
            abi_version: pliant_sdk::abi::ABI_VERSION,
            panic_unwind: 1,
            sdk_version: StrRef::new(pliant_sdk::abi::SDK_VERSION),
            target: StrRef::new(pliant_sdk::abi::TARGET),
            desc,
            create,
            step,
            destroy,
            start: lifecycle,
            stop: lifecycle,
        }))
    }
}

/// A plugin search that finds the linked-in test stages `source`, `relay`, `pair`, `talker`,
/// `spawner` and `fanout`.
pub fn search() -> PluginSearch {
    let statics = [
        pliant_sdk::__glue::static_header::<Talker>("talker", "0"),
        pliant_sdk::__glue::static_header::<Spawner>("spawner", "0"),
        pliant_sdk::__glue::static_header::<Source>("source", "0"),
        pliant_sdk::__glue::static_header::<Relay>("relay", "0"),
        pliant_sdk::__glue::static_header::<Pair>("pair", "0"),
    ]
    .into_iter()
    .map(|h| Arc::new(Plugin::from_static(h).expect("a valid linked stage")))
    .chain(
        [
            fanout::header(),
            fanout::header_of(
                "fanout_apart",
                pliant_sdk::abi::USES_CONFIG_PORTS | pliant_sdk::abi::USES_OWN_PROCESS,
            ),
        ]
        .into_iter()
        .map(|h| {
            Arc::new(
                Plugin::from_static_with_ports(h, Some(fanout::ports))
                    .expect("a valid linked stage"),
            )
        }),
    )
    .collect();
    PluginSearch {
        dirs: Vec::new(),
        statics,
    }
}

/// The plan of pipeline `text` with the linked-in stages; panics with the diagnostics.
pub fn plan_of(text: &str) -> Plan {
    let file = PipelineFile::parse("test.ron", text.to_string()).unwrap_or_else(|d| panic!("{d}"));
    Plan::build(file, &search()).unwrap_or_else(|d| panic!("{d}"))
}

/// `Stage(name: …, plugin: …, inputs: {…}, feedback: {…})` as pipeline text.
pub fn stage(
    name: &str,
    plugin: &str,
    inputs: &[(&str, &str)],
    feedback: &[(&str, &str)],
) -> String {
    let map = |m: &[(&str, &str)]| {
        m.iter()
            .map(|(k, v)| format!("{k:?}: {v:?}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    format!(
        "Stage(name: {name:?}, plugin: {plugin:?}, inputs: {{{}}}, feedback: {{{}}})",
        map(inputs),
        map(feedback)
    )
}
