//! `chain_frame_rotation`: the wrench a wrist force/torque sensor measures, rotated into the
//! base frame, for any serial arm described by a URDF — the sensor's orientation is the forward
//! kinematics of the measured joints to the sensor's link (its mounting is the URDF's fixed
//! joint to that link). Optionally the weight of a tool (mass, centre of gravity in the sensor
//! frame) is removed from force and torque, as `frame_rotation` does for the thesis arm.
//!
//! Config: `(urdf: "robots/ur5e.urdf", sensor_link: "flange", tool_mass_kg: 0.0, tool_cog_m:
//! (0.0, 0.0, 0.0))`. With the joints never measured or of another arm, nothing is written
//! (the consumer sees the wrench stale and holds).

use nalgebra::Vector3;
use pliant_arm::chain::Chain;
use pliant_sdk::{
    ArmJointState, Context, Fields, FrameId, Stage, StageError, Tick, Wrench, inputs, outputs,
    parse_config,
};

#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChainFrameRotationConfig {
    /// The arm's URDF (relative to the working directory).
    pub urdf: String,
    /// The link whose frame the sensor measures in.
    pub sensor_link: String,
    /// The tool's mass [kg] (0: none).
    pub tool_mass_kg: f64,
    /// The tool's centre of gravity in the sensor frame [m].
    pub tool_cog_m: [f64; 3],
}

impl Default for ChainFrameRotationConfig {
    fn default() -> Self {
        ChainFrameRotationConfig {
            urdf: String::new(),
            sensor_link: String::new(),
            tool_mass_kg: 0.0,
            tool_cog_m: [0.0; 3],
        }
    }
}

inputs! {
    pub struct ChainFrameInputs { wrench: Wrench, joints: ArmJointState }
}
outputs! {
    pub struct ChainFrameOutputs { wrench: Wrench }
}

pub struct ChainFrameRotation {
    chain: Chain,
    tool_mass_kg: f64,
    tool_cog: Vector3<f64>,
}

impl ChainFrameRotation {
    /// The wrench `force`, `torque` [sensor frame] in the base frame at joints `q`, the tool's
    /// weight removed.
    pub fn rotate(&self, q: &[f64], force: [f64; 3], torque: [f64; 3]) -> ([f64; 3], [f64; 3]) {
        let r = self.chain.fk(q).rotation;
        let mut f = r * Vector3::from(force);
        let mut t = r * Vector3::from(torque);
        if self.tool_mass_kg > 0.0 {
            let weight = Vector3::new(
                0.0,
                0.0,
                -self.tool_mass_kg * pliant_arm::units::STANDARD_GRAVITY,
            );
            f -= weight;
            t -= (r * self.tool_cog).cross(&weight);
        }
        (f.into(), t.into())
    }
}

impl Stage for ChainFrameRotation {
    type Inputs<'a> = ChainFrameInputs<'a>;
    type Outputs<'a> = ChainFrameOutputs<'a>;

    fn create(config: &str, _context: &Context<'_>) -> Result<Self, StageError> {
        let c: ChainFrameRotationConfig = parse_config(config)?;
        let f = Fields::of(config);
        f.within("tool_mass_kg", c.tool_mass_kg, 0.0, 100.0, "kg")?;
        f.each_within("tool_cog_m", &c.tool_cog_m, -2.0, 2.0, "m")?;
        if c.urdf.is_empty() || c.sensor_link.is_empty() {
            return Err(StageError::new(
                "name the arm's URDF and the sensor's link: `urdf: \"robots/ur5e.urdf\", sensor_link: \"flange\"`",
            ));
        }
        let chain = Chain::load(&c.urdf, Some(&c.sensor_link))?;
        Ok(ChainFrameRotation {
            chain,
            tool_mass_kg: c.tool_mass_kg,
            tool_cog: Vector3::from(c.tool_cog_m),
        })
    }

    fn step(
        &mut self,
        _tick: &mut Tick,
        i: ChainFrameInputs<'_>,
        mut o: ChainFrameOutputs<'_>,
    ) -> Result<(), StageError> {
        let Some(w) = i.wrench.fresh() else {
            return Ok(());
        };
        let Some(j) = i.joints.latest() else {
            return Ok(()); // no orientation yet
        };
        let q = j.positions();
        if q.len() != self.chain.dof() || !q.iter().all(|v| v.is_finite()) {
            return Ok(()); // another arm's joints, or none that are numbers: not written
        }
        let (force, torque) = self.rotate(q, w.force, w.torque);
        o.wrench.put(Wrench {
            force,
            torque,
            frame: FrameId::Base as u32,
            flags: w.flags,
            ..Default::default()
        });
        Ok(())
    }
}

pliant_sdk::export_stage!(ChainFrameRotation, "chain_frame_rotation");

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::testing::TestStage;

    fn robots(file: &str) -> String {
        format!("{}/../../robots/{file}", env!("CARGO_MANIFEST_DIR"))
    }

    /// On the thesis arm's URDF, to its sensor link, it is the thesis frame rotation: the same
    /// base-frame wrench as `frame_rotation`'s exact rule (with the description's tool).
    #[test]
    fn on_the_thesis_urdf_it_equals_the_thesis_frame_rotation() {
        let robot = pliant_arm::Robot::thesis();
        let geometry = robot.geometry;
        let mounting = pliant_arm::kinematics::mounting_rotation(robot.sensor.mounting_rpy);
        let tool = robot.tool;
        let cog = tool.map_or([0.0; 3], |t| t.cog);
        let s = TestStage::<ChainFrameRotation>::create(&format!(
            "(urdf: {:?}, sensor_link: \"ft_sensor\", tool_mass_kg: {}, tool_cog_m: ({}, {}, {}))",
            robots("thesis_arm.urdf"),
            tool.map_or(0.0, |t| t.mass_kg),
            cog[0],
            cog[1],
            cog[2],
        ))
        .unwrap();
        let stage = s.stage();
        for q in [[0.0; 4], [0.4, 0.3, -0.5, 0.8], [-1.2, 1.1, 2.0, -1.5]] {
            let force = [1.0, -2.0, 3.0];
            let torque = [0.1, 0.2, -0.3];
            let (f, t) = stage.rotate(&q, force, torque);
            let r = geometry.sensor_orientation(&q, &mounting);
            let mut f0 = r * Vector3::from(force);
            let mut t0 = r * Vector3::from(torque);
            if let Some(tool) = tool {
                let weight = Vector3::new(
                    0.0,
                    0.0,
                    -tool.mass_kg * pliant_arm::units::STANDARD_GRAVITY,
                );
                f0 -= weight;
                t0 -= (r * Vector3::from(tool.cog)).cross(&weight);
            }
            assert!((Vector3::from(f) - f0).norm() < 1e-12, "{q:?}");
            assert!((Vector3::from(t) - t0).norm() < 1e-12, "{q:?}");
        }
    }

    #[test]
    fn a_wrench_is_rotated_with_its_norm_and_not_written_for_another_arms_joints() {
        let mut s = TestStage::<ChainFrameRotation>::new(&format!(
            "(urdf: {:?}, sensor_link: \"flange\")",
            robots("ur5e.urdf")
        ))
        .unwrap();
        let mut j = ArmJointState {
            count: 6,
            ..Default::default()
        };
        j.position[..6].copy_from_slice(&[0.3, -1.2, 1.4, -1.0, -1.5, 0.2]);
        s.set_input("joints", j);
        s.set_input(
            "wrench",
            Wrench {
                force: [3.0, -4.0, 12.0],
                ..Default::default()
            },
        );
        s.step().unwrap();
        let w = s.output::<Wrench>("wrench").unwrap();
        assert_eq!(w.frame, FrameId::Base as u32);
        assert!((Vector3::from(w.force).norm() - 13.0).abs() < 1e-12);
        j.count = 7;
        s.set_input("joints", j);
        s.set_input("wrench", Wrench::default());
        s.step().unwrap();
        assert!(
            s.output::<Wrench>("wrench").is_none(),
            "another arm's joints: not written"
        );
        let e = TestStage::<ChainFrameRotation>::create(&format!(
            "(urdf: {:?}, sensor_link: \"nope\")",
            robots("ur5e.urdf")
        ))
        .err()
        .unwrap();
        assert!(e.contains("nope"), "{e}");
    }
}
