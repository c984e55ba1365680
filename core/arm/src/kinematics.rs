//! Kinematics of the thesis arm (chapter 3), with the printed formulas repaired.
//!
//! Base frame: origin at the shoulder, the arm hangs along −Z at zero angles, +Y points to
//! the robot's left. FK (3.28): `T = Ry(θ1)·Rx(θ2)·Rz(θ3)·Tz(−L1)·Ry(θ4)·Tz(−L2)`.
//! IK: the "redundancy circle" method (3.10–3.32): the elbow lies on a circle around the
//! shoulder–wrist line; posture coefficients A, B pick the point; then the joint angles follow
//! from the elbow and the forearm. Repairs (see thesis-notes.md): the elbow is `p_m + k·γ`; the
//! circle's in-plane direction is `C·(ẑ × p)` (no division by p_x, with a fallback for vertical
//! p); quadrant-correct `atan2` everywhere; all four (θ2, θ4) branches are formed and the one
//! within the joint limits nearest the current joints is returned, so no joint jumps.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Joint ranges [rad] and speeds [rad/s] (Table 2.1); in the robot description's `joints`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    /// Lower limits [rad] of θ1…θ4.
    pub min: [f64; 4],
    /// Upper limits [rad] of θ1…θ4.
    pub max: [f64; 4],
    /// Continuous output speed limits [rad/s] of θ1…θ4 (Table 2.1: 14.4, 14.4, 57.6, 16 rpm).
    pub max_speed: [f64; 4],
}

impl Default for JointLimits {
    /// The thesis arm's (`robots/thesis_arm.ron`).
    fn default() -> Self {
        crate::Robot::thesis().joints
    }
}

impl JointLimits {
    /// Index of the first joint outside its range (no allocation: the IK's hot path).
    pub fn violated_joint(&self, q: &[f64; 4]) -> Option<usize> {
        (0..4).find(|&i| q[i] < self.min[i] - 1e-9 || q[i] > self.max[i] + 1e-9)
    }

    /// The first joint outside its range, with its value and range (no allocation: said by
    /// its `Display`).
    pub fn violation(&self, q: &[f64; 4]) -> Option<JointViolation> {
        self.violated_joint(q).map(|i| JointViolation {
            joint: i,
            value: q[i],
            min: self.min[i],
            max: self.max[i],
        })
    }
}

/// A joint outside its range: which (0-based), its value and range [rad].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointViolation {
    /// The joint, 0-based (θ1 is 0).
    pub joint: usize,
    /// Its value [rad].
    pub value: f64,
    /// Its range [rad].
    pub min: f64,
    /// Its range [rad].
    pub max: f64,
}

impl core::fmt::Display for JointViolation {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "θ{} = {:.1}° is outside its range {:.0}…{:.0}°",
            self.joint + 1,
            self.value.to_degrees(),
            self.min.to_degrees(),
            self.max.to_degrees()
        )
    }
}

/// Link lengths and posture of the arm; in the robot description's `geometry`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmGeometry {
    /// Upper arm L1 [m]. The thesis prints only L1 + L2 = 0.522 m (the start pose); the
    /// default split 0.270 / 0.252 m is ours.
    pub upper_arm: f64,
    /// Forearm L2 [m].
    pub forearm: f64,
    /// Posture coefficient A (along α, the horizontal direction ⟂ p). Default 0.3.
    pub posture_a: f64,
    /// Posture coefficient B (along β = α × p̂). Default −1.0: the elbow hangs below the
    /// shoulder–wrist line, the thesis's "natural posture".
    pub posture_b: f64,
    /// C of the thesis: −1 for the right arm, +1 for the left.
    pub side: f64,
}

impl Default for ArmGeometry {
    /// The thesis arm's (`robots/thesis_arm.ron`).
    fn default() -> Self {
        crate::Robot::thesis().geometry
    }
}

/// Why a wrist position has no joint solution.
#[derive(Debug, Clone, PartialEq)]
pub enum IkError {
    /// Farther than the arm reaches (or closer than it can fold).
    OutOfReach {
        /// Distance of the target from the shoulder [m].
        distance: f64,
        /// Smallest reachable distance [m].
        min: f64,
        /// Largest reachable distance [m].
        max: f64,
    },
    /// Not a finite position.
    NotFinite,
    /// Every branch puts some joint outside its range (the first branch's joint that is).
    /// A value, not a message: a failed solve in the loop allocates nothing.
    JointLimit(Option<JointViolation>),
    /// An arm from a URDF: the solve ended within the ranges this far from the target [m, rad].
    Unreached {
        /// Position error left [m].
        position_error: f64,
        /// Orientation error left [rad] (0 when the orientation is free).
        orientation_error: f64,
    },
}

impl core::fmt::Display for IkError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            IkError::OutOfReach { distance, min, max } => write!(
                f,
                "unreachable: the target is {:.1} mm from the shoulder, the arm reaches {:.1}…{:.1} mm",
                distance * 1e3,
                min * 1e3,
                max * 1e3
            ),
            IkError::NotFinite => write!(f, "the target is not a finite position"),
            IkError::JointLimit(Some(v)) => write!(f, "outside the joint limits: {v}"),
            IkError::JointLimit(None) => write!(f, "outside the joint limits: "),
            IkError::Unreached {
                position_error,
                orientation_error,
            } => write!(
                f,
                "not reached within the joint limits: {position_error:.3e} m and {orientation_error:.3e} rad remain"
            ),
        }
    }
}

fn rx(a: f64) -> Matrix3<f64> {
    rx_sc(a.sin_cos())
}
fn ry(a: f64) -> Matrix3<f64> {
    ry_sc(a.sin_cos())
}
/// Rotation about x by the angle of sine `s` and cosine `c`.
fn rx_sc((s, c): (f64, f64)) -> Matrix3<f64> {
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}
/// Rotation about y by the angle of sine `s` and cosine `c`.
fn ry_sc((s, c): (f64, f64)) -> Matrix3<f64> {
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}
fn rz(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

impl ArmGeometry {
    /// L1 + L2 [m].
    pub fn reach(&self) -> f64 {
        self.upper_arm + self.forearm
    }

    /// Wrist position [m] for joint angles [rad] (eq. 3.28).
    pub fn fk(&self, q: &[f64; 4]) -> Vector3<f64> {
        self.wrist_pose(q).0
    }

    /// Wrist position [m] and orientation (as [`ArmGeometry::fk`] and
    /// [`ArmGeometry::wrist_orientation`] give them, bit for bit) from one set of sines and
    /// cosines: for a stage that needs both.
    ///
    /// `Ry(θ1)Rx(θ2)Rz(θ3)` applied to `(0, 0, −L1) + Ry(θ4)(0, 0, −L2)`, and `Ry(θ1)Rx(θ2)Rz(θ3)Ry(θ4)`,
    /// written out: the products the 3×3 matrix products would form with their exact zeros and
    /// ones left out, the rest summed in the same order, so the result is theirs bit for bit
    /// (the six thesis scenarios record byte-identical frames) at a third of the arithmetic.
    pub fn wrist_pose(&self, q: &[f64; 4]) -> (Vector3<f64>, Matrix3<f64>) {
        let (s1, c1) = q[0].sin_cos();
        let (s2, c2) = q[1].sin_cos();
        let (s3, c3) = q[2].sin_cos();
        let (s4, c4) = q[3].sin_cos();
        // Ry(θ1)·Rx(θ2), row by row.
        let m = [
            [c1, s1 * s2, s1 * c2],
            [0.0, c2, -s2],
            [-s1, c1 * s2, c1 * c2],
        ];
        // ·Rz(θ3): columns (c3, s3, 0), (−s3, c3, 0), (0, 0, 1).
        let u = m.map(|r| [r[0] * c3 + r[1] * s3, r[0] * -s3 + r[1] * c3, r[2]]);
        // (0, 0, −L1) + Ry(θ4)·(0, 0, −L2) = (s4·(−L2), 0, −L1 + c4·(−L2)).
        let (l1, l2) = (-self.upper_arm, -self.forearm);
        let (vx, vz) = (s4 * l2, l1 + c4 * l2);
        let p = Vector3::from(u.map(|r| r[0] * vx + r[2] * vz));
        // ·Ry(θ4): columns (c4, 0, −s4), (0, 1, 0), (s4, 0, c4).
        let r = u.map(|r| [r[0] * c4 + r[2] * -s4, r[1], r[0] * s4 + r[2] * c4]);
        #[rustfmt::skip]
        let r = Matrix3::new(
            r[0][0], r[0][1], r[0][2],
            r[1][0], r[1][1], r[1][2],
            r[2][0], r[2][1], r[2][2],
        );
        (p, r)
    }

    /// Elbow position [m] (eq. 3.23).
    pub fn elbow(&self, q: &[f64; 4]) -> Vector3<f64> {
        (ry(q[0]) * rx(q[1])) * Vector3::new(0.0, 0.0, -self.upper_arm)
    }

    /// Orientation of the forearm (wrist) frame in the base frame: `Ry(θ1)Rx(θ2)Rz(θ3)Ry(θ4)`.
    pub fn wrist_orientation(&self, q: &[f64; 4]) -> Matrix3<f64> {
        self.wrist_pose(q).1
    }

    /// Joint angles that put the wrist at `p`, within `limits`, nearest to `current`.
    pub fn ik(
        &self,
        p: &Vector3<f64>,
        current: &[f64; 4],
        limits: &JointLimits,
    ) -> Result<[f64; 4], IkError> {
        let candidates = self.ik_candidates(p, current)?;
        let dist = |q: &[f64; 4]| -> f64 { (0..4).map(|i| (q[i] - current[i]).powi(2)).sum() };
        let best = candidates
            .iter()
            .filter(|q| limits.violated_joint(q).is_none())
            .min_by(|a, b| dist(a).total_cmp(&dist(b)));
        // The message is formatted only when there is no solution.
        best.copied()
            .ok_or_else(|| IkError::JointLimit(candidates.iter().find_map(|q| limits.violation(q))))
    }

    /// The four exact solution branches for `p` (both signs of cos θ2 and of sin θ4; some may
    /// coincide), angles wrapped to (−π, π].
    /// `current` fills in θ3 where it is undetermined (arm stretched straight).
    pub fn ik_candidates(
        &self,
        p: &Vector3<f64>,
        current: &[f64; 4],
    ) -> Result<[[f64; 4]; 4], IkError> {
        let (l1, l2) = (self.upper_arm, self.forearm);
        if !p.iter().all(|v| v.is_finite()) {
            return Err(IkError::NotFinite);
        }
        let d = p.norm();
        let (min, max) = ((l1 - l2).abs(), l1 + l2);
        if d > max + 1e-12 || d < min - 1e-12 || d < 1e-9 {
            return Err(IkError::OutOfReach {
                distance: d,
                min,
                max,
            });
        }
        // Steps 2–3: circle of possible elbows, centre p_m = t·p, radius R.
        let t = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d * d);
        let radius = (l1 * l1 - (t * d).powi(2)).max(0.0).sqrt();
        let pm = p * t;
        // Step 4 (repaired): α = C·(ẑ × p) normalised; β = α × p̂.
        let zxp = Vector3::new(-p.y, p.x, 0.0);
        let alpha = if zxp.norm() > 1e-9 * d {
            zxp.normalize() * self.side
        } else {
            Vector3::new(0.0, self.side, 0.0)
        };
        let beta = alpha.cross(&(p / d));
        // Step 5: γ = A·α + B·β; elbow = p_m + k·γ with k = R/|γ| (the printed k·γ misses p_m).
        let gamma = alpha * self.posture_a + beta * self.posture_b;
        let posture = if gamma.norm() > 1e-12 {
            gamma.normalize()
        } else {
            beta
        };
        // Near a vertical target α = ẑ × p turns fast with p (at exactly vertical it is
        // undefined), which would swing the elbow around the circle for a millimetre of wrist
        // motion. Within VERTICAL_CONE of vertical, blend the posture with the elbow direction
        // the arm has now, so the elbow stays put there: continuous in p and in `current`.
        let p_hat = p / d;
        let s = smoothstep(zxp.norm() / d / VERTICAL_CONE);
        let gamma = if s < 1.0 {
            let here = self.elbow(current) - pm;
            let here = here - p_hat * here.dot(&p_hat);
            match here.try_normalize(1e-9) {
                Some(here) => (posture * s + here * (1.0 - s))
                    .try_normalize(1e-9)
                    .unwrap_or(posture),
                None => posture,
            }
        } else {
            posture
        };
        let e = pm + gamma * radius;

        // Step 6: θ1, θ2 from the elbow, both signs of cos θ2 (branch A: cos θ2 ≥ 0, B: ≤ 0).
        // The rotations are built from the sines and cosines the elbow gives directly (no
        // sin/cos of the angles). B's angles follow from A's by half turns, which saves
        // six of the ten atan2 (the stage's largest cost): θ2_B = ±π − θ2_A,
        // θ1_B = θ1_A ± π, and B's upper-arm frame is A's turned half a turn about its z axis
        // (Ry(θ1+π)Rx(π−θ2) = Ry(θ1)Rx(θ2)Rz(π)), so B's forearm is A's with x and y negated
        // (bit for bit: the same products, signs flipped) — its θ4 the same, its two θ3
        // A's swapped. The half turns are rounded once more than an atan2 of their own
        // (≤ 1 ulp of π, 4.4e-16 rad).
        let h = (e.x * e.x + e.z * e.z).sqrt();
        let r2 = (e.y * e.y + h * h).sqrt();
        let th2_a = e.y.atan2(h);
        let th2_b = core::f64::consts::PI.copysign(e.y) - th2_a;
        let sc2_a = (e.y / r2, h / r2);
        let forearm =
            |sc1, sc2| -> Vector3<f64> { (ry_sc(sc1) * rx_sc(sc2)).transpose() * (p - e) };
        let (th1_a, th1_b, w_a, w_b) = if h > 1e-12 {
            let (s1, c1) = (-e.x / h, -e.z / h);
            let th1 = s1.atan2(c1);
            let w = forearm((s1, c1), sc2_a);
            (th1, half_turn(th1), w, Vector3::new(-w.x, -w.y, w.z))
        } else {
            // The elbow on the y axis: θ1 is free, kept from `current` in both branches.
            let sc1 = current[0].sin_cos();
            let w_b = forearm(sc1, (e.y / r2, -h / r2));
            (current[0], current[0], forearm(sc1, sc2_a), w_b)
        };
        // Step 7: θ3, θ4 from the forearm in the upper-arm frame,
        // w = (Ry(θ1)Rx(θ2))ᵀ (p − e) = Rz(θ3)·(−L2 s4, 0, −L2 c4), both signs of sin θ4.
        let wrist_a = wrist_angles(&w_a, l2, current[2]);
        let wrist_b = if h > 1e-12 {
            [(wrist_a[1].0, wrist_a[0].1), (wrist_a[0].0, wrist_a[1].1)]
        } else {
            wrist_angles(&w_b, l2, current[2])
        };
        let mut out = [[0.0; 4]; 4];
        for (k, (th1, th2, wrist)) in [(th1_a, th2_a, wrist_a), (th1_b, th2_b, wrist_b)]
            .into_iter()
            .enumerate()
        {
            for (j, (th3, th4)) in wrist.into_iter().enumerate() {
                out[2 * k + j] = [wrap(th1), wrap(th2), wrap(th3), wrap(th4)];
            }
        }
        Ok(out)
    }
}

/// θ3 and θ4 for the forearm `w` in the upper-arm frame, for sin θ4 ≥ 0 and ≤ 0 (θ3 is
/// `current_th3` where it is undetermined: the forearm along the upper arm).
fn wrist_angles(w: &Vector3<f64>, l2: f64, current_th3: f64) -> [(f64, f64); 2] {
    let c4 = (-w.z / l2).clamp(-1.0, 1.0);
    let s4_abs = (w.x * w.x + w.y * w.y).sqrt() / l2;
    // atan2 is odd in its first argument: the second branch's θ4 is −θ4.
    let th4 = s4_abs.atan2(c4);
    if s4_abs > 1e-12 {
        // sin θ4 < 0: θ3 = atan2(w.y, w.x); sin θ4 > 0: atan2(−w.y, −w.x), half a turn on.
        let th3 = w.y.atan2(w.x);
        [(half_turn(th3), th4), (th3, -th4)]
    } else {
        [(current_th3, th4), (current_th3, -th4)]
    }
}

/// The angle half a turn on from `a` ∈ [−π, π], in [−π, π]: atan2(−y, −x) from atan2(y, x).
fn half_turn(a: f64) -> f64 {
    if a > 0.0 {
        a - core::f64::consts::PI
    } else {
        a + core::f64::consts::PI
    }
}

/// Sine of the angle from vertical below which the IK keeps the current elbow direction
/// rather than the posture coefficients' (0.2 ≈ 11.5°).
const VERTICAL_CONE: f64 = 0.2;

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Wraps an angle to (−π, π].
#[inline]
pub fn wrap(a: f64) -> f64 {
    if a > -core::f64::consts::PI && a <= core::f64::consts::PI {
        return a; // the common case, and no fmod
    }
    wrap_far(a)
}

/// [`wrap`] beyond (−π, π]: out of line, so that the optimiser cannot compute its `fmod` (a
/// library call) on every path and select the result, as it did inline (3 % of the safety
/// stage's step in a profile).
#[cold]
#[inline(never)]
fn wrap_far(a: f64) -> f64 {
    let t = core::f64::consts::TAU;
    let mut r = a.rem_euclid(t);
    if r > core::f64::consts::PI {
        r -= t;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator, so the property tests need no extra crate.
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn fk_of_zero_hangs_straight_down_and_matches_the_printed_elbow() {
        let g = ArmGeometry::default();
        let p = g.fk(&[0.0; 4]);
        assert!((p - Vector3::new(0.0, 0.0, -0.522)).norm() < 1e-12);
        let q = [0.3, 0.4, -0.2, 0.9];
        let e = g.elbow(&q);
        let printed = Vector3::new(
            -g.upper_arm * q[0].sin() * q[1].cos(),
            g.upper_arm * q[1].sin(),
            -g.upper_arm * q[0].cos() * q[1].cos(),
        );
        assert!((e - printed).norm() < 1e-12);
    }

    #[test]
    fn the_written_out_wrist_pose_is_the_matrix_products_bit_for_bit() {
        let g = ArmGeometry::default();
        let mut rng = Lcg(11);
        for _ in 0..10_000 {
            let q: [f64; 4] = core::array::from_fn(|_| (rng.next() * 2.0 - 1.0) * 3.2);
            let upper = ry(q[0]) * rx(q[1]) * rz(q[2]);
            let elbow_joint = ry(q[3]);
            let p = upper
                * (Vector3::new(0.0, 0.0, -g.upper_arm)
                    + elbow_joint * Vector3::new(0.0, 0.0, -g.forearm));
            // `==`: equal values (a zero's sign may differ, nothing else).
            assert_eq!(g.wrist_pose(&q), (p, upper * elbow_joint), "at {q:?}");
        }
    }

    #[test]
    fn fk_of_ik_is_the_identity_over_the_reachable_workspace() {
        let g = ArmGeometry::default();
        let lim = JointLimits::default();
        let mut rng = Lcg(7);
        let mut solved = 0;
        for _ in 0..20_000 {
            let dir = Vector3::new(
                rng.next() * 2.0 - 1.0,
                rng.next() * 2.0 - 1.0,
                rng.next() * 2.0 - 1.0,
            );
            if dir.norm() < 1e-3 {
                continue;
            }
            let d = g.forearm.max(g.upper_arm) - g.forearm.min(g.upper_arm)
                + 1e-6
                + rng.next() * (g.reach() - 2e-6 - (g.upper_arm - g.forearm).abs());
            let p = dir.normalize() * d;
            let cands = g.ik_candidates(&p, &[0.0; 4]).unwrap();
            for (k, c) in cands.iter().enumerate() {
                assert!(
                    (g.fk(c) - p).norm() < 1e-9,
                    "branch {c:?} misses {p:?} by {}",
                    (g.fk(c) - p).norm()
                );
                // The branches in their documented order: cos θ2 ≥ 0 first, then ≤ 0; within
                // each, sin θ4 ≥ 0 then ≤ 0 (the half turns that derive B from A keep it).
                let (cos2, sin4) = (c[1].cos(), c[3].sin());
                assert!(
                    (if k < 2 { cos2 >= -1e-12 } else { cos2 <= 1e-12 })
                        && (if k % 2 == 0 {
                            sin4 >= -1e-12
                        } else {
                            sin4 <= 1e-12
                        }),
                    "branch {k} of {p:?}: {c:?}"
                );
            }
            if g.ik(&p, &[0.0; 4], &lim).is_ok() {
                solved += 1;
            }
        }
        assert!(
            solved > 5_000,
            "most of the workspace is within the joint limits ({solved})"
        );
    }

    #[test]
    fn the_elbow_lies_on_the_upper_arm_sphere() {
        // The printed formula (elbow = k·γ) fails this; the repaired p_m + k·γ holds it.
        let g = ArmGeometry::default();
        for p in [
            Vector3::new(0.3, -0.1, -0.1),
            Vector3::new(0.0, 0.0, -0.5),
            Vector3::new(-0.2, 0.2, -0.3),
        ] {
            let q = g.ik(&p, &[0.0; 4], &JointLimits::default()).unwrap();
            assert!((g.elbow(&q).norm() - g.upper_arm).abs() < 1e-12);
            assert!((g.fk(&q) - p).norm() < 1e-12);
        }
    }

    #[test]
    fn targets_with_zero_x_and_the_start_pose_are_not_singular() {
        let g = ArmGeometry::default();
        let lim = JointLimits::default();
        for p in [
            Vector3::new(0.0, 0.0, -0.522),
            Vector3::new(0.0, -0.2, -0.3),
            Vector3::new(0.0, 0.0, -0.4),
        ] {
            let q = g.ik(&p, &[0.0; 4], &lim).unwrap();
            assert!(q.iter().all(|v| v.is_finite()));
            assert!((g.fk(&q) - p).norm() < 1e-9, "{p:?}");
        }
    }

    #[test]
    fn the_safety_test_target_is_rejected_as_unreachable() {
        let g = ArmGeometry::default();
        let err = g
            .ik(
                &Vector3::new(0.45, -0.1, -0.3),
                &[0.0; 4],
                &JointLimits::default(),
            )
            .unwrap_err();
        assert!(matches!(err, IkError::OutOfReach { .. }));
        assert_eq!(
            err.to_string(),
            "unreachable: the target is 550.0 mm from the shoulder, the arm reaches 18.0…522.0 mm"
        );
        assert_eq!(
            g.ik(
                &Vector3::new(f64::NAN, 0.0, 0.0),
                &[0.0; 4],
                &JointLimits::default()
            ),
            Err(IkError::NotFinite)
        );
    }

    #[test]
    fn a_path_through_the_workspace_moves_every_joint_smoothly() {
        // Nearest-branch selection: along a straight line, no joint jumps (e.g. θ3 at ±180°).
        let g = ArmGeometry::default();
        let lim = JointLimits::default();
        let (a, b) = (
            Vector3::new(0.3, 0.1, -0.35),
            Vector3::new(0.3, -0.2, -0.35),
        );
        let mut q = g.ik(&a, &[0.0; 4], &lim).unwrap();
        for k in 1..=1000 {
            let p = a + (b - a) * (k as f64 / 1000.0);
            let next = g.ik(&p, &q, &lim).unwrap();
            for i in 0..4 {
                assert!(
                    (next[i] - q[i]).abs() < 0.01,
                    "joint {} jumps at step {k}: {} → {}",
                    i + 1,
                    q[i],
                    next[i]
                );
            }
            q = next;
        }
    }

    #[test]
    fn leaving_the_hanging_pose_does_not_swing_the_upper_arm() {
        // The experiments start hanging almost straight; micrometres of wrist motion there must
        // not turn θ1 or θ3 by degrees (the posture direction is undefined at vertical).
        let g = ArmGeometry::default();
        let lim = JointLimits::default();
        let (a, b) = (
            Vector3::new(0.0, 0.0, -0.518),
            Vector3::new(0.4, -0.1, -0.1),
        );
        let mut q = g.ik(&a, &[0.0; 4], &lim).unwrap();
        for jitter in [
            Vector3::new(1e-6, 0.0, 0.0),
            Vector3::new(0.0, -2e-6, 0.0),
            Vector3::new(-1e-6, 1e-6, 0.0),
        ] {
            let n = g.ik(&(a + jitter), &q, &lim).unwrap();
            for i in 0..4 {
                assert!(
                    (n[i] - q[i]).abs() < 1e-3,
                    "joint {} turned {} rad for a µm",
                    i + 1,
                    n[i] - q[i]
                );
            }
        }
        for k in 1..=2000 {
            let p = a + (b - a) * (k as f64 / 2000.0);
            let n = g.ik(&p, &q, &lim).unwrap();
            for i in 0..4 {
                assert!(
                    (n[i] - q[i]).abs() < 0.02,
                    "joint {} jumps at step {k}: {} → {}",
                    i + 1,
                    q[i],
                    n[i]
                );
            }
            q = n;
        }
    }

    #[test]
    fn rotations_preserve_norms() {
        let g = ArmGeometry::default();
        let mut rng = Lcg(3);
        for _ in 0..1000 {
            let q = [
                rng.next() * 6.0 - 3.0,
                rng.next() * 2.0 - 0.5,
                rng.next() * 6.0 - 3.0,
                rng.next() * 3.0 - 1.5,
            ];
            let r = g.wrist_orientation(&q);
            let v = Vector3::new(rng.next() - 0.5, rng.next() - 0.5, rng.next() - 0.5);
            assert!(((r * v).norm() - v.norm()).abs() < 1e-12);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
        }
    }
}

impl ArmGeometry {
    /// `p` moved radially into the reachable shell `[|L1−L2| + margin, L1 + L2 − margin]`.
    pub fn clamp_to_workspace(&self, p: &Vector3<f64>, margin: f64) -> Vector3<f64> {
        let d = p.norm();
        let (lo, hi) = (
            (self.upper_arm - self.forearm).abs() + margin,
            self.reach() - margin,
        );
        if d < 1e-12 {
            return Vector3::new(0.0, 0.0, -lo);
        }
        p * (d.clamp(lo, hi) / d)
    }

    /// Orientation of the force sensor in the base frame: the wrist orientation from FK times
    /// the sensor's mounting rotation. The one formula both the simulated sensor and the
    /// frame-rotation stage use.
    pub fn sensor_orientation(&self, q: &[f64; 4], mounting: &Matrix3<f64>) -> Matrix3<f64> {
        self.wrist_orientation(q) * mounting
    }
}

/// Rotation of a sensor mounting from roll, pitch, yaw [rad] (`Rz(yaw)·Ry(pitch)·Rx(roll)`).
pub fn mounting_rotation(rpy: [f64; 3]) -> Matrix3<f64> {
    rz(rpy[2]) * ry(rpy[1]) * rx(rpy[0])
}

/// The thesis's approximate frame rotation (4.2–4.6): rotate about X by φx = −θ3, then about
/// Z by φz = θ2, then about Y by φy = −90° + |θ1| + |θ4|.
pub fn thesis_euler_rotation(q: &[f64; 4]) -> Matrix3<f64> {
    let phi_x = -q[2];
    let phi_y = (-90f64).to_radians() + q[0].abs() + q[3].abs();
    let phi_z = q[1];
    ry(phi_y) * rz(phi_z) * rx(phi_x)
}
