//! `ik`: the wrist reference → joint commands, by the repaired redundancy-circle IK of
//! `pliant-arm` (nearest branch within the joint limits). A stale reference gives no command
//! (the drive then holds); an unreachable reference is an error (the drive holds too).
//! The arm (geometry, joint ranges) comes from the pipeline's robot description; `ik` has no
//! settings of its own.

use nalgebra::Vector3;
use pliant_arm::{ArmGeometry, JointLimits, Robot};
use pliant_sdk::{
    Context, JointCommand, JointState, Stage, StageError, Tick, WristReference, inputs, outputs,
    parse_config,
};

/// Configuration of `ik`: none (write `()` or leave `config` out).
#[derive(serde::Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct IkConfig {}

inputs! {
    /// The wrist reference and the measured joints (feedback edge).
    pub struct IkInputs { reference: WristReference, joints: JointState }
}
outputs! {
    /// Joint position commands.
    pub struct IkOutputs { command: JointCommand }
}

/// The stage.
pub struct Ik {
    geometry: ArmGeometry,
    joints: JointLimits,
    last: Option<[f64; 4]>,
}

impl Stage for Ik {
    type Inputs<'a> = IkInputs<'a>;
    type Outputs<'a> = IkOutputs<'a>;

    const USES_ROBOT: bool = true;

    fn create(config: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let IkConfig {} = parse_config(config)?;
        let robot = Robot::from_context(context)?;
        Ok(Ik {
            geometry: robot.geometry,
            joints: robot.joints,
            last: None,
        })
    }

    fn step(
        &mut self,
        _tick: &mut Tick,
        i: IkInputs<'_>,
        mut o: IkOutputs<'_>,
    ) -> Result<(), StageError> {
        let Some(r) = i.reference.fresh() else {
            return Ok(());
        };
        let near = match (self.last, i.joints.latest()) {
            (Some(q), _) => q,
            (None, Some(joints)) => joints.position,
            (None, None) => return Ok(()),
        };
        // The safety stage solved this reference already (seeded as this stage would be):
        // its joints, within this stage's joint ranges, are the command.
        let q = if r.solved != 0 && self.joints.violated_joint(&r.joints).is_none() {
            r.joints
        } else {
            self.geometry
                .ik(&Vector3::from(r.position), &near, &self.joints)
                .map_err(|e| format!("no joint command for wrist {:?}: {e}", r.position))?
        };
        self.last = Some(q);
        o.command.put(JointCommand {
            position: q,
            ..Default::default()
        });
        Ok(())
    }
}

pliant_sdk::export_stage!(Ik, "ik");

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::testing::TestStage;

    #[test]
    fn the_command_puts_the_wrist_on_the_reference() {
        let mut t = TestStage::<Ik>::new_in("()", pliant_arm::thesis_context()).unwrap();
        t.set_input("joints", JointState::default());
        for p in [[0.3, -0.1, -0.1], [0.31, -0.1, -0.1], [0.2, 0.1, -0.3]] {
            t.set_input(
                "reference",
                WristReference {
                    position: p,
                    ..Default::default()
                },
            );
            t.step().unwrap();
            let q = t.output::<JointCommand>("command").unwrap().position;
            let w = ArmGeometry::default().fk(&q);
            assert!((w - Vector3::from(p)).norm() < 1e-9);
        }
    }

    #[test]
    fn joints_solved_with_the_reference_are_the_command_unless_beyond_a_range() {
        let mut t = TestStage::<Ik>::new_in("()", pliant_arm::thesis_context()).unwrap();
        t.set_input("joints", JointState::default());
        let p = [0.3, -0.1, -0.1];
        let solved = ArmGeometry::default()
            .ik(&Vector3::from(p), &[0.0; 4], &JointLimits::default())
            .unwrap();
        // Taken as they are: the marker value shows no solve happened.
        let marker = [solved[0], solved[1], solved[2], solved[3] + 1e-7];
        t.set_input(
            "reference",
            WristReference {
                position: p,
                joints: marker,
                solved: 1,
                ..Default::default()
            },
        );
        t.step().unwrap();
        assert_eq!(
            t.output::<JointCommand>("command").unwrap().position,
            marker
        );
        // Beyond θ1's range: never sent; the stage solves the position itself.
        t.set_input(
            "reference",
            WristReference {
                position: p,
                joints: [10.0, 0.0, 0.0, 0.0],
                solved: 1,
                ..Default::default()
            },
        );
        t.step().unwrap();
        let q = t.output::<JointCommand>("command").unwrap().position;
        assert!((ArmGeometry::default().fk(&q) - Vector3::from(p)).norm() < 1e-9);
    }

    #[test]
    fn a_stale_reference_gives_no_command_and_an_unreachable_one_an_error() {
        let mut t = TestStage::<Ik>::new_in("()", pliant_arm::thesis_context()).unwrap();
        t.set_input("joints", JointState::default());
        t.set_input_aged(
            "reference",
            WristReference {
                position: [0.3, -0.1, -0.1],
                ..Default::default()
            },
            1,
        );
        t.step().unwrap();
        assert!(t.output::<JointCommand>("command").is_none());
        t.set_input(
            "reference",
            WristReference {
                position: [0.6, 0.0, 0.0],
                ..Default::default()
            },
        );
        let e = t.step().unwrap_err();
        assert!(e.contains("unreachable"), "{e}");
    }
}
