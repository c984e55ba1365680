//! What the thesis stages need from an arm, for the thesis arm and for any serial arm from its
//! URDF: the wrist's position and the sensor's orientation from the joints, the joints that put
//! the wrist at a position (near a seed, within the limits), and the workspace to keep a point
//! in. A stage written once over [`WristKinematics`] runs on both — [`ThesisArm`] (the closed
//! form of [`crate::kinematics`], bit for bit what the thesis stages always computed) and
//! [`ChainArm`] (forward kinematics of a [`Chain`], damped least squares of
//! [`crate::chain_ik`]).

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use pliant_sdk::{ArmJointState, MAX_ARM_JOINTS};

use crate::chain::Chain;
use crate::chain_ik::{IkSettings, IkTarget, solve_fixed};
use crate::kinematics::{ArmGeometry, IkError, JointLimits};

/// An arm's kinematics as the thesis stages use them.
pub trait WristKinematics {
    /// One set of joint values.
    type Joints: Copy + core::fmt::Debug + PartialEq;

    /// The wrist's position [m, base frame].
    fn position(&self, q: &Self::Joints) -> Vector3<f64>;

    /// The wrist's position and the sensor's orientation (base ← sensor) from one FK.
    fn wrist(&self, q: &Self::Joints) -> (Vector3<f64>, Matrix3<f64>);

    /// The joints that put the wrist at `p`, near `seed`, every joint within its range.
    fn solve(&self, p: &Vector3<f64>, seed: &Self::Joints) -> Result<Self::Joints, IkError>;

    /// `p` moved into the workspace, `margin` inside its boundary.
    fn clamp_to_workspace(&self, p: &Vector3<f64>, margin: f64) -> Vector3<f64>;
}

/// The thesis arm: its closed-form geometry, joint ranges and sensor mounting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThesisArm {
    /// Link lengths and posture.
    pub geometry: ArmGeometry,
    /// Joint ranges and speeds.
    pub limits: JointLimits,
    /// The sensor's mounting on the wrist (wrist ← sensor).
    pub mounting: Matrix3<f64>,
}

impl ThesisArm {
    /// The arm a thesis robot description gives.
    pub fn of(robot: &crate::Robot) -> ThesisArm {
        ThesisArm {
            geometry: robot.geometry,
            limits: robot.joints,
            mounting: crate::kinematics::mounting_rotation(robot.sensor.mounting_rpy),
        }
    }
}

impl WristKinematics for ThesisArm {
    type Joints = [f64; 4];

    fn position(&self, q: &[f64; 4]) -> Vector3<f64> {
        self.geometry.fk(q)
    }

    fn wrist(&self, q: &[f64; 4]) -> (Vector3<f64>, Matrix3<f64>) {
        let (p, wrist) = self.geometry.wrist_pose(q);
        (p, wrist * self.mounting)
    }

    fn solve(&self, p: &Vector3<f64>, seed: &[f64; 4]) -> Result<[f64; 4], IkError> {
        self.geometry.ik(p, seed, &self.limits)
    }

    fn clamp_to_workspace(&self, p: &Vector3<f64>, margin: f64) -> Vector3<f64> {
        self.geometry.clamp_to_workspace(p, margin)
    }
}

/// The joint values of an arm from a URDF: the first `count` of `values` (what
/// [`ArmJointState`] carries), fixed-size so a stage holds them without the heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmJoints {
    /// Joint values [rad or m], base to tip; those past `count` are 0.
    pub values: [f64; MAX_ARM_JOINTS],
    /// How many joints.
    pub count: usize,
}

impl ArmJoints {
    /// The values of `q` (at most [`MAX_ARM_JOINTS`]).
    pub fn of(q: &[f64]) -> ArmJoints {
        let mut values = [0.0; MAX_ARM_JOINTS];
        let count = q.len().min(MAX_ARM_JOINTS);
        values[..count].copy_from_slice(&q[..count]);
        ArmJoints { values, count }
    }

    /// The joints used.
    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.count]
    }
}

/// Any serial arm from its URDF: the chain from the base to the wrist link (the sensor's, so
/// the sensor's orientation is the wrist's), solved by damped least squares.
#[derive(Debug, Clone)]
pub struct ChainArm {
    /// The chain, base to the wrist link.
    pub chain: Chain,
    /// The solver's settings.
    pub settings: IkSettings,
    /// How far from the base the wrist can be at most [m] ([`Chain::reach_bound`]).
    pub reach: f64,
    /// The wrist's orientation every solve keeps (base ← wrist), once [`ChainArm::hold`] set
    /// it; `None`: free (a position task).
    pub held: Option<UnitQuaternion<f64>>,
}

/// Iterations of one [`ChainArm::solve`] (a solve near its seed takes a handful).
const CHAIN_SOLVE_ITERATIONS: usize = 100;

impl ChainArm {
    /// The arm of `chain`.
    pub fn new(chain: Chain) -> ChainArm {
        ChainArm {
            reach: chain.reach_bound(),
            chain,
            settings: IkSettings::default(),
            held: None,
        }
    }

    /// From now on every solve keeps the wrist's orientation at joints `q` — on an arm of six
    /// joints or more; one of fewer cannot keep an orientation while it moves its wrist, and
    /// its orientation stays free.
    pub fn hold(&mut self, q: &ArmJoints) {
        if self.chain.dof() >= 6 {
            self.held = Some(self.chain.fk(q.as_slice()).rotation);
        }
    }

    /// The joints of `state` when they are this arm's (as many, all finite).
    pub fn joints_of(&self, state: &ArmJointState) -> Option<ArmJoints> {
        let n = state.count as usize;
        (n == self.chain.dof() && state.position[..n].iter().all(|v| v.is_finite()))
            .then(|| ArmJoints::of(&state.position[..n]))
    }
}

impl WristKinematics for ChainArm {
    type Joints = ArmJoints;

    fn position(&self, q: &ArmJoints) -> Vector3<f64> {
        self.chain.fk(q.as_slice()).translation.vector
    }

    fn wrist(&self, q: &ArmJoints) -> (Vector3<f64>, Matrix3<f64>) {
        let pose = self.chain.fk(q.as_slice());
        (
            pose.translation.vector,
            *pose.rotation.to_rotation_matrix().matrix(),
        )
    }

    fn solve(&self, p: &Vector3<f64>, seed: &ArmJoints) -> Result<ArmJoints, IkError> {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(IkError::NotFinite);
        }
        let distance = p.norm();
        if distance > self.reach {
            return Err(IkError::OutOfReach {
                distance,
                min: 0.0,
                max: self.reach,
            });
        }
        let target = IkTarget {
            position: *p,
            orientation: self.held,
        };
        solve_fixed(
            &self.chain,
            seed.as_slice(),
            &target,
            None,
            1e-9,
            CHAIN_SOLVE_ITERATIONS,
            &self.settings,
        )
        .map(|values| ArmJoints {
            values,
            count: seed.count,
        })
        .map_err(
            |(_, position_error, orientation_error)| IkError::Unreached {
                position_error,
                orientation_error,
            },
        )
    }

    /// Into the ball the links reach (`margin` inside it): the workspace's bound the URDF
    /// gives without a search (a point inside may still be out of reach within the limits;
    /// [`WristKinematics::solve`] says so).
    fn clamp_to_workspace(&self, p: &Vector3<f64>, margin: f64) -> Vector3<f64> {
        let d = p.norm();
        let hi = (self.reach - margin).max(0.0);
        if d > hi { p * (hi / d) } else { *p }
    }
}

/// What a thesis stage built for the thesis arm reads: the pipeline's robot description and
/// `JointState` (a stage's `mod arm` re-exports this, or [`any_arm`] when built with its
/// `chain` feature: one source, two arms).
pub mod thesis {
    pub use super::ThesisArm as Arm;
    pub use pliant_sdk::JointState as Joints;

    /// The stage reads the pipeline's robot description.
    pub const USES_ROBOT: bool = true;

    /// The thesis arm of the pipeline's robot description.
    pub fn load(context: &pliant_sdk::Context<'_>) -> Result<Arm, pliant_sdk::StageError> {
        Ok(Arm::of(&crate::Robot::from_context(context)?))
    }

    /// The joints a message holds.
    pub fn joints(_: &Arm, j: &Joints) -> Option<[f64; 4]> {
        Some(j.position)
    }
}

/// What a thesis stage built for any arm (feature `chain`) reads: the URDF its config names
/// and `ArmJointState`.
pub mod any_arm {
    pub use super::ChainArm as Arm;
    pub use pliant_sdk::ArmJointState as Joints;

    /// The arm comes from the stage's config, not the pipeline's robot description.
    pub const USES_ROBOT: bool = false;

    /// The arm of `urdf`, base to `tip` (its last link when `None`).
    pub fn load(urdf: &str, tip: Option<&str>) -> Result<Arm, pliant_sdk::StageError> {
        Ok(Arm::new(crate::chain::Chain::load_arm(urdf, tip)?))
    }

    /// The joints a message holds when they are this arm's (else `None`: another arm's, or
    /// not finite).
    pub fn joints(arm: &Arm, j: &Joints) -> Option<super::ArmJoints> {
        arm.joints_of(j)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_thesis_arm_computes_what_its_closed_form_does_bit_for_bit() {
        let robot = crate::Robot::parse(crate::THESIS_ARM_RON, &Default::default()).unwrap();
        let arm = ThesisArm::of(&robot);
        let q = [0.3, -0.2, 0.4, 1.1];
        assert_eq!(arm.position(&q), robot.geometry.fk(&q));
        let mounting = crate::kinematics::mounting_rotation(robot.sensor.mounting_rpy);
        assert_eq!(
            arm.wrist(&q).1,
            robot.geometry.sensor_orientation(&q, &mounting)
        );
        let p = robot.geometry.fk(&q);
        assert_eq!(
            arm.solve(&p, &q).unwrap(),
            robot.geometry.ik(&p, &q, &robot.joints).unwrap()
        );
    }

    #[test]
    fn a_chain_arm_holding_its_orientation_solves_the_position_and_keeps_the_orientation() {
        let mut arm = ChainArm::new(
            Chain::from_urdf(
                &std::fs::read_to_string(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/../../robots/panda.urdf"
                ))
                .unwrap(),
                Some("flange"),
            )
            .unwrap(),
        );
        let ready = ArmJoints::of(&[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]);
        arm.hold(&ready);
        let p = arm.position(&ready) + Vector3::new(0.05, -0.04, -0.06);
        let q = arm.solve(&p, &ready).unwrap();
        assert!((arm.position(&q) - p).norm() < 1e-9);
        // (the matrices' difference: acos near 0 would measure only to ~1e-8)
        let turned = (arm.wrist(&q).1 - arm.wrist(&ready).1).norm();
        assert!(turned < 1e-8, "the orientation turned by {turned}");
    }

    #[test]
    fn a_chain_arm_solves_a_reachable_wrist_position_and_refuses_beyond_its_reach() {
        let chain = Chain::from_urdf(
            &std::fs::read_to_string(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../robots/ur5e.urdf"
            ))
            .unwrap(),
            Some("flange"),
        )
        .unwrap();
        let arm = ChainArm::new(chain);
        let home = ArmJoints::of(&[0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]);
        let p = arm.position(&home) + Vector3::new(0.03, -0.02, 0.04);
        let q = arm.solve(&p, &home).unwrap();
        assert!((arm.position(&q) - p).norm() < 1e-9);
        assert_eq!(arm.wrist(&q).0, arm.position(&q));
        let far = Vector3::new(2.0, 0.0, 0.0);
        assert!(matches!(
            arm.solve(&far, &home),
            Err(IkError::OutOfReach { .. })
        ));
        assert!(arm.clamp_to_workspace(&far, 0.01).norm() <= arm.reach - 0.01 + 1e-12);
        assert!(matches!(
            arm.solve(&Vector3::new(f64::NAN, 0.0, 0.0), &home),
            Err(IkError::NotFinite)
        ));
    }
}
