//! `wrench_gain`: a pliant stage plugin.
//!
//! It reads a wrench and publishes it scaled by `gain`. Replace the ports, the config and
//! `step` with your own; docs/writing-a-stage.md is the one page to read, and the SDK's
//! documentation (`cargo doc -p pliant-sdk --open`) lists the message types.

use pliant_sdk::{Context, Fields, Stage, StageError, Tick, Wrench, inputs, outputs, parse_config};

/// Configuration, from the stage's `config: (…)` in pipeline.ron.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)] // an unknown key becomes a located error
pub struct Config {
    /// Factor applied to force and torque (−100…100).
    pub gain: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config { gain: 1.0 }
    }
}

inputs! {
    /// What the stage reads each tick (port name: message type).
    pub struct WrenchGainInputs { wrench: Wrench }
}
outputs! {
    /// What the stage writes each tick.
    pub struct WrenchGainOutputs { wrench: Wrench }
}

/// The stage's state.
pub struct WrenchGain {
    config: Config,
    /// Ticks run since `start`.
    ticks: u64,
}

impl Stage for WrenchGain {
    type Inputs<'a> = WrenchGainInputs<'a>;
    type Outputs<'a> = WrenchGainOutputs<'a>;

    /// Parse and check the config only: `pliant check` creates stages too. `context` holds
    /// the pipeline's motion ceilings (and, for a stage with `USES_ROBOT = true`, the robot
    /// description).
    fn create(text: &str, _context: &Context<'_>) -> Result<Self, StageError> {
        let config: Config = parse_config(text)?; // keeps the line and column of errors
        // Every number in a documented range (RON accepts NaN and inf), located at its field.
        Fields::of(text).within("gain", config.gain, -100.0, 100.0, "")?;
        Ok(WrenchGain { config, ticks: 0 })
    }

    /// Before the first tick: open files, sockets or devices here (an error ends the run
    /// before it starts, naming this stage).
    fn start(&mut self, _tick: &Tick) -> Result<(), StageError> {
        self.ticks = 0;
        Ok(())
    }

    fn step(
        &mut self,
        _tick: &mut Tick,
        inputs: WrenchGainInputs<'_>,
        mut outputs: WrenchGainOutputs<'_>,
    ) -> Result<(), StageError> {
        self.ticks += 1;
        // A stale input gives a stale output: write nothing, downstream stages see the age.
        let Some(w) = inputs.wrench.fresh() else {
            return Ok(());
        };
        let mut out = *w;
        for v in out.force.iter_mut().chain(out.torque.iter_mut()) {
            *v *= self.config.gain;
        }
        outputs.wrench.put(out);
        Ok(())
    }

    /// After the last tick (also after Ctrl-C): flush and close what `start` opened.
    fn stop(&mut self, _tick: &Tick) -> Result<(), StageError> {
        Ok(())
    }
}

pliant_sdk::export_stage!(WrenchGain, "wrench_gain");

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::testing::TestStage;

    #[test]
    fn scales_a_fresh_wrench_and_leaves_a_stale_one_alone() {
        let mut t = TestStage::<WrenchGain>::new("(gain: 2.0)").unwrap();
        let w = Wrench {
            force: [1.0, -2.0, 3.0],
            ..Default::default()
        };
        t.set_input("wrench", w);
        t.step().unwrap();
        assert_eq!(
            t.output::<Wrench>("wrench").unwrap().force,
            [2.0, -4.0, 6.0]
        );
        t.set_input_aged("wrench", w, 1);
        t.step().unwrap();
        assert!(
            t.output::<Wrench>("wrench").is_none(),
            "stale in, stale out"
        );
    }

    #[test]
    fn rejects_a_non_finite_gain() {
        assert!(TestStage::<WrenchGain>::create("(gain: inf)").is_err());
        assert!(TestStage::<WrenchGain>::create("(gain: 2.0)").is_ok());
    }
}
