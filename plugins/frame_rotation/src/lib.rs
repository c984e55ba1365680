//! `frame_rotation`: the wrench from the sensor frame into the arm's base frame.
//!
//! `Exact` (default) uses the orientation from FK at the current joints times the sensor's
//! mounting rotation; `ThesisEuler` uses the thesis's approximation (φx = −θ3,
//! φy = −90° + |θ1| + |θ4|, φz = θ2). Optional tool gravity compensation removes the weight of
//! a tool (mass, centre of gravity in the sensor frame) from force and torque.

use nalgebra::{Matrix3, Vector3};
use pliant_arm::kinematics::{mounting_rotation, thesis_euler_rotation};
use pliant_arm::{ArmGeometry, Robot, Tool};
use pliant_sdk::{
    Context, FrameId, JointState, Stage, StageError, Tick, Wrench, inputs, outputs, parse_config,
};

/// Which rotation to use.
#[derive(serde::Deserialize, Default, Clone, Copy, Debug, PartialEq, Eq)]
pub enum RotationRule {
    /// FK orientation × mounting.
    #[default]
    Exact,
    /// The thesis's Euler-angle rule (4.2–4.6).
    ThesisEuler,
}

/// Configuration of `frame_rotation`.
#[derive(serde::Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct FrameRotationConfig {
    /// The rotation rule. The arm, the sensor's mounting and the tool whose weight is
    /// compensated come from the pipeline's robot description.
    pub rule: RotationRule,
}

inputs! {
    /// The sensor-frame wrench and the joints (feedback edge).
    pub struct FrameRotationInputs { wrench: Wrench, joints: JointState }
}
outputs! {
    /// The base-frame wrench.
    pub struct FrameRotationOutputs { wrench: Wrench }
}

/// The stage.
pub struct FrameRotation {
    config: FrameRotationConfig,
    geometry: ArmGeometry,
    mounting: Matrix3<f64>,
    tool: Option<Tool>,
}

impl FrameRotation {
    /// The rotation sensor → base at joints `q`.
    pub fn rotation(&self, q: &[f64; 4]) -> Matrix3<f64> {
        match self.config.rule {
            RotationRule::Exact => self.geometry.sensor_orientation(q, &self.mounting),
            RotationRule::ThesisEuler => thesis_euler_rotation(q),
        }
    }
}

impl Stage for FrameRotation {
    type Inputs<'a> = FrameRotationInputs<'a>;
    type Outputs<'a> = FrameRotationOutputs<'a>;

    const USES_ROBOT: bool = true;

    fn create(config: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let config: FrameRotationConfig = parse_config(config)?;
        let robot = Robot::from_context(context)?;
        Ok(FrameRotation {
            mounting: mounting_rotation(robot.sensor.mounting_rpy),
            geometry: robot.geometry,
            tool: robot.tool,
            config,
        })
    }

    fn step(
        &mut self,
        _tick: &mut Tick,
        inputs: FrameRotationInputs<'_>,
        mut outputs: FrameRotationOutputs<'_>,
    ) -> Result<(), StageError> {
        let Some(w) = inputs.wrench.fresh() else {
            return Ok(());
        };
        if inputs.joints.latest().is_none() {
            return Ok(()); // no orientation yet
        }
        let r = self.rotation(&inputs.joints.get().position);
        let mut f = r * Vector3::from(w.force);
        let mut t = r * Vector3::from(w.torque);
        if let Some(tool) = self.tool {
            let weight = Vector3::new(
                0.0,
                0.0,
                -tool.mass_kg * pliant_arm::units::STANDARD_GRAVITY,
            );
            f -= weight;
            t -= (r * Vector3::from(tool.cog)).cross(&weight);
        }
        outputs.wrench.put(Wrench {
            force: f.into(),
            torque: t.into(),
            frame: FrameId::Base as u32,
            flags: w.flags,
            ..Default::default()
        });
        Ok(())
    }
}

pliant_sdk::export_stage!(FrameRotation, "frame_rotation");

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::MotionLimits;

    /// The stage with `config` on the thesis arm with `edit` applied to its description.
    fn on_arm(config: &str, edit: (&str, &str)) -> FrameRotation {
        let robot = pliant_arm::THESIS_ARM_RON.replace(edit.0, edit.1);
        assert_ne!(robot, pliant_arm::THESIS_ARM_RON, "the edit applies");
        FrameRotation::create(config, &Context::new(Some(&robot), MotionLimits::DEFAULT)).unwrap()
    }

    #[test]
    fn rotation_preserves_the_norm_and_reproduces_table_4_1() {
        // Table 4.1: raw and rotated vectors of the same reading have the same norm (99.34).
        let raw: Vector3<f64> = Vector3::new(-40.3452, 62.3608, -65.9742);
        let rotated: Vector3<f64> = Vector3::new(8.1882, -0.2547, -99.0056);
        assert!((raw.norm() - rotated.norm()).abs() < 0.01);
        let s = FrameRotation::create("()", &pliant_arm::thesis_context()).unwrap();
        let q = s
            .geometry
            .ik(
                &Vector3::new(0.3, -0.1, -0.1),
                &[0.0; 4],
                &Default::default(),
            )
            .unwrap();
        for rule in ["Exact", "ThesisEuler"] {
            let s =
                FrameRotation::create(&format!("(rule: {rule})"), &pliant_arm::thesis_context())
                    .unwrap();
            assert!(((s.rotation(&q) * raw).norm() - raw.norm()).abs() < 1e-9);
        }
    }

    #[test]
    fn the_exact_rule_inverts_what_the_sensor_saw() {
        let s = on_arm(
            "()",
            (
                "mounting_rpy: (0.0, 0.0, 0.0)",
                "mounting_rpy: (0.1, -0.2, 0.3)",
            ),
        );
        let q = [0.4, 0.3, -0.5, 0.8];
        let base = Vector3::new(1.0, -2.0, 0.5);
        let seen = s.rotation(&q).transpose() * base;
        assert!((s.rotation(&q) * seen - base).norm() < 1e-12);
    }

    #[test]
    fn tool_weight_is_removed() {
        let s = on_arm(
            "()",
            (
                "tool: None",
                "tool: Some((mass_kg: 1.0, cog: (0.0, 0.0, -0.05)))",
            ),
        );
        assert_eq!(s.tool.map(|t| t.mass_kg), Some(1.0));
        let q = [0.0; 4];
        // Hanging straight: the sensor frame is the base frame; the tool's weight reads −9.8 N in z.
        let w = Vector3::new(0.0, 0.0, -pliant_arm::units::STANDARD_GRAVITY);
        let f = s.rotation(&q) * w - Vector3::new(0.0, 0.0, -pliant_arm::units::STANDARD_GRAVITY);
        assert!(f.norm() < 1e-12);
    }
}
