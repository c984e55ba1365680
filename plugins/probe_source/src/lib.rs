//! `probe_source`: an example source stage. Each tick it publishes a [`Probe`] whose six
//! values are sine waves of the tick time, `amplitude · sin(2π · frequency_hz · t + k)`.

use pliant_sdk::{Probe, Stage, StageError, Tick, inputs, outputs, parse_config};

/// Configuration of `probe_source`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProbeSourceConfig {
    /// Peak value of each wave.
    pub amplitude: f64,
    /// Frequency of the waves [Hz].
    pub frequency_hz: f64,
    /// `Sine` (default) or `Counter`: every value is the tick number (the cheapest source,
    /// for framework benchmarks).
    pub signal: Signal,
}

/// What `probe_source` generates.
#[derive(serde::Deserialize, Default, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// Sine waves.
    #[default]
    Sine,
    /// The tick number.
    Counter,
}

impl Default for ProbeSourceConfig {
    fn default() -> Self {
        ProbeSourceConfig {
            amplitude: 1.0,
            frequency_hz: 1.0,
            signal: Signal::Sine,
        }
    }
}

inputs! {
    /// `probe_source` has no inputs.
    pub struct ProbeSourceInputs {}
}
outputs! {
    /// The generated signal.
    pub struct ProbeSourceOutputs { sample: Probe }
}

/// The stage.
pub struct ProbeSource {
    config: ProbeSourceConfig,
}

impl Stage for ProbeSource {
    type Inputs<'a> = ProbeSourceInputs<'a>;
    type Outputs<'a> = ProbeSourceOutputs<'a>;

    fn create(config: &str, _context: &pliant_sdk::Context<'_>) -> Result<Self, StageError> {
        let config: ProbeSourceConfig = parse_config(config)?;
        if !(config.frequency_hz.is_finite() && config.frequency_hz >= 0.0) {
            return Err("frequency_hz must be a finite number ≥ 0, for example 1.0".into());
        }
        Ok(ProbeSource { config })
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        _inputs: ProbeSourceInputs<'_>,
        mut outputs: ProbeSourceOutputs<'_>,
    ) -> Result<(), StageError> {
        if self.config.signal == Signal::Counter {
            outputs.sample.put(Probe {
                value: [tick.seq() as f64; 6],
                ..Default::default()
            });
            return Ok(());
        }
        let phase = core::f64::consts::TAU * self.config.frequency_hz * tick.time();
        let mut value = [0.0; 6];
        for (k, v) in value.iter_mut().enumerate() {
            *v = self.config.amplitude * (phase + k as f64).sin();
        }
        outputs.sample.put(Probe {
            value,
            ..Default::default()
        });
        Ok(())
    }
}

pliant_sdk::export_stage!(ProbeSource, "probe_source");
