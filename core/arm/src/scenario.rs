//! The simulated world of the thesis experiments: a person's push, obstacles felt at the wrist
//! point, scripted targets and sensor faults. Scenario files are RON (see `scenarios/`).

use nalgebra::Vector3;
use serde::Deserialize;

/// One scenario.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    /// Name, used for the run's output folder.
    pub name: String,
    /// Wrist position [m] at the start (the simulated drive starts there).
    pub start: [f64; 3],
    /// Length of the scenario [s]; the simulated sensor asks the runtime to stop after it.
    pub duration_s: f64,
    /// Forces a person applies to the wrist, in the base frame.
    pub pushes: Vec<Push>,
    /// Obstacles in the workspace.
    pub obstacles: Vec<Obstacle>,
    /// Targets for the motion mode, at given times.
    pub targets: Vec<TargetAt>,
    /// Sensor faults to inject.
    pub faults: Vec<SensorFault>,
    /// Standard deviation of the force noise per axis [N].
    pub noise_n: f64,
    /// Constant sensor offset per channel [counts] (what taring removes).
    pub bias_counts: [i32; 6],
    /// Seed of the noise generator: same seed, same run.
    pub seed: u64,
}

impl Default for Scenario {
    fn default() -> Self {
        Scenario {
            name: "idle".into(),
            start: [0.3, -0.1, -0.1],
            duration_s: 5.0,
            pushes: Vec::new(),
            obstacles: Vec::new(),
            targets: Vec::new(),
            faults: Vec::new(),
            noise_n: 0.0,
            bias_counts: [0; 6],
            seed: 1,
        }
    }
}

/// A push on the wrist.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum Push {
    /// A constant force [N] from `start_s` for `duration_s`.
    Constant {
        /// Start [s].
        start_s: f64,
        /// Length [s].
        duration_s: f64,
        /// Force [N], base frame.
        force: [f64; 3],
    },
    /// A force of constant magnitude turning in a plane: the wrist follows it around circles.
    Circles {
        /// Start [s].
        start_s: f64,
        /// Length [s].
        duration_s: f64,
        /// Magnitude [N].
        force_n: f64,
        /// Number of turns.
        turns: f64,
        /// Plane of the circles.
        plane: Plane,
    },
}

/// A coordinate plane of the base frame.
#[derive(Debug, Clone, Copy, Deserialize)]
pub enum Plane {
    /// x–y.
    XY,
    /// x–z.
    XZ,
    /// y–z.
    YZ,
}

/// An obstacle, felt as a spring–damper when the wrist point enters it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum Obstacle {
    /// A sphere.
    Sphere {
        /// Centre [m].
        center: [f64; 3],
        /// Radius [m].
        radius: f64,
        /// Contact stiffness [N/m].
        stiffness: f64,
        /// Contact damping [N·s/m].
        damping: f64,
    },
    /// An axis-aligned box.
    Box {
        /// Lower corner [m].
        min: [f64; 3],
        /// Upper corner [m].
        max: [f64; 3],
        /// Contact stiffness [N/m].
        stiffness: f64,
        /// Contact damping [N·s/m].
        damping: f64,
    },
}

/// A target for the motion mode.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetAt {
    /// When it is sent [s].
    pub at_s: f64,
    /// Wrist position [m].
    pub position: [f64; 3],
    /// Cruise speed [m/s]; `None` = the safety stage's default.
    #[serde(default)]
    pub speed: Option<f64>,
}

/// A sensor fault over a time window.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorFault {
    /// What goes wrong.
    pub kind: FaultKind,
    /// Start [s].
    pub start_s: f64,
    /// Length [s].
    pub duration_s: f64,
}

/// Kinds of sensor fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum FaultKind {
    /// No samples arrive.
    Dropout,
    /// The device reports invalid data (becomes NaN after calibration).
    NotANumber,
    /// Every channel at full scale.
    Saturation,
    /// The same sample repeats.
    Stuck,
}

impl Scenario {
    /// Reads a scenario file.
    pub fn load(path: &str) -> Result<Scenario, String> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            format!(
                "cannot read scenario `{path}`: {e} (paths are relative to the working directory)"
            )
        })?;
        ron::Options::default().from_str(&text).map_err(|e| {
            format!(
                "scenario `{path}`:{}:{}: {}",
                e.span.start.line, e.span.start.col, e.code
            )
        })
    }

    /// The person's push at time `t` [s], base frame [N].
    pub fn push_force(&self, t: f64) -> Vector3<f64> {
        let mut f = Vector3::zeros();
        for p in &self.pushes {
            match *p {
                Push::Constant {
                    start_s,
                    duration_s,
                    force,
                } if t >= start_s && t < start_s + duration_s => {
                    f += Vector3::from(force);
                }
                Push::Circles {
                    start_s,
                    duration_s,
                    force_n,
                    turns,
                    plane,
                } if t >= start_s && t < start_s + duration_s => {
                    let a = core::f64::consts::TAU * turns * (t - start_s) / duration_s;
                    let (c, s) = (force_n * a.cos(), force_n * a.sin());
                    f += match plane {
                        Plane::XY => Vector3::new(c, s, 0.0),
                        Plane::XZ => Vector3::new(c, 0.0, s),
                        Plane::YZ => Vector3::new(0.0, c, s),
                    };
                }
                _ => {}
            }
        }
        f
    }

    /// The force obstacles exert on a wrist at `p` moving with `v` [N], base frame.
    pub fn contact_force(&self, p: &Vector3<f64>, v: &Vector3<f64>) -> Vector3<f64> {
        let mut f = Vector3::zeros();
        for o in &self.obstacles {
            let (pen, n, k, c) = match *o {
                Obstacle::Sphere {
                    center,
                    radius,
                    stiffness,
                    damping,
                } => {
                    let r = p - Vector3::from(center);
                    let d = r.norm();
                    if d >= radius || d < 1e-12 {
                        continue;
                    }
                    (radius - d, r / d, stiffness, damping)
                }
                Obstacle::Box {
                    min,
                    max,
                    stiffness,
                    damping,
                } => {
                    let inside = (0..3).all(|i| p[i] > min[i] && p[i] < max[i]);
                    if !inside {
                        continue;
                    }
                    // Push out through the nearest face.
                    let mut best = (f64::INFINITY, Vector3::zeros());
                    for i in 0..3 {
                        let (lo, hi) = (p[i] - min[i], max[i] - p[i]);
                        let mut n = Vector3::zeros();
                        if lo < best.0 {
                            n[i] = -1.0;
                            best = (lo, n);
                        }
                        let mut n = Vector3::zeros();
                        if hi < best.0 {
                            n[i] = 1.0;
                            best = (hi, n);
                        }
                    }
                    (best.0, best.1, stiffness, damping)
                }
            };
            let normal_speed = v.dot(&n);
            let magnitude = (k * pen - c * normal_speed).max(0.0);
            f += n * magnitude;
        }
        f
    }

    /// The fault active at `t`, if any.
    pub fn fault_at(&self, t: f64) -> Option<FaultKind> {
        self.faults
            .iter()
            .find(|f| t >= f.start_s && t < f.start_s + f.duration_s)
            .map(|f| f.kind)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circles_have_constant_magnitude_and_turn() {
        let s = Scenario {
            pushes: vec![Push::Circles {
                start_s: 1.0,
                duration_s: 3.0,
                force_n: 4.0,
                turns: 3.0,
                plane: Plane::XY,
            }],
            ..Default::default()
        };
        assert_eq!(s.push_force(0.5), Vector3::zeros());
        assert!((s.push_force(1.0) - Vector3::new(4.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((s.push_force(1.25) - Vector3::new(0.0, 4.0, 0.0)).norm() < 1e-9);
        assert!((s.push_force(2.7).norm() - 4.0).abs() < 1e-12);
        assert_eq!(s.push_force(4.0), Vector3::zeros());
    }

    #[test]
    fn obstacles_push_outward_and_only_on_contact() {
        let s = Scenario {
            obstacles: vec![Obstacle::Sphere {
                center: [0.3, 0.0, -0.3],
                radius: 0.05,
                stiffness: 1000.0,
                damping: 0.0,
            }],
            ..Default::default()
        };
        let v = Vector3::zeros();
        assert_eq!(
            s.contact_force(&Vector3::new(0.3, 0.06, -0.3), &v),
            Vector3::zeros()
        );
        let f = s.contact_force(&Vector3::new(0.3, 0.049, -0.3), &v);
        assert!((f - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-9, "{f:?}");
        // Moving in adds damping force; moving out faster than the spring never pulls.
        let s2 = Scenario {
            obstacles: vec![Obstacle::Sphere {
                center: [0.0; 3],
                radius: 0.1,
                stiffness: 100.0,
                damping: 50.0,
            }],
            ..Default::default()
        };
        let p = Vector3::new(0.0, 0.099, 0.0);
        assert!(
            s2.contact_force(&p, &Vector3::new(0.0, -0.01, 0.0)).y > s2.contact_force(&p, &v).y
        );
        assert_eq!(
            s2.contact_force(&p, &Vector3::new(0.0, 1.0, 0.0)),
            Vector3::zeros()
        );
    }
}
