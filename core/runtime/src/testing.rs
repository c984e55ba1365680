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

/// A plugin search that finds the linked-in test stages `source`, `relay`, `pair` and
/// `talker`.
pub fn search() -> PluginSearch {
    let statics = [
        pliant_sdk::__glue::static_header::<Talker>("talker", "0"),
        pliant_sdk::__glue::static_header::<Source>("source", "0"),
        pliant_sdk::__glue::static_header::<Relay>("relay", "0"),
        pliant_sdk::__glue::static_header::<Pair>("pair", "0"),
    ]
    .into_iter()
    .map(|h| Arc::new(Plugin::from_static(h).expect("a valid linked stage")))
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
