//! Inverse kinematics of any serial chain ([`Chain`]), for arms that have no closed form in
//! pliant (6- and 7-axis arms from their URDF): damped least squares with the damping taken
//! from the error (Sugihara 2011, "Solvability-unconcerned inverse kinematics by the
//! Levenberg–Marquardt method": λ = ½‖e‖² + λ̄, so far from the target it is robust and near it
//! it converges as Gauss–Newton does), joint limits by clamping (a joint that would pass its
//! limit is held there and the step solved again without it), a posture task in the null
//! space of the Cartesian task, and a bounded step: each joint moves at most its speed limit
//! times the tick, the whole step scaled so its direction is kept.
//!
//! Two tasks: the tip's position (3 rows; the orientation is free — what the thesis's
//! position-only admittance needs), or its pose (6 rows: position and orientation, the
//! orientation weighted by [`IkSettings::orientation_weight`] [m/rad]).

use nalgebra::{DMatrix, DVector, UnitQuaternion, Vector3};

use crate::chain::{Chain, Motion};

/// What the tip should do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkTarget {
    /// The tip's position in the base frame [m].
    pub position: Vector3<f64>,
    /// Its orientation in the base frame, or `None` to leave it free.
    pub orientation: Option<UnitQuaternion<f64>>,
}

/// How the solver works.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSettings {
    /// The damping's floor λ̄ [m²] (keeps a singular Jacobian invertible).
    pub damping_floor: f64,
    /// Metres per radian of orientation error in the pose task.
    pub orientation_weight: f64,
    /// Gain of the posture task in the null space [1/iteration], 0–1.
    pub posture_gain: f64,
    /// A joint stays this far inside its limits [rad or m].
    pub limit_margin: f64,
}

impl Default for IkSettings {
    fn default() -> Self {
        IkSettings {
            damping_floor: 1e-6,
            orientation_weight: 0.2,
            posture_gain: 0.1,
            limit_margin: 1e-9,
        }
    }
}

/// Why a solve ended without reaching its tolerance.
#[derive(Debug, Clone, PartialEq)]
pub struct Unreached {
    /// The joints it ended at (within the limits).
    pub q: Vec<f64>,
    /// The position error left [m].
    pub position_error: f64,
    /// The orientation error left [rad] (0 for a position task).
    pub orientation_error: f64,
}

impl std::fmt::Display for Unreached {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the target is not reached within the joint limits: {:.3e} m and {:.3e} rad remain",
            self.position_error, self.orientation_error
        )
    }
}

/// The task error at `q`: position rows [m], then (pose task) the weighted orientation error
/// (the rotation vector from the tip's orientation to the target's, in the base frame).
fn task_error(chain: &Chain, q: &[f64], target: &IkTarget, w: f64) -> (DVector<f64>, f64, f64) {
    let tip = chain.fk(q);
    let dp = target.position - tip.translation.vector;
    match target.orientation {
        None => (DVector::from_column_slice(dp.as_slice()), dp.norm(), 0.0),
        Some(r) => {
            let dr = (r * tip.rotation.inverse()).scaled_axis();
            let mut e = DVector::zeros(6);
            e.fixed_rows_mut::<3>(0).copy_from(&dp);
            e.fixed_rows_mut::<3>(3).copy_from(&(dr * w));
            (e, dp.norm(), dr.norm())
        }
    }
}

/// The movable joints' limits, shrunk by the margin.
fn limits(chain: &Chain, margin: f64) -> Vec<(f64, f64)> {
    chain
        .movable()
        .map(|j| (j.limits.0 + margin, j.limits.1 - margin))
        .collect()
}

/// One damped least-squares update from `q` (not bounded in size): the Cartesian task, the
/// posture in its null space, joints that would pass a limit held at it.
fn update(
    chain: &Chain,
    q: &[f64],
    target: &IkTarget,
    posture: Option<&[f64]>,
    s: &IkSettings,
) -> (Vec<f64>, f64, f64) {
    let n = chain.dof();
    let (e, pe, oe) = task_error(chain, q, target, s.orientation_weight);
    let mut jac = chain.jacobian(q);
    let rows = e.len();
    if rows == 3 {
        jac = jac.rows(0, 3).into_owned();
    } else {
        jac.rows_mut(3, 3).scale_mut(s.orientation_weight);
    }
    let lim = limits(chain, s.limit_margin);
    let lambda = 0.5 * e.norm_squared() + s.damping_floor;
    // Joints held at a limit they would pass, and how far each moves to reach it.
    let mut held: Vec<Option<f64>> = vec![None; n];
    let mut dq = DVector::zeros(n);
    for _ in 0..=n {
        let mut j = jac.clone();
        let mut e_free = e.clone();
        for (k, h) in held.iter().enumerate() {
            if let Some(moved) = h {
                e_free -= jac.column(k) * *moved;
                j.column_mut(k).fill(0.0);
            }
        }
        let jjt = &j * j.transpose() + DMatrix::identity(rows, rows) * lambda;
        let Some(inv) = jjt.try_inverse() else { break };
        let pinv = j.transpose() * inv;
        dq = &pinv * &e_free;
        if let Some(p) = posture {
            let toward = DVector::from_iterator(
                n,
                (0..n).map(|k| {
                    if held[k].is_none() {
                        s.posture_gain * (p[k] - q[k])
                    } else {
                        0.0
                    }
                }),
            );
            let null = DMatrix::identity(n, n) - &pinv * &j;
            dq += null * toward;
        }
        let mut clamped = false;
        for k in 0..n {
            match held[k] {
                Some(moved) => dq[k] = moved,
                None => {
                    let v = q[k] + dq[k];
                    if v < lim[k].0 || v > lim[k].1 {
                        held[k] = Some(v.clamp(lim[k].0, lim[k].1) - q[k]);
                        clamped = true;
                    }
                }
            }
        }
        if !clamped {
            break;
        }
    }
    let next = (0..n)
        .map(|k| (q[k] + dq[k]).clamp(lim[k].0, lim[k].1))
        .collect();
    (next, pe, oe)
}

/// One tick of IK: the joints that move the tip toward `target` from `q`, each within its
/// limits and moving at most its speed limit × `dt` (the whole step scaled down when one would
/// move faster, so its direction is kept). Joints without a speed limit move freely.
pub fn step(
    chain: &Chain,
    q: &[f64],
    target: &IkTarget,
    posture: Option<&[f64]>,
    dt: f64,
    s: &IkSettings,
) -> Vec<f64> {
    let (next, _, _) = update(chain, q, target, posture, s);
    let mut scale: f64 = 1.0;
    for ((j, &a), &b) in chain.movable().zip(q).zip(&next) {
        let bound = j.max_speed * dt;
        let moved = (b - a).abs();
        if bound.is_finite() && moved > bound {
            scale = scale.min(bound / moved);
        }
    }
    let lim = limits(chain, s.limit_margin);
    q.iter()
        .zip(&next)
        .zip(&lim)
        .map(|((&a, &b), &(lo, hi))| (a + (b - a) * scale).clamp(lo.min(a), hi.max(a)))
        .collect()
}

/// Solves to `tolerance_m` (and `tolerance_m` rad for a pose) from `q0` in at most
/// `iterations` unbounded updates, every iterate within the limits.
pub fn solve(
    chain: &Chain,
    q0: &[f64],
    target: &IkTarget,
    posture: Option<&[f64]>,
    tolerance_m: f64,
    iterations: usize,
    s: &IkSettings,
) -> Result<Vec<f64>, Unreached> {
    let lim = limits(chain, s.limit_margin);
    let mut q: Vec<f64> = q0
        .iter()
        .zip(&lim)
        .map(|(&v, &(lo, hi))| v.clamp(lo, hi))
        .collect();
    // Near the solution the posture task would pull it off the target by its own small step:
    // it is let go once the task error is small.
    for _ in 0..iterations {
        let (_, pe, oe) = task_error(chain, &q, target, s.orientation_weight);
        if pe <= tolerance_m && oe <= tolerance_m {
            return Ok(q);
        }
        let pull = if pe > 1e-3 { posture } else { None };
        q = update(chain, &q, target, pull, s).0;
    }
    let (_, pe, oe) = task_error(chain, &q, target, s.orientation_weight);
    if pe <= tolerance_m && oe <= tolerance_m {
        Ok(q)
    } else {
        Err(Unreached {
            q,
            position_error: pe,
            orientation_error: oe,
        })
    }
}

/// Whether every joint of `q` lies within the chain's limits.
pub fn within_limits(chain: &Chain, q: &[f64]) -> bool {
    chain
        .movable()
        .zip(q)
        .all(|(j, &v)| j.motion == Motion::Fixed || (j.limits.0 <= v && v <= j.limits.1))
}
