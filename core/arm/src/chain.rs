//! Any serial arm from its URDF: the chain from the root link to a tip link (revolute,
//! prismatic and fixed joints), its forward kinematics and its geometric Jacobian — the
//! kinematics issue 28's stages will take from a description file instead of the thesis arm's
//! closed-form formulas. The URDF is read by `urdf-rs`; the formulas are URDF's own:
//! `T_child = T_parent · Trans(xyz) · RPY(roll, pitch, yaw) · Motion(axis, q)`.

use nalgebra::{DMatrix, Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

/// How a joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    /// About its axis by q [rad].
    Revolute,
    /// Along its axis by q [m].
    Prismatic,
    /// Not at all.
    Fixed,
}

/// One joint of the chain.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// Its name in the URDF.
    pub name: String,
    /// How it moves.
    pub motion: Motion,
    /// Its frame in the parent link's frame.
    pub origin: Isometry3<f64>,
    /// Its axis in its own frame (unit).
    pub axis: Unit<Vector3<f64>>,
    /// Lower and upper limit [rad or m] (−∞, ∞ for none).
    pub limits: (f64, f64),
    /// Speed limit [rad/s or m/s] (∞ for none).
    pub max_speed: f64,
}

/// Joint values in a stage's config: a list (`[0.0, -1.57, …]`), or the same list as a text
/// (`"[0.0, -1.57, …]"`, so a pipeline variable can give it: `start: "${start}"`); empty: none.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(untagged)]
pub enum JointValues {
    /// The values.
    List(Vec<f64>),
    /// A RON list as text.
    Text(String),
}

impl Default for JointValues {
    fn default() -> Self {
        JointValues::List(Vec::new())
    }
}

impl JointValues {
    /// The values (an empty text is none); what a text that is not a list of numbers is.
    pub fn values(&self) -> Result<Vec<f64>, String> {
        match self {
            JointValues::List(v) => Ok(v.clone()),
            JointValues::Text(t) if t.trim().is_empty() => Ok(Vec::new()),
            JointValues::Text(t) => ron::from_str::<Vec<f64>>(t).map_err(|e| {
                format!("{t:?} is not a list of joint values such as \"[0.0, -1.57, 1.57]\": {e}")
            }),
        }
    }
}

/// A serial chain, root link to tip link.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    /// The root link (the base frame).
    pub base: String,
    /// The tip link.
    pub tip: String,
    /// The joints from base to tip.
    pub joints: Vec<Joint>,
}

impl Chain {
    /// The chain of the URDF `text` from its root link to `tip` (default: the one leaf link;
    /// a tree with several leaves must name it). Continuous joints are revolute without limits;
    /// floating and planar joints are refused, named.
    pub fn from_urdf(text: &str, tip: Option<&str>) -> Result<Chain, String> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| format!("not a URDF: {e}"))?;
        let is_child = |l: &str| robot.joints.iter().any(|j| j.child.link == l);
        let roots: Vec<&str> = robot
            .links
            .iter()
            .map(|l| l.name.as_str())
            .filter(|l| !is_child(l))
            .collect();
        let [base] = roots[..] else {
            return Err(format!(
                "a URDF has one root link; this one has {}: {}",
                roots.len(),
                roots.join(", ")
            ));
        };
        let tip = match tip {
            Some(t) => t.to_string(),
            None => {
                let leaves: Vec<&str> = robot
                    .links
                    .iter()
                    .map(|l| l.name.as_str())
                    .filter(|l| !robot.joints.iter().any(|j| j.parent.link == *l))
                    .collect();
                match leaves[..] {
                    [one] => one.to_string(),
                    _ => {
                        return Err(format!(
                            "the URDF branches: name the tip link, one of {}",
                            leaves.join(", ")
                        ));
                    }
                }
            }
        };
        // Walk up from the tip to the root.
        let mut joints = Vec::new();
        let mut link = tip.clone();
        while link != base {
            let j = robot
                .joints
                .iter()
                .find(|j| j.child.link == link)
                .ok_or_else(|| format!("link `{link}` is not reached from the root `{base}`"))?;
            let motion = match j.joint_type {
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => Motion::Revolute,
                urdf_rs::JointType::Prismatic => Motion::Prismatic,
                urdf_rs::JointType::Fixed => Motion::Fixed,
                ref other => {
                    return Err(format!(
                        "joint `{}` is {other:?}: a serial arm's joints are revolute, continuous, prismatic or fixed",
                        j.name
                    ));
                }
            };
            let (x, y, z) = (j.origin.xyz[0], j.origin.xyz[1], j.origin.xyz[2]);
            let (r, p, w) = (j.origin.rpy[0], j.origin.rpy[1], j.origin.rpy[2]);
            let axis = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
            let numbers = [x, y, z, r, p, w, axis.x, axis.y, axis.z];
            if !numbers.iter().all(|v| v.is_finite())
                || j.limit.lower.is_nan()
                || j.limit.upper.is_nan()
                || j.limit.velocity.is_nan()
            {
                return Err(format!(
                    "joint `{}` has a number that is not finite in its origin, axis or limits",
                    j.name
                ));
            }
            if motion != Motion::Fixed && !(axis.norm() > 1e-12) {
                return Err(format!("joint `{}` has no axis", j.name));
            }
            let limited = matches!(
                j.joint_type,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Prismatic
            );
            joints.push(Joint {
                name: j.name.clone(),
                motion,
                origin: Isometry3::from_parts(
                    Translation3::new(x, y, z),
                    UnitQuaternion::from_euler_angles(r, p, w),
                ),
                axis: Unit::new_normalize(if axis.norm() > 1e-12 {
                    axis
                } else {
                    Vector3::z()
                }),
                limits: if limited {
                    (j.limit.lower, j.limit.upper)
                } else {
                    (f64::NEG_INFINITY, f64::INFINITY)
                },
                max_speed: if j.limit.velocity > 0.0 {
                    j.limit.velocity
                } else {
                    f64::INFINITY
                },
            });
            link = j.parent.link.clone();
        }
        joints.reverse();
        Ok(Chain {
            base: base.to_string(),
            tip,
            joints,
        })
    }

    /// The chain of the URDF file at `path` (a regular file; relative to the working
    /// directory), as [`Chain::from_urdf`]; errors name the file.
    pub fn load(path: &str, tip: Option<&str>) -> Result<Chain, String> {
        let text = pliant_sdk::files::read_text(path).map_err(|e| format!("URDF {path:?}: {e}"))?;
        Chain::from_urdf(&text, tip).map_err(|e| format!("URDF {path:?}: {e}"))
    }

    /// The arm a stage's config names (`urdf`, `tip`): loaded as [`Chain::load`], with 1 to
    /// [`pliant_sdk::MAX_ARM_JOINTS`] movable joints (what `ArmJointState` carries); an empty
    /// path says what to write.
    pub fn load_arm(urdf: &str, tip: Option<&str>) -> Result<Chain, String> {
        if urdf.is_empty() {
            return Err("name the arm's URDF: `urdf: \"robots/ur5e.urdf\"`".into());
        }
        let chain = Chain::load(urdf, tip)?;
        let n = chain.dof();
        if n == 0 || n > pliant_sdk::MAX_ARM_JOINTS {
            return Err(format!(
                "{urdf}: {n} movable joints; an arm has 1 to {}",
                pliant_sdk::MAX_ARM_JOINTS
            ));
        }
        Ok(chain)
    }

    /// The joint values a stage's `start` (or `name`d) config gives for this arm, `urdf` the
    /// file for messages: its list (the middle of each range when empty), one finite value per
    /// movable joint within its range, else what is wrong.
    pub fn start_joints(
        &self,
        values: &JointValues,
        name: &str,
        urdf: &str,
    ) -> Result<Vec<f64>, String> {
        let q = values.values().map_err(|e| format!("`{name}`: {e}"))?;
        let q = if q.is_empty() { self.mid_range() } else { q };
        let n = self.dof();
        if q.len() != n {
            return Err(format!("`{name}` has {} joints; {urdf} has {n}", q.len()));
        }
        for (k, (v, j)) in q.iter().zip(self.movable()).enumerate() {
            let (lo, hi) = j.limits;
            if !(v.is_finite() && lo <= *v && *v <= hi) {
                return Err(format!(
                    "`{name}` joint {k} = {v} is outside its range {lo} … {hi}"
                ));
            }
        }
        Ok(q)
    }

    /// The middle of each movable joint's range (±π for a joint without limits, clipped to
    /// ±3): a posture away from every limit.
    pub fn mid_range(&self) -> Vec<f64> {
        self.movable()
            .map(|j| 0.5 * (j.limits.0.max(-3.0) + j.limits.1.min(3.0)))
            .collect()
    }

    /// An upper bound of the tip's distance from the base frame's origin [m]: the lengths of
    /// every joint's offset, and each prismatic joint's longest travel.
    pub fn reach_bound(&self) -> f64 {
        self.joints
            .iter()
            .map(|j| {
                j.origin.translation.vector.norm()
                    + match j.motion {
                        Motion::Prismatic => j.limits.0.abs().max(j.limits.1.abs()),
                        _ => 0.0,
                    }
            })
            .sum()
    }

    /// The joints that move, base to tip (what `q` holds, in this order).
    pub fn movable(&self) -> impl Iterator<Item = &Joint> {
        self.joints.iter().filter(|j| j.motion != Motion::Fixed)
    }

    /// Degrees of freedom.
    pub fn dof(&self) -> usize {
        self.movable().count()
    }

    /// The tip link's pose in the base frame at `q` (composed joint by joint: no allocation).
    pub fn fk(&self, q: &[f64]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        let mut k = 0;
        for j in &self.joints {
            t *= j.origin;
            match j.motion {
                Motion::Revolute => {
                    t *= UnitQuaternion::from_axis_angle(&j.axis, q[k]);
                    k += 1;
                }
                Motion::Prismatic => {
                    t *= Translation3::from(j.axis.into_inner() * q[k]);
                    k += 1;
                }
                Motion::Fixed => {}
            }
        }
        t
    }

    /// The geometric Jacobian's columns at `q`, one per movable joint: `f(k, linear, angular)`
    /// — the tip origin's velocity [m/s] and the tip's angular velocity [rad/s], both in the
    /// base frame, per unit speed of joint k. No allocation.
    fn jacobian_columns(&self, q: &[f64], mut f: impl FnMut(usize, Vector3<f64>, Vector3<f64>)) {
        let tip = self.fk(q).translation.vector;
        let mut t = Isometry3::identity();
        let mut k = 0;
        for j in &self.joints {
            t *= j.origin;
            match j.motion {
                Motion::Revolute => {
                    t *= UnitQuaternion::from_axis_angle(&j.axis, q[k]);
                    // The axis is the same before and after the joint's own motion.
                    let z = t.rotation * j.axis.into_inner();
                    f(k, z.cross(&(tip - t.translation.vector)), z);
                    k += 1;
                }
                Motion::Prismatic => {
                    t *= Translation3::from(j.axis.into_inner() * q[k]);
                    f(k, t.rotation * j.axis.into_inner(), Vector3::zeros());
                    k += 1;
                }
                Motion::Fixed => {}
            }
        }
    }

    /// The geometric Jacobian at `q`, 6 × dof: rows 0–2 the tip origin's velocity [m/s], rows
    /// 3–5 the tip's angular velocity [rad/s], both in the base frame, per unit joint speed.
    pub fn jacobian(&self, q: &[f64]) -> DMatrix<f64> {
        let mut jac = DMatrix::zeros(6, self.dof());
        self.jacobian_columns(q, |k, v, w| {
            jac.fixed_view_mut::<3, 1>(0, k).copy_from(&v);
            jac.fixed_view_mut::<3, 1>(3, k).copy_from(&w);
        });
        jac
    }

    /// [`Chain::jacobian`] in fixed-size storage for an arm of at most
    /// [`pliant_sdk::MAX_ARM_JOINTS`] joints (the columns past the arm's are 0): the loop's,
    /// without the heap.
    pub fn jacobian_fixed(&self, q: &[f64]) -> ArmJacobian {
        let mut jac = ArmJacobian::zeros();
        self.jacobian_columns(q, |k, v, w| {
            if k < pliant_sdk::MAX_ARM_JOINTS {
                jac.fixed_view_mut::<3, 1>(0, k).copy_from(&v);
                jac.fixed_view_mut::<3, 1>(3, k).copy_from(&w);
            }
        });
        jac
    }
}

/// A geometric Jacobian in fixed-size storage: 6 rows, a column per joint up to
/// [`pliant_sdk::MAX_ARM_JOINTS`].
pub type ArmJacobian = nalgebra::SMatrix<f64, 6, { pliant_sdk::MAX_ARM_JOINTS }>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_thesis_urdf_as_a_chain_is_the_thesis_arms_kinematics() {
        let robot = crate::Robot::thesis();
        let chain = Chain::from_urdf(&crate::urdf::urdf(&robot), None).unwrap();
        assert_eq!(
            (chain.base.as_str(), chain.tip.as_str(), chain.dof()),
            ("base_link", "tool", 4)
        );
        assert_eq!(
            chain.joints[1].limits,
            (robot.joints.min[1], robot.joints.max[1])
        );
        for q in [[0.0; 4], [0.3, -0.2, 1.1, 0.7], [-2.0, 1.5, -3.0, -1.2]] {
            let p = chain.fk(&q).translation.vector;
            assert!((p - robot.geometry.fk(&q)).norm() < 1e-12, "{q:?}");
            // The Jacobian's linear rows are the derivative of the tip's position.
            let jac = chain.jacobian(&q);
            for k in 0..4 {
                let h = 1e-6;
                let (mut a, mut b) = (q, q);
                a[k] += h;
                b[k] -= h;
                let d =
                    (chain.fk(&a).translation.vector - chain.fk(&b).translation.vector) / (2.0 * h);
                for r in 0..3 {
                    assert!((jac[(r, k)] - d[r]).abs() < 1e-7, "∂p/∂q{k}");
                }
            }
        }
        let nan = crate::urdf::urdf(&robot).replace("xyz=\"0 0 -0.27\"", "xyz=\"0 0 nan\"");
        assert!(
            Chain::from_urdf(&nan, None)
                .unwrap_err()
                .contains("joint `joint4`")
        );
        assert!(
            Chain::from_urdf(
                "<robot name=\"x\"><link name=\"a\"/><link name=\"b\"/></robot>",
                None
            )
            .unwrap_err()
            .contains("one root link")
        );
    }
}
