//! # pliant-arm: the thesis arm as data and formulas
//!
//! Shared by the thesis stage plugins so that each formula exists once: forward and inverse
//! kinematics of the 4-DOF arm ([`kinematics`]), the thesis's units and calibration gains
//! ([`units`]), and the simulated world of the experiments — pushes, obstacles, targets and
//! sensor faults ([`scenario`]), and the robot description every thesis stage reads ([`robot`]).
//! SI units throughout; depends on the SDK (for the stage context and located errors), never
//! on iceoryx2 or the runtime.

#![warn(missing_docs)]

pub mod admittance;
pub mod chain;
pub mod chain_ik;
pub mod kinematics;
pub mod robot;
pub mod scenario;
pub mod units;
pub mod urdf;
pub mod wrist;

pub use kinematics::{ArmGeometry, IkError, JointLimits, JointViolation};
pub use robot::{Drives, Robot, SensorMount, THESIS_ARM_RON, Tool, thesis_context};
pub use wrist::{ArmJoints, ChainArm, ThesisArm, WristKinematics};
