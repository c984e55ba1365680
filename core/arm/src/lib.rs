//! # pliant-arm: the thesis arm as data and formulas
//!
//! Shared by the thesis stage plugins so that each formula exists once: forward and inverse
//! kinematics of the 4-DOF arm ([`kinematics`]), the thesis's units and calibration gains
//! ([`units`]), and the simulated world of the experiments — pushes, obstacles, targets and
//! sensor faults ([`scenario`]). SI units throughout; no iceoryx2, no runtime.

#![warn(missing_docs)]

pub mod admittance;
pub mod kinematics;
pub mod scenario;
pub mod units;

pub use kinematics::{ArmGeometry, IkError, JointLimits};
