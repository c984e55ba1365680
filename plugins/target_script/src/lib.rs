//! `target_script`: publishes the targets of a scenario, each once, at its time.

use pliant_arm::scenario::Scenario;
use pliant_sdk::{
    CartesianTarget, Context, Fields, Stage, StageError, Tick, inputs, outputs, parse_config,
};

/// Configuration of `target_script`.
#[derive(serde::Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct TargetScriptConfig {
    /// Scenario file.
    pub scenario: String,
    /// Approach speed of every target [m/s], in place of the scenario's (0, the default: each
    /// target's own, or the safety stage's cruise speed); at most the speed ceiling. The default
    /// pipeline sets it from the variable `speed`: `pliant run --var speed=0.24`.
    #[serde(deserialize_with = "pliant_sdk::number_or_text")]
    pub speed_m_s: f64,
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
    speed_m_s: f64,
    next: usize,
}

impl Stage for TargetScript {
    type Inputs<'a> = TargetScriptInputs<'a>;
    type Outputs<'a> = TargetScriptOutputs<'a>;

    fn create(config: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let c: TargetScriptConfig = parse_config(config)?;
        let ceiling = context.limits().cartesian_speed();
        if c.speed_m_s != 0.0 {
            Fields::of(config).at_most("speed_m_s", c.speed_m_s, ceiling)?;
        }
        let mut scenario = Scenario::load(&c.scenario)?;
        scenario.targets.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        Ok(TargetScript {
            scenario,
            speed_m_s: c.speed_m_s,
            next: 0,
        })
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        _i: TargetScriptInputs<'_>,
        mut o: TargetScriptOutputs<'_>,
    ) -> Result<(), StageError> {
        if let Some(t) = self.scenario.targets.get(self.next)
            && tick.time() >= t.at_s
        {
            self.next += 1;
            o.target.put(CartesianTarget {
                position: t.position,
                speed: if self.speed_m_s > 0.0 {
                    self.speed_m_s
                } else {
                    t.speed.unwrap_or(0.0)
                },
                id: self.next as u32,
                ..Default::default()
            });
        }
        Ok(())
    }
}

pliant_sdk::export_stage!(TargetScript, "target_script");

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::testing::TestStage;

    #[test]
    fn each_target_is_sent_once_at_its_time_with_a_new_id() {
        let path = std::env::temp_dir().join(format!("pliant-targets-{}.ron", std::process::id()));
        std::fs::write(&path, "Scenario(targets: [(at_s: 0.003, position: (0.3, 0.0, -0.3), speed: Some(0.2)), (at_s: 0.001, position: (0.2, 0.0, -0.3))])").unwrap();
        let mut t =
            TestStage::<TargetScript>::new(&format!("(scenario: {:?})", path.to_string_lossy()))
                .unwrap();
        let mut sent = Vec::new();
        for _ in 0..6 {
            t.step().unwrap();
            if let Some(target) = t.output::<CartesianTarget>("target") {
                sent.push((t.tick.seq(), target.id, target.position[0], target.speed));
            }
        }
        assert_eq!(sent, vec![(1, 1, 0.2, 0.0), (3, 2, 0.3, 0.2)]);
        std::fs::remove_file(path).ok();
    }
}
