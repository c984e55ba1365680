//! `target_script`: publishes the targets of a scenario, each once, at its time.

use pliant_arm::scenario::Scenario;
use pliant_sdk::{CartesianTarget, Stage, StageError, TickInfo, inputs, outputs, parse_config};

/// Configuration of `target_script`.
#[derive(serde::Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct TargetScriptConfig {
    /// Scenario file.
    pub scenario: String,
}

inputs! {
    /// No inputs.
    pub struct TargetScriptInputs {}
}
outputs! {
    /// The target, on the tick it is sent.
    pub struct TargetScriptOutputs { target: CartesianTarget }
}

/// The stage.
pub struct TargetScript {
    scenario: Scenario,
    next: usize,
}

impl Stage for TargetScript {
    type Inputs<'a> = TargetScriptInputs<'a>;
    type Outputs<'a> = TargetScriptOutputs<'a>;

    fn create(config: &str) -> Result<Self, StageError> {
        let c: TargetScriptConfig = parse_config(config)?;
        let mut scenario = Scenario::load(&c.scenario)?;
        scenario.targets.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        Ok(TargetScript { scenario, next: 0 })
    }

    fn step(
        &mut self,
        tick: &mut TickInfo,
        _i: TargetScriptInputs<'_>,
        mut o: TargetScriptOutputs<'_>,
    ) -> Result<(), StageError> {
        if let Some(t) = self.scenario.targets.get(self.next)
            && tick.time() >= t.at_s
        {
            self.next += 1;
            o.target.put(CartesianTarget {
                position: t.position,
                speed: t.speed.unwrap_or(0.0),
                id: self.next as u32,
                ..Default::default()
            });
        }
        Ok(())
    }
}

pliant_sdk::export_stage!(TargetScript, "target_script");
