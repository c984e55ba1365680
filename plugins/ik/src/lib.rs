//! `ik`: the wrist reference → joint commands, by the repaired redundancy-circle IK of
//! `pliant-arm` (nearest branch within the joint limits). A stale reference gives no command
//! (the drive then holds); an unreachable reference is an error (the drive holds too).
//! The arm (geometry, joint ranges) comes from the pipeline's robot description; `ik` has no
//! settings of its own.
//!
//! The same source builds `chain_reference_ik` (feature `chain`, plugins/chain_reference_ik):
//! the stage on any serial arm from its URDF (`urdf`, `tip`), each reference solved by damped
//! least squares from the last command, every joint within its range (the drive bounds the
//! speeds); the thesis arm's joints solved with the reference are not carried for other arms.

use nalgebra::Vector3;
use pliant_arm::WristKinematics;
use pliant_sdk::{Context, Stage, StageError, Tick, WristReference, inputs, outputs, parse_config};

/// The thesis arm, from the pipeline's robot description.
#[cfg(not(feature = "chain"))]
mod arm {
    pub use pliant_arm::wrist::thesis::*;
    pub use pliant_sdk::JointCommand as Command;

    pub fn load(
        _: &super::IkConfig,
        context: &pliant_sdk::Context<'_>,
    ) -> Result<Arm, pliant_sdk::StageError> {
        pliant_arm::wrist::thesis::load(context)
    }

    /// The joints first measured (nothing to keep for the thesis arm).
    pub fn first_joints(_: &mut Arm, _: &super::IkConfig, _: &[f64; 4]) {}

    /// The joints solved with the reference, unless one is beyond its range.
    pub fn solved_with(arm: &Arm, r: &pliant_sdk::WristReference) -> Option<[f64; 4]> {
        (r.solved != 0 && arm.limits.violated_joint(&r.joints).is_none()).then_some(r.joints)
    }

    pub fn command(q: &[f64; 4]) -> Command {
        Command {
            position: *q,
            ..Default::default()
        }
    }
}

/// Any serial arm, from the URDF the config names.
#[cfg(feature = "chain")]
mod arm {
    use pliant_arm::ArmJoints;
    pub use pliant_arm::wrist::any_arm::*;
    pub use pliant_sdk::ArmJointCommand as Command;

    pub fn load(
        c: &super::IkConfig,
        _: &pliant_sdk::Context<'_>,
    ) -> Result<Arm, pliant_sdk::StageError> {
        pliant_arm::wrist::any_arm::load(&c.urdf, c.tip.as_deref())
    }

    /// The joints first measured: the wrist's orientation there is kept, unless
    /// `hold_orientation` is false (or the arm has fewer than six joints).
    pub fn first_joints(arm: &mut Arm, c: &super::IkConfig, q: &ArmJoints) {
        if c.hold_orientation {
            arm.hold(q);
        }
    }

    /// (A reference carries the thesis arm's joints only.)
    pub fn solved_with(_: &Arm, _: &pliant_sdk::WristReference) -> Option<ArmJoints> {
        None
    }

    pub fn command(q: &ArmJoints) -> Command {
        let mut c = Command {
            count: q.count as u32,
            ..Default::default()
        };
        c.position[..q.count].copy_from_slice(q.as_slice());
        c
    }
}

/// Configuration of `ik`: none (write `()` or leave `config` out). `chain_reference_ik`: the
/// arm's `urdf`, its `tip` link (the URDF's last link when `None`) and `hold_orientation`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IkConfig {
    /// `chain_reference_ik`: the arm's URDF.
    #[cfg(feature = "chain")]
    pub urdf: String,
    /// `chain_reference_ik`: the wrist link.
    #[cfg(feature = "chain")]
    pub tip: Option<String>,
    /// `chain_reference_ik`: the wrist keeps the orientation of the joints first measured
    /// (true), or it is left free (false: a position task); as `chain_safety`'s.
    #[cfg(feature = "chain")]
    pub hold_orientation: bool,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            #[cfg(feature = "chain")]
            urdf: String::new(),
            #[cfg(feature = "chain")]
            tip: None,
            #[cfg(feature = "chain")]
            hold_orientation: true,
        }
    }
}

inputs! {
    /// The wrist reference and the measured joints (feedback edge).
    pub struct IkInputs { reference: WristReference, joints: arm::Joints }
}
outputs! {
    /// Joint position commands.
    pub struct IkOutputs { command: arm::Command }
}

/// The stage.
pub struct Ik {
    c: IkConfig,
    arm: arm::Arm,
    /// The last command: the seed of the next solve.
    last: Option<<arm::Arm as WristKinematics>::Joints>,
}

impl Stage for Ik {
    type Inputs<'a> = IkInputs<'a>;
    type Outputs<'a> = IkOutputs<'a>;

    const USES_ROBOT: bool = arm::USES_ROBOT;

    fn create(config: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let c: IkConfig = parse_config(config)?;
        Ok(Ik {
            arm: arm::load(&c, context)?,
            c,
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
        // (`chain_reference_ik`: joints of another arm are none)
        let measured = i.joints.latest().and_then(|j| arm::joints(&self.arm, j));
        let near = match (self.last, measured) {
            (Some(q), _) => q,
            (None, Some(q)) => {
                arm::first_joints(&mut self.arm, &self.c, &q);
                q
            }
            (None, None) => return Ok(()),
        };
        // The safety stage solved this reference already (seeded as this stage would be):
        // its joints, within this stage's joint ranges, are the command.
        let q = match arm::solved_with(&self.arm, r) {
            Some(q) => q,
            None => self
                .arm
                .solve(&Vector3::from(r.position), &near)
                .map_err(|e| format!("no joint command for wrist {:?}: {e}", r.position))?,
        };
        self.last = Some(q);
        o.command.put(arm::command(&q));
        Ok(())
    }
}

#[cfg(not(feature = "chain"))]
pliant_sdk::export_stage!(Ik, "ik");
#[cfg(feature = "chain")]
pliant_sdk::export_stage!(Ik, "chain_reference_ik");

#[cfg(all(test, not(feature = "chain")))]
mod tests {
    use super::*;
    use pliant_arm::{ArmGeometry, JointLimits};
    use pliant_sdk::testing::TestStage;
    use pliant_sdk::{JointCommand, JointState};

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

#[cfg(all(test, feature = "chain"))]
mod chain_tests {
    use super::*;
    use pliant_arm::{ArmJoints, ChainArm};
    use pliant_sdk::testing::TestStage;
    use pliant_sdk::{ArmJointCommand, ArmJointState};

    const HOME: [f64; 6] = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];

    fn urdf() -> String {
        format!("{}/../../robots/ur5e.urdf", env!("CARGO_MANIFEST_DIR"))
    }

    fn stage() -> TestStage<Ik> {
        TestStage::<Ik>::new(&format!("(urdf: {:?}, tip: Some(\"flange\"))", urdf())).unwrap()
    }

    fn joints(q: &[f64]) -> ArmJointState {
        let mut j = ArmJointState {
            count: q.len() as u32,
            ..Default::default()
        };
        j.position[..q.len()].copy_from_slice(q);
        j
    }

    fn reference(p: Vector3<f64>) -> WristReference {
        WristReference {
            position: p.into(),
            ..Default::default()
        }
    }

    #[test]
    fn on_the_ur5e_the_command_puts_the_flange_on_the_reference_within_the_ranges() {
        let arm = ChainArm::new(pliant_arm::chain::Chain::load(&urdf(), Some("flange")).unwrap());
        let mut t = stage();
        t.set_input("joints", joints(&HOME));
        let home = arm.position(&ArmJoints::of(&HOME));
        // A path of 200 references 0.19 mm apart (0.19 m/s at 1 kHz), as safety gives them.
        for k in 1..=200 {
            let p = home + Vector3::new(1.7e-4, -0.5e-4, 0.8e-4) * k as f64;
            t.set_input("reference", reference(p));
            t.step().unwrap();
            let c = t.output::<ArmJointCommand>("command").unwrap();
            assert_eq!(c.count, 6);
            let q = ArmJoints::of(&c.position[..6]);
            assert!((arm.position(&q) - p).norm() < 1e-9, "tick {k}");
            assert!(pliant_arm::chain_ik::within_limits(
                &arm.chain,
                q.as_slice()
            ));
        }
    }

    #[test]
    fn another_arms_joints_or_a_stale_reference_give_no_command_and_an_unreachable_one_an_error() {
        let mut t = stage();
        t.set_input("joints", joints(&[0.0; 7]));
        t.set_input("reference", reference(Vector3::new(0.3, 0.2, 0.4)));
        t.step().unwrap();
        assert!(
            t.output::<ArmJointCommand>("command").is_none(),
            "a Panda's joints"
        );
        t.set_input("joints", joints(&HOME));
        t.set_input_aged("reference", reference(Vector3::new(0.3, 0.2, 0.4)), 1);
        t.step().unwrap();
        assert!(t.output::<ArmJointCommand>("command").is_none(), "stale");
        t.set_input("reference", reference(Vector3::new(3.0, 0.0, 0.0)));
        let e = t.step().unwrap_err();
        assert!(e.contains("unreachable") || e.contains("reach"), "{e}");
    }
}
