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

use nalgebra::{Matrix6, SMatrix, SVector, UnitQuaternion, Vector3, Vector6};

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

/// Joint values in fixed-size storage: the first [`Chain::dof`] are the arm's.
pub type FixedJoints = [f64; N];

const N: usize = pliant_sdk::MAX_ARM_JOINTS;

/// The task error at `q`: position rows [m], then the weighted orientation error (the rotation
/// vector from the tip's orientation to the target's, in the base frame; 0 in a position
/// task).
fn task_error(chain: &Chain, q: &[f64], target: &IkTarget, w: f64) -> (Vector6<f64>, f64, f64) {
    let tip = chain.fk(q);
    let dp = target.position - tip.translation.vector;
    let mut e = Vector6::zeros();
    e.fixed_rows_mut::<3>(0).copy_from(&dp);
    match target.orientation {
        None => (e, dp.norm(), 0.0),
        Some(r) => {
            let dr = (r * tip.rotation.inverse()).scaled_axis();
            e.fixed_rows_mut::<3>(3).copy_from(&(dr * w));
            (e, dp.norm(), dr.norm())
        }
    }
}

/// The movable joints' limits, shrunk by the margin.
fn limits(chain: &Chain, margin: f64) -> [(f64, f64); N] {
    let mut lim = [(f64::NEG_INFINITY, f64::INFINITY); N];
    for (l, j) in lim.iter_mut().zip(chain.movable()) {
        *l = (j.limits.0 + margin, j.limits.1 - margin);
    }
    lim
}

/// The arm's joint count, at most [`pliant_sdk::MAX_ARM_JOINTS`] (what these functions hold).
fn dof(chain: &Chain) -> usize {
    let n = chain.dof();
    assert!(
        n <= N,
        "an arm of {n} joints: the IK holds at most {N} ([`Chain::load_arm`] refuses more)"
    );
    n
}

/// One damped least-squares update from `q` (not bounded in size): the Cartesian task, the
/// posture in its null space, joints that would pass a limit held at it. Fixed-size storage
/// throughout (a position task's orientation rows are 0): no allocation.
fn update(
    chain: &Chain,
    q: &[f64],
    target: &IkTarget,
    posture: Option<&[f64]>,
    s: &IkSettings,
) -> (FixedJoints, f64, f64) {
    let n = dof(chain);
    let (e, pe, oe) = task_error(chain, q, target, s.orientation_weight);
    let mut jac = chain.jacobian_fixed(q);
    if target.orientation.is_none() {
        jac.fixed_rows_mut::<3>(3).fill(0.0);
    } else {
        jac.fixed_rows_mut::<3>(3).scale_mut(s.orientation_weight);
    }
    let lim = limits(chain, s.limit_margin);
    let lambda = 0.5 * e.norm_squared() + s.damping_floor;
    // Joints held at a limit they would pass, and how far each moves to reach it.
    let mut held: [Option<f64>; N] = [None; N];
    let mut dq = SVector::<f64, N>::zeros();
    for _ in 0..=n {
        let mut j = jac;
        let mut e_free = e;
        for (k, h) in held.iter().enumerate() {
            if let Some(moved) = h {
                e_free -= jac.column(k) * *moved;
                j.column_mut(k).fill(0.0);
            }
        }
        let jjt = j * j.transpose() + Matrix6::identity() * lambda;
        let Some(inv) = jjt.try_inverse() else { break };
        let pinv = j.transpose() * inv;
        dq = pinv * e_free;
        if let Some(p) = posture {
            let toward = SVector::<f64, N>::from_fn(|k, _| {
                if k < n && held[k].is_none() {
                    s.posture_gain * (p[k] - q[k])
                } else {
                    0.0
                }
            });
            let null = SMatrix::<f64, N, N>::identity() - pinv * j;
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
    let mut next = [0.0; N];
    for k in 0..n {
        next[k] = (q[k] + dq[k]).clamp(lim[k].0, lim[k].1);
    }
    (next, pe, oe)
}

/// [`step`] in fixed-size storage (the first [`Chain::dof`] values): no allocation.
pub fn step_fixed(
    chain: &Chain,
    q: &[f64],
    target: &IkTarget,
    posture: Option<&[f64]>,
    dt: f64,
    s: &IkSettings,
) -> FixedJoints {
    let n = dof(chain);
    let (next, _, _) = update(chain, q, target, posture, s);
    let mut scale: f64 = 1.0;
    for ((j, &a), &b) in chain.movable().zip(&q[..n]).zip(&next) {
        let bound = j.max_speed * dt;
        let moved = (b - a).abs();
        if bound.is_finite() && moved > bound {
            scale = scale.min(bound / moved);
        }
    }
    let lim = limits(chain, s.limit_margin);
    let mut out = [0.0; N];
    for k in 0..n {
        let (a, b, (lo, hi)) = (q[k], next[k], lim[k]);
        out[k] = (a + (b - a) * scale).clamp(lo.min(a), hi.max(a));
    }
    out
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
    step_fixed(chain, q, target, posture, dt, s)[..chain.dof()].to_vec()
}

/// [`solve`] in fixed-size storage (the first [`Chain::dof`] values): no allocation. Its
/// error: the joints it ended at, the position and orientation errors left.
#[allow(clippy::type_complexity)]
pub fn solve_fixed(
    chain: &Chain,
    q0: &[f64],
    target: &IkTarget,
    posture: Option<&[f64]>,
    tolerance_m: f64,
    iterations: usize,
    s: &IkSettings,
) -> Result<FixedJoints, (FixedJoints, f64, f64)> {
    let n = dof(chain);
    let lim = limits(chain, s.limit_margin);
    let mut q = [0.0; N];
    for k in 0..n {
        q[k] = q0[k].clamp(lim[k].0, lim[k].1);
    }
    // Near the solution the posture task would pull it off the target by its own small step:
    // it is let go once the task error is small.
    // The error is looked at after each of the `iterations` updates, and before the first.
    let mut done = 0;
    loop {
        let (_, pe, oe) = task_error(chain, &q[..n], target, s.orientation_weight);
        if pe <= tolerance_m && oe <= tolerance_m {
            return Ok(q);
        }
        if done == iterations {
            return Err((q, pe, oe));
        }
        let pull = if pe > 1e-3 { posture } else { None };
        q = update(chain, &q[..n], target, pull, s).0;
        done += 1;
    }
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
    let n = chain.dof();
    solve_fixed(chain, q0, target, posture, tolerance_m, iterations, s)
        .map(|q| q[..n].to_vec())
        .map_err(|(q, position_error, orientation_error)| Unreached {
            q: q[..n].to_vec(),
            position_error,
            orientation_error,
        })
}

/// Whether every joint of `q` lies within the chain's limits.
pub fn within_limits(chain: &Chain, q: &[f64]) -> bool {
    chain
        .movable()
        .zip(q)
        .all(|(j, &v)| j.motion == Motion::Fixed || (j.limits.0 <= v && v <= j.limits.1))
}
