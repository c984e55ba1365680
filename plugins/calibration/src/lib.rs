//! `calibration`: raw counts → force [N] and torque [N·m] in the sensor frame.
//!
//! `wrench = C · (counts − bias)` with a 6×6 calibration matrix C (default: the thesis's
//! per-axis gains of eq. 4.1, in SI). The bias is the mean of the first `tare_samples`
//! samples (the sensor must be unloaded then); until it is known the wrench carries
//! `Wrench::UNTARED`. A saturated channel sets `Wrench::SATURATED`; a sample the device marks
//! invalid becomes NaN with `Wrench::INVALID`; a repeated sample (stuck sensor) is not passed
//! on, so downstream sees the wrench go stale.

use pliant_arm::units::THESIS_FORCE_GAINS_N_PER_COUNT;
use pliant_sdk::{
    Context, Fields, FrameId, RawCounts, Stage, StageError, Tick, Wrench, inputs, outputs,
    parse_config,
};

/// Configuration of `calibration`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Row-major 6×6 matrix, counts → (Fx, Fy, Fz [N], Tx, Ty, Tz [N·m]). `None`: the thesis's gains.
    pub matrix: Option<[[f64; 6]; 6]>,
    /// How long the bias is averaged [s], from the first good sample; 0 disables taring.
    /// In seconds so it means the same at every loop rate (0.2 s: 200 samples at 1 kHz,
    /// 20 at 100 Hz).
    pub tare_s: f64,
    /// |counts| at or above this is saturation.
    pub saturation_counts: i32,
    /// How long the sensor's sample counter may repeat before the sensor counts as stuck [s]
    /// (its wrench then goes stale). At least one repeat is needed, whatever the rate.
    pub stuck_after_s: f64,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            matrix: None,
            tare_s: 0.1,
            saturation_counts: 32767,
            stuck_after_s: 0.002,
        }
    }
}

/// The thesis's gains as a diagonal matrix (torque gains: force gains × 0.01 m, nominal).
pub fn thesis_matrix() -> [[f64; 6]; 6] {
    let g = THESIS_FORCE_GAINS_N_PER_COUNT;
    let d = [g[0], g[1], g[2], g[0] * 0.01, g[1] * 0.01, g[2] * 0.01];
    core::array::from_fn(|i| core::array::from_fn(|j| if i == j { d[i] } else { 0.0 }))
}

inputs! {
    /// Raw counts from the sensor.
    pub struct CalibrationInputs { counts: RawCounts }
}
outputs! {
    /// The wrench in the sensor frame.
    pub struct CalibrationOutputs { wrench: Wrench }
}

/// The stage.
pub struct Calibration {
    matrix: [[f64; 6]; 6],
    config: CalibrationConfig,
    sum: [f64; 6],
    seen: u32,
    /// Time of validity of the first good sample of the tare [s].
    tare_from_s: Option<f64>,
    bias: Option<[f64; 6]>,
    last_sample: Option<u32>,
    /// How long the sample counter has repeated [s].
    repeated_s: f64,
}

impl Calibration {
    /// `C · (counts − bias)`.
    pub fn apply(&self, counts: &[i32; 6], bias: &[f64; 6]) -> [f64; 6] {
        core::array::from_fn(|i| {
            (0..6)
                .map(|j| self.matrix[i][j] * (counts[j] as f64 - bias[j]))
                .sum()
        })
    }
}

impl Stage for Calibration {
    type Inputs<'a> = CalibrationInputs<'a>;
    type Outputs<'a> = CalibrationOutputs<'a>;

    fn create(text: &str, _context: &Context<'_>) -> Result<Self, StageError> {
        let config: CalibrationConfig = parse_config(text)?;
        let matrix = config.matrix.unwrap_or_else(thesis_matrix);
        let f = Fields::of(text);
        for (k, row) in matrix.iter().enumerate() {
            f.each_within(&format!("matrix[{k}]"), row, -1e6, 1e6, "")?;
        }
        f.within("tare_s", config.tare_s, 0.0, 60.0, "s")?;
        f.within("stuck_after_s", config.stuck_after_s, 0.0, 10.0, "s")?;
        f.within(
            "saturation_counts",
            config.saturation_counts as f64,
            1.0,
            i32::MAX as f64,
            "counts",
        )?;
        let bias = (config.tare_s == 0.0).then_some([0.0; 6]);
        Ok(Calibration {
            matrix,
            config,
            sum: [0.0; 6],
            seen: 0,
            tare_from_s: None,
            bias,
            last_sample: None,
            repeated_s: 0.0,
        })
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        inputs: CalibrationInputs<'_>,
        mut outputs: CalibrationOutputs<'_>,
    ) -> Result<(), StageError> {
        let Some(raw) = inputs.counts.fresh() else {
            return Ok(());
        };
        if self.last_sample == Some(raw.sample) {
            self.repeated_s += tick.dt();
            // (a tolerance of a thousandth of a period against rounding)
            if self.repeated_s >= self.config.stuck_after_s - 1e-3 * tick.dt() {
                return Ok(()); // stuck: let the wrench go stale
            }
        } else {
            self.repeated_s = 0.0;
        }
        self.last_sample = Some(raw.sample);
        let mut w = Wrench {
            frame: FrameId::Sensor as u32,
            ..Default::default()
        };
        if raw.status & RawCounts::STATUS_INVALID != 0 {
            w.force = [f64::NAN; 3];
            w.torque = [f64::NAN; 3];
            w.flags |= Wrench::INVALID;
            outputs.wrench.put(w);
            return Ok(());
        }
        let saturated = raw.status & RawCounts::STATUS_SATURATED != 0
            || raw
                .counts
                .iter()
                .any(|c| c.abs() >= self.config.saturation_counts);
        if saturated {
            w.flags |= Wrench::SATURATED;
        }
        if self.bias.is_none() && !saturated {
            for (s, c) in self.sum.iter_mut().zip(raw.counts) {
                *s += c as f64;
            }
            self.seen += 1;
            let from = *self.tare_from_s.get_or_insert(tick.time());
            // A sample stands for one period: the tare is done when its samples cover tare_s.
            if tick.time() - from + tick.dt() >= self.config.tare_s - 1e-3 * tick.dt() {
                self.bias = Some(self.sum.map(|s| s / self.seen as f64));
            }
        }
        let bias = match self.bias {
            Some(b) => b,
            None => {
                w.flags |= Wrench::UNTARED;
                [0.0; 6]
            }
        };
        let v = self.apply(&raw.counts, &bias);
        w.force = [v[0], v[1], v[2]];
        w.torque = [v[3], v[4], v[5]];
        outputs.wrench.put(w);
        Ok(())
    }
}

pliant_sdk::export_stage!(Calibration, "calibration");

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx() -> Context<'static> {
        Context::new(None, pliant_sdk::MotionLimits::DEFAULT)
    }

    #[test]
    fn thesis_gains_turn_counts_into_newtons() {
        let c = Calibration::create("(tare_s: 0.0)", &ctx()).unwrap();
        let f = c.apply(&[1000, 1000, 1000, 0, 0, 0], &[0.0; 6]);
        // eq. (4.1): Fx = 0.566153592·Dx/9.8 thesis units; one unit ≈ 0.0961 N.
        assert!((f[0] - 5.552).abs() < 1e-3, "{f:?}");
        assert!((f[1] - 5.264).abs() < 1e-3);
        assert!((f[2] - 14.028).abs() < 1e-2);
    }

    #[test]
    fn a_custom_matrix_couples_channels() {
        let c = Calibration::create("(tare_s: 0.0, matrix: Some(((1.0, 0.5, 0.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 0.0, 0.0, 1.0))))", &ctx()).unwrap();
        assert_eq!(
            c.apply(&[2, 4, 0, 0, 0, 0], &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0])[0],
            1.0 + 2.0
        );
    }

    #[test]
    fn taring_removes_the_bias_and_bad_samples_are_flagged() {
        use pliant_sdk::testing::TestStage;
        let mut t = TestStage::<Calibration>::new("(tare_s: 0.003)").unwrap();
        let mut n = 0;
        let mut feed = |t: &mut TestStage<Calibration>, counts: [i32; 6], status: u32| {
            n += 1;
            t.set_input(
                "counts",
                RawCounts {
                    counts,
                    status,
                    sample: n,
                    ..Default::default()
                },
            );
            t.step().unwrap();
            t.output::<Wrench>("wrench")
        };
        for _ in 0..2 {
            assert!(feed(&mut t, [100, 0, 0, 0, 0, 0], 0).unwrap().flags & Wrench::UNTARED != 0);
        }
        feed(&mut t, [100, 0, 0, 0, 0, 0], 0);
        let w = feed(&mut t, [1100, 0, 0, 0, 0, 0], 0).unwrap();
        assert_eq!(w.flags, 0);
        assert!(
            (w.force[0] - 1000.0 * THESIS_FORCE_GAINS_N_PER_COUNT[0]).abs() < 1e-9,
            "bias removed: {w:?}"
        );
        assert!(feed(&mut t, [32767, 0, 0, 0, 0, 0], 0).unwrap().flags & Wrench::SATURATED != 0);
        let bad = feed(&mut t, [0; 6], RawCounts::STATUS_INVALID).unwrap();
        assert!(bad.flags & Wrench::INVALID != 0 && bad.force[0].is_nan());
        // A stuck sensor (the same sample again and again) goes stale.
        t.set_input(
            "counts",
            RawCounts {
                counts: [5; 6],
                sample: 99,
                ..Default::default()
            },
        );
        t.step().unwrap();
        t.step().unwrap();
        t.step().unwrap();
        assert!(t.output::<Wrench>("wrench").is_none());
    }

    #[test]
    fn bad_configs_are_rejected_with_their_position() {
        let e = Calibration::create("(tare: 3)", &ctx())
            .err()
            .expect("rejected");
        assert_eq!(e.location, Some((1, 2)));
        assert!(e.message.contains("tare_s"), "{}", e.message);
        let e = Calibration::create("(tare_s: -1.0)", &ctx())
            .err()
            .expect("rejected");
        assert!(e.message.contains("`tare_s` = -1 s"), "{}", e.message);
        assert!(Calibration::create("(stuck_after_s: inf)", &ctx()).is_err());
    }

    #[test]
    fn the_tare_lasts_the_same_time_at_every_rate() {
        use pliant_sdk::testing::TestStage;
        for (rate, samples) in [(100.0, 20u32), (1000.0, 200), (4000.0, 800)] {
            let mut t = TestStage::<Calibration>::create("(tare_s: 0.2)").unwrap();
            t.tick = Tick::simulated(0, 1.0 / rate);
            t.start().unwrap();
            let mut untared = 0;
            for n in 1..=samples + 5 {
                t.set_input(
                    "counts",
                    RawCounts {
                        counts: [7; 6],
                        sample: n,
                        ..Default::default()
                    },
                );
                t.step().unwrap();
                if t.output::<Wrench>("wrench").unwrap().flags & Wrench::UNTARED != 0 {
                    untared += 1;
                }
            }
            assert_eq!(
                untared,
                samples - 1,
                "at {rate} Hz the bias is ready with sample {samples}"
            );
        }
    }
}
