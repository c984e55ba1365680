//! `probe_relay`: an example stage that passes a [`Probe`] through, multiplied by `gain`.
//! A stale input gives a stale output: the relay writes nothing that tick.
//! Chains of relays are what the framework benchmarks measure.

use pliant_sdk::{Probe, Stage, StageError, Tick, inputs, outputs, parse_config};

/// Configuration of `probe_relay`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProbeRelayConfig {
    /// Factor applied to every value.
    pub gain: f64,
}

impl Default for ProbeRelayConfig {
    fn default() -> Self {
        ProbeRelayConfig { gain: 1.0 }
    }
}

inputs! {
    /// The signal to pass on.
    pub struct ProbeRelayInputs { input: Probe }
}
outputs! {
    /// The scaled signal.
    pub struct ProbeRelayOutputs { output: Probe }
}

/// The stage.
pub struct ProbeRelay {
    gain: f64,
}

impl Stage for ProbeRelay {
    type Inputs<'a> = ProbeRelayInputs<'a>;
    type Outputs<'a> = ProbeRelayOutputs<'a>;

    fn create(config: &str, _context: &pliant_sdk::Context<'_>) -> Result<Self, StageError> {
        let config: ProbeRelayConfig = parse_config(config)?;
        Ok(ProbeRelay { gain: config.gain })
    }

    fn step(
        &mut self,
        _tick: &mut Tick,
        inputs: ProbeRelayInputs<'_>,
        mut outputs: ProbeRelayOutputs<'_>,
    ) -> Result<(), StageError> {
        if let Some(input) = inputs.input.fresh() {
            let out = outputs.output.get_mut();
            for (o, i) in out.value.iter_mut().zip(input.value) {
                *o = i * self.gain;
            }
        }
        Ok(())
    }
}

pliant_sdk::export_stage!(ProbeRelay, "probe_relay");
