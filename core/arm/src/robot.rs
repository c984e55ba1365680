//! The robot description: the whole arm in one RON file (`robots/thesis_arm.ron`), named once
//! by the pipeline and read by every stage that needs the arm ([`Robot::from_context`]).
//!
//! Ranges (checked when a stage is created, errors located in the robot file): link lengths
//! 0 < L ≤ 5 m; posture coefficients −100…100; `side` ±1; joint ranges within −2π…2π with
//! min < max; joint speeds above 0 and at most the pipeline's joint speed ceiling
//! ([`pliant_sdk::MotionLimits::joint_speed_rad_s`]); gear ratios 0 < n ≤ 100 000; encoder
//! counts 1…10⁹ per turn; sensor mounting angles −2π…2π; tool mass 0…50 kg, centre of
//! gravity within 1 m of the sensor.

use serde::Deserialize;

use crate::kinematics::{ArmGeometry, JointLimits};
use pliant_sdk::{Context, Fields, MotionLimits, StageError};

/// The arm: geometry, joints, drives, sensor mounting and tool.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename = "Robot", deny_unknown_fields)]
pub struct Robot {
    /// A name for messages.
    pub name: String,
    /// Link lengths and posture.
    pub geometry: ArmGeometry,
    /// Joint ranges and speeds.
    pub joints: JointLimits,
    /// Gears and encoders of the drives.
    pub drives: Drives,
    /// Where the wrist force/torque sensor sits.
    pub sensor: SensorMount,
    /// A tool on the sensor whose weight is compensated, if any.
    pub tool: Option<Tool>,
}

/// Gears and encoders of the four drives (Maxon EPOS in the thesis).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Drives {
    /// Gear ratios of θ1…θ4 (motor turns per joint turn).
    pub gear_ratios: [f64; 4],
    /// Encoder counts per motor turn (quadrature).
    pub encoder_counts_per_rev: f64,
}

impl Drives {
    /// Encoder increments per radian of joint `k` (θ1…θ4 = 0…3): counts per motor turn times
    /// the gear ratio, per 2π.
    pub fn counts_per_rad(&self, k: usize) -> f64 {
        self.encoder_counts_per_rev * self.gear_ratios[k] / core::f64::consts::TAU
    }
}

/// The sensor's mounting on the forearm.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorMount {
    /// Roll-pitch-yaw of the sensor frame in the wrist frame [rad].
    pub mounting_rpy: [f64; 3],
}

/// A tool hanging on the sensor.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tool {
    /// Mass [kg].
    pub mass_kg: f64,
    /// Centre of gravity in the sensor frame [m].
    pub cog: [f64; 3],
}

/// The thesis arm's description, `robots/thesis_arm.ron` (the one copy of its numbers).
pub const THESIS_ARM_RON: &str = include_str!("../../../robots/thesis_arm.ron");

/// The context a stage gets in a pipeline that names `robots/thesis_arm.ron` under the default
/// ceilings: for unit tests (`TestStage::new_in(config, thesis_context())`).
pub fn thesis_context() -> Context<'static> {
    Context::new(Some(THESIS_ARM_RON), MotionLimits::DEFAULT)
}

impl Robot {
    /// The thesis arm (`robots/thesis_arm.ron`).
    pub fn thesis() -> Robot {
        Robot::parse(THESIS_ARM_RON, &MotionLimits::DEFAULT)
            .expect("robots/thesis_arm.ron is valid")
    }

    /// The pipeline's robot description, for a stage that declares `USES_ROBOT`.
    pub fn from_context(context: &Context<'_>) -> Result<Robot, StageError> {
        Robot::parse(context.robot_text()?, context.limits())
    }

    /// Parses and checks a description's text under the ceilings `limits`.
    pub fn parse(text: &str, limits: &MotionLimits) -> Result<Robot, StageError> {
        let robot: Robot = pliant_sdk::parse_robot(text)?;
        robot.check(&Fields::of_robot(text), limits)?;
        Ok(robot)
    }

    /// The joints that put the wrist at `wrist` [m] from the zero pose (the start of a
    /// simulation: the scenario's `start`), or why there are none.
    pub fn joints_at(&self, wrist: [f64; 3]) -> Result<[f64; 4], String> {
        self.geometry
            .ik(&nalgebra::Vector3::from(wrist), &[0.0; 4], &self.joints)
            .map_err(|e| format!("the start {wrist:?} m: {e}"))
    }

    fn check(&self, f: &Fields<'_>, limits: &MotionLimits) -> Result<(), StageError> {
        let g = &self.geometry;
        f.positive("geometry.upper_arm", g.upper_arm, 5.0, "m")?;
        f.positive("geometry.forearm", g.forearm, 5.0, "m")?;
        f.within("geometry.posture_a", g.posture_a, -100.0, 100.0, "")?;
        f.within("geometry.posture_b", g.posture_b, -100.0, 100.0, "")?;
        if g.side != 1.0 && g.side != -1.0 {
            return Err(f.error(
                "geometry.side",
                format!(
                    "`geometry.side` = {}: write -1.0 (a right arm) or 1.0 (a left arm)",
                    g.side
                ),
            ));
        }
        let tau = core::f64::consts::TAU;
        let j = &self.joints;
        f.each_within("joints.min", &j.min, -tau, tau, "rad")?;
        f.each_within("joints.max", &j.max, -tau, tau, "rad")?;
        if let Some(k) = (0..4).find(|&k| j.min[k] >= j.max[k]) {
            return Err(f.error(
                "joints.max",
                format!(
                    "θ{} has min {} ≥ max {} rad: each joint's range must have min < max",
                    k + 1,
                    j.min[k],
                    j.max[k]
                ),
            ));
        }
        f.each_at_most("joints.max_speed", &j.max_speed, limits.joint_speed())?;
        f.each_positive("drives.gear_ratios", &self.drives.gear_ratios, 1e5, "")?;
        f.within(
            "drives.encoder_counts_per_rev",
            self.drives.encoder_counts_per_rev,
            1.0,
            1e9,
            "",
        )?;
        f.each_within(
            "sensor.mounting_rpy",
            &self.sensor.mounting_rpy,
            -tau,
            tau,
            "rad",
        )?;
        if let Some(t) = &self.tool {
            f.within("tool.mass_kg", t.mass_kg, 0.0, 50.0, "kg")?;
            f.each_within("tool.cog", &t.cog, -1.0, 1.0, "m")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::Origin;

    #[test]
    fn the_thesis_arm_parses_and_matches_table_2_1() {
        let r = Robot::thesis();
        assert_eq!(r.geometry.upper_arm + r.geometry.forearm, 0.522);
        assert!((r.joints.max_speed[2] - 57.6 * core::f64::consts::TAU / 60.0).abs() < 1e-15);
        assert_eq!(r.drives.gear_ratios, [480.0, 480.0, 120.0, 480.0]);
    }

    #[test]
    fn a_bad_value_is_located_in_the_robot_file() {
        let text = THESIS_ARM_RON.replace(
            "encoder_counts_per_rev: 2048.0",
            "encoder_counts_per_rev: 0.0",
        );
        let e = Robot::parse(&text, &MotionLimits::DEFAULT).unwrap_err();
        assert_eq!(e.origin, Origin::Robot);
        let (line, _) = e.location.expect("located");
        assert!(
            text.lines()
                .nth(line as usize - 1)
                .unwrap()
                .contains("encoder_counts_per_rev"),
            "{e:?}"
        );
        let text = THESIS_ARM_RON.replace("upper_arm: 0.270", "upper_arm: NaN");
        assert!(
            Robot::parse(&text, &MotionLimits::DEFAULT)
                .unwrap_err()
                .message
                .contains("upper_arm")
        );
        // A joint faster than the ceiling in force is refused unless the ceiling is raised.
        let slow = MotionLimits {
            joint_speed_rad_s: 2.0,
            ..MotionLimits::DEFAULT
        };
        let e = Robot::parse(THESIS_ARM_RON, &slow).unwrap_err();
        assert!(
            e.message.contains("joints.max_speed[2]") && e.message.contains("ceiling"),
            "{e:?}"
        );
    }
}
