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
    /// A free upright cylinder standing on a table — a bottle. The wrist pushes it; pushed
    /// hard enough it slides (the push beats friction, μ·m·g) or rocks about the far edge of
    /// its base (the push's moment beats its weight's, P·h > m·g·r) and, once its centre of
    /// mass passes that edge, tips over and is no longer in the way. See [`World`].
    Bottle {
        /// Centre of its base on the table [m].
        base: [f64; 3],
        /// Radius [m].
        radius: f64,
        /// Height [m].
        height: f64,
        /// Mass [kg].
        mass_kg: f64,
        /// Friction coefficient with the table.
        friction: f64,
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
        let text = pliant_sdk::files::read_text(path).map_err(|e| {
            format!(
                "cannot read scenario `{path}`: {e} (paths are relative to the working directory)"
            )
        })?;
        let scenario: Scenario = ron::Options::default().from_str(&text).map_err(|e| {
            format!(
                "scenario `{path}`:{}:{}: {}",
                e.span.start.line, e.span.start.col, e.code
            )
        })?;
        scenario
            .check()
            .map_err(|why| format!("scenario `{path}`: {why}"))?;
        Ok(scenario)
    }

    /// Every obstacle is a body the simulation can step: finite numbers, positive sizes and
    /// mass, non-negative stiffness, damping and friction.
    pub fn check(&self) -> Result<(), String> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        for (k, o) in self.obstacles.iter().enumerate() {
            let ok = match *o {
                Obstacle::Sphere {
                    center,
                    radius,
                    stiffness,
                    damping,
                } => {
                    finite(&center)
                        && radius > 0.0
                        && finite(&[radius, stiffness, damping])
                        && stiffness >= 0.0
                        && damping >= 0.0
                }
                Obstacle::Box {
                    min,
                    max,
                    stiffness,
                    damping,
                } => {
                    finite(&min)
                        && finite(&max)
                        && (0..3).all(|i| min[i] < max[i])
                        && finite(&[stiffness, damping])
                        && stiffness >= 0.0
                        && damping >= 0.0
                }
                Obstacle::Bottle {
                    base,
                    radius,
                    height,
                    mass_kg,
                    friction,
                    stiffness,
                    damping,
                } => {
                    finite(&base)
                        && finite(&[radius, height, mass_kg, friction, stiffness, damping])
                        && radius > 0.0
                        && height > 0.0
                        && mass_kg > 0.0
                        && friction >= 0.0
                        && stiffness >= 0.0
                        && damping >= 0.0
                }
            };
            if !ok {
                return Err(format!(
                    "obstacle {} needs finite numbers, positive sizes and mass, and stiffness, damping and friction of 0 or more: {o:?}",
                    k + 1
                ));
            }
        }
        Ok(())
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

    /// The force the fixed obstacles exert on a wrist at `p` moving with `v` [N], base frame
    /// (bottles are free bodies: [`World::contact_force`] adds them).
    pub fn contact_force(&self, p: &Vector3<f64>, v: &Vector3<f64>) -> Vector3<f64> {
        let mut f = Vector3::zeros();
        for o in &self.obstacles {
            let (pen, n, k, c) = match *o {
                Obstacle::Bottle { .. } => continue,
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
            f += spring_damper(pen, &n, v, k, c);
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

/// The spring–damper force of a contact: `pen` deep along outward normal `n` [N].
fn spring_damper(pen: f64, n: &Vector3<f64>, v: &Vector3<f64>, k: f64, c: f64) -> Vector3<f64> {
    n * (k * pen - c * v.dot(n)).max(0.0)
}

/// Standard gravity [m/s²].
const G: f64 = crate::units::STANDARD_GRAVITY;

/// What happened to one bottle of the scenario.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BottleState {
    /// How far its base slid on the table [m].
    pub offset: [f64; 2],
    /// Tilt about the far edge of its base [rad] (0: upright).
    pub tilt: f64,
    /// Tilt rate [rad/s].
    tilt_rate: f64,
    /// Which way it leans (a horizontal unit vector; set when it starts to tilt).
    lean: [f64; 2],
    /// The largest tilt of the run [rad].
    pub max_tilt: f64,
    /// Time it tipped over [s], if it did.
    pub tipped_at_s: Option<f64>,
    /// The largest push the wrist gave it [N].
    pub peak_push_n: f64,
    /// Total distance slid [m].
    pub slid_m: f64,
}

impl BottleState {
    /// Where the bottle of `base`, `radius` and `height` is now: the centre of its cylinder
    /// [m] and the unit direction of its axis (up when it stands; tilted by `tilt` about the far
    /// edge of its base, towards `lean`; lying on the table once it tipped over).
    pub fn pose(&self, base: [f64; 3], radius: f64, height: f64) -> ([f64; 3], [f64; 3]) {
        let tilt = if self.tipped_at_s.is_some() {
            core::f64::consts::FRAC_PI_2
        } else {
            self.tilt
        };
        let lean = Vector3::new(self.lean[0], self.lean[1], 0.0);
        let up = Vector3::z();
        let pivot = Vector3::new(base[0] + self.offset[0], base[1] + self.offset[1], base[2])
            + lean * radius;
        let (s, c) = tilt.sin_cos();
        // The base's centre turned about the pivot, then half the height along the axis.
        let axis = up * c + lean * s;
        let base_centre = pivot - lean * (radius * c) + up * (radius * s);
        let centre = base_centre + axis * (height / 2.0);
        ([centre.x, centre.y, centre.z], [axis.x, axis.y, axis.z])
    }
}

/// The free bodies of a scenario and their state: the bottles, stepped with the wrist.
#[derive(Debug, Clone, Default)]
pub struct World {
    /// One state per `Obstacle::Bottle` of the scenario, in order.
    pub bottles: Vec<BottleState>,
}

impl World {
    /// The bottles of `scenario`, upright and in place.
    pub fn new(scenario: &Scenario) -> World {
        let n = scenario
            .obstacles
            .iter()
            .filter(|o| matches!(o, Obstacle::Bottle { .. }))
            .count();
        World {
            bottles: vec![BottleState::default(); n],
        }
    }

    /// The force every obstacle exerts on a wrist at `p` moving with `v` at time `t`, and one
    /// step `dt` of the bottles under the push they get back.
    pub fn contact_force(
        &mut self,
        scenario: &Scenario,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        t: f64,
        dt: f64,
    ) -> Vector3<f64> {
        let mut f = scenario.contact_force(p, v);
        let bottles = scenario.obstacles.iter().filter_map(|o| match *o {
            Obstacle::Bottle {
                base,
                radius,
                height,
                mass_kg,
                friction,
                stiffness,
                damping,
            } => Some((base, radius, height, mass_kg, friction, stiffness, damping)),
            _ => None,
        });
        for ((base, r, height, m, mu, k, c), s) in bottles.zip(&mut self.bottles) {
            if s.tipped_at_s.is_some() {
                continue; // lying on the table, out of the wrist's way
            }
            let axis = Vector3::new(base[0] + s.offset[0], base[1] + s.offset[1], base[2]);
            let h = p.z - axis.z;
            // Leaning, its side at the wrist's height has moved away by h·sin θ.
            let lean = h.max(0.0) * s.tilt.sin();
            let radial = Vector3::new(
                p.x - axis.x - s.lean[0] * lean,
                p.y - axis.y - s.lean[1] * lean,
                0.0,
            );
            let d = radial.norm();
            let push = if (0.0..=height).contains(&h) && d < r && d > 1e-9 {
                let n = radial / d;
                let on_wrist = spring_damper(r - d, &n, v, k, c);
                f += on_wrist;
                // The bottle gets the opposite push, horizontal, at height h.
                let p_n = on_wrist.norm();
                if s.tilt == 0.0 {
                    s.lean = [-n.x, -n.y]; // it would tip away from the wrist
                }
                s.peak_push_n = s.peak_push_n.max(p_n);
                // Sliding: friction holds up to μ·m·g; beyond it the base gives way, as far as
                // leaves the contact at what friction holds (quasi-static).
                let hold = mu * m * G;
                if p_n > hold && k > 0.0 {
                    let slide = (p_n - hold) / k;
                    s.offset[0] -= n.x * slide;
                    s.offset[1] -= n.y * slide;
                    s.slid_m += slide;
                }
                p_n
            } else {
                0.0
            };
            // Rocking about the far edge: I·θ'' = P·h·cos θ − m·g·(r·cos θ − (H/2)·sin θ), θ ≥ 0.
            let h_cm = height / 2.0;
            let inertia = m * (3.0 * r * r + height * height) / 12.0 + m * (r * r + h_cm * h_cm);
            let th = s.tilt;
            let torque = push * h.max(0.0) * th.cos() - m * G * (r * th.cos() - h_cm * th.sin());
            if th > 0.0 || torque > 0.0 {
                s.tilt_rate += torque / inertia * dt;
                s.tilt = (s.tilt + s.tilt_rate * dt).max(0.0);
                if s.tilt == 0.0 {
                    s.tilt_rate = 0.0; // back on its base
                }
            }
            s.max_tilt = s.max_tilt.max(s.tilt);
            // Its centre of mass past the edge: it falls.
            if s.tilt >= (r / h_cm).atan() {
                s.tipped_at_s = Some(t);
            }
        }
        f
    }
}

#[cfg(test)]
mod pose_tests {
    use super::*;

    #[test]
    fn a_standing_bottle_is_upright_and_a_tipped_one_lies_beside_its_far_edge() {
        let mut b = BottleState::default();
        let (c, a) = b.pose([0.3, 0.1, -0.4], 0.05, 0.3);
        assert_eq!((c, a), ([0.3, 0.1, -0.4 + 0.15], [0.0, 0.0, 1.0]));
        b.lean = [1.0, 0.0];
        b.tipped_at_s = Some(2.0);
        let (c, a) = b.pose([0.3, 0.1, -0.4], 0.05, 0.3);
        // Lying along +x, its base's rim on the far edge: the centre 0.05 + 0.15 beyond the
        // base centre at the pivot's side, one radius above the table.
        for (got, want) in c.iter().zip([0.3 + 0.05 + 0.15, 0.1, -0.4 + 0.05]) {
            assert!((got - want).abs() < 1e-12, "{c:?}");
        }
        for (got, want) in a.iter().zip([1.0, 0.0, 0.0]) {
            assert!((got - want).abs() < 1e-12, "{a:?}");
        }
    }
}

#[cfg(test)]
mod tests {
    fn bottle_world() -> (Scenario, World) {
        let s: Scenario = ron::from_str("Scenario(obstacles: [Bottle(base: (0.0, 0.0, 0.0), radius: 0.05, height: 0.3, mass_kg: 2.0, friction: 0.6, stiffness: 1500.0, damping: 10.0)])").unwrap();
        let w = World::new(&s);
        (s, w)
    }

    /// The wrist moves along +x at `h` with `speed` from x = −0.1 m until the push reaches
    /// `stop_at_n` (or for `seconds`); the bottle's state after.
    fn push(h: f64, speed: f64, stop_at_n: f64, seconds: f64) -> BottleState {
        let (s, mut w) = bottle_world();
        let dt = 1e-3;
        let mut x = -0.1;
        for k in 0..(seconds / dt) as usize {
            let p = Vector3::new(x, 0.0, h);
            let f = w.contact_force(&s, &p, &Vector3::new(speed, 0.0, 0.0), k as f64 * dt, dt);
            if f.norm() < stop_at_n {
                x += speed * dt;
            }
        }
        w.bottles[0]
    }

    #[test]
    fn a_bottle_without_mass_or_with_nan_is_refused() {
        for bad in ["mass_kg: 0.0", "radius: NaN", "friction: -0.1"] {
            let s: Scenario = ron::from_str(&format!(
                "Scenario(obstacles: [Bottle(base: (0.0, 0.0, 0.0), radius: {}, height: 0.3, mass_kg: {}, friction: {}, stiffness: 1500.0, damping: 10.0)])",
                if bad.starts_with("radius") { "NaN" } else { "0.05" },
                if bad.starts_with("mass") { "0.0" } else { "2.0" },
                if bad.starts_with("friction") { "-0.1" } else { "0.6" },
            ))
            .unwrap();
            assert!(s.check().unwrap_err().contains("obstacle 1"), "{bad}");
        }
        assert_eq!(bottle_world().0.check(), Ok(()));
    }

    #[test]
    fn a_gentle_push_leaves_the_bottle_standing_where_it_was() {
        let b = push(0.1, 0.05, 5.0, 3.0);
        assert!(b.peak_push_n > 4.9 && b.peak_push_n < 6.0, "{b:?}");
        assert_eq!((b.tilt, b.tipped_at_s, b.slid_m), (0.0, None, 0.0), "{b:?}");
    }

    #[test]
    fn a_push_high_enough_and_hard_enough_tips_it_over_before_it_slides() {
        // At h = 0.1 m it rocks from m·g·r/h = 9.8 N, below the 11.8 N friction holds.
        let b = push(0.1, 0.05, f64::INFINITY, 3.0);
        assert!(b.tipped_at_s.is_some(), "{b:?}");
        // Rocking lags the advancing wrist a little: the push overshoots friction briefly and
        // the base creeps a few millimetres, no more.
        assert!(b.peak_push_n < 12.5 && b.slid_m < 0.005, "{b:?}");
    }

    #[test]
    fn a_push_near_its_base_slides_it_instead() {
        let b = push(0.01, 0.05, f64::INFINITY, 3.0);
        assert_eq!(b.tipped_at_s, None, "{b:?}");
        assert!(b.slid_m > 0.05, "{b:?}");
        assert!(b.peak_push_n < 12.5, "friction holds it at μ·m·g: {b:?}");
    }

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
