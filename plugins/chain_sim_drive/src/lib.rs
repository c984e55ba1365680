//! `chain_sim_drive`: simulated position drives of any serial arm described by a URDF (its
//! movable joints, base to tip). Each joint follows its command as a first-order lag (time
//! constant `time_constant_s`) within the joint's URDF speed limit and range; when commands go
//! stale (more than `max_stale_ticks`), ask to hold, are for another number of joints or are
//! not finite, the drives hold where they are: a controlled stop, power kept.
//!
//! Config: `(urdf: "robots/ur5e.urdf", tip: Some("flange"), start: [..], time_constant_s:
//! 0.02, max_stale_ticks: 3)`; `start` empty: the middle of each joint's range.

use pliant_arm::ArmJoints;
use pliant_arm::chain::Chain;
use pliant_sdk::{
    ArmJointCommand, ArmJointState, Context, Fields, MAX_ARM_JOINTS, Stage, StageError, Tick,
    inputs, outputs, parse_config,
};

#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChainSimDriveConfig {
    /// The arm's URDF (relative to the working directory).
    pub urdf: String,
    /// Its tip link (default: the URDF's one leaf).
    pub tip: Option<String>,
    /// Starting joints [rad or m]; empty: mid-range.
    pub start: pliant_arm::chain::JointValues,
    /// The drives' lag [s].
    pub time_constant_s: f64,
    /// Commands older than this many periods are stale: hold.
    pub max_stale_ticks: u32,
}

impl Default for ChainSimDriveConfig {
    fn default() -> Self {
        ChainSimDriveConfig {
            urdf: String::new(),
            tip: None,
            start: Default::default(),
            time_constant_s: 0.02,
            max_stale_ticks: 3,
        }
    }
}

inputs! {
    pub struct ChainDriveInputs { command: ArmJointCommand }
}
outputs! {
    pub struct ChainDriveOutputs { joint_state: ArmJointState }
}

pub struct ChainSimDrive {
    c: ChainSimDriveConfig,
    /// Range and speed limit of each joint.
    limits: Vec<(f64, f64, f64)>,
    /// The joints now, and those held (fixed-size: a step allocates nothing).
    q: ArmJoints,
    hold: ArmJoints,
    holding: bool,
}

/// Why the drives hold (events, by index).
mod said {
    pub const STALE: usize = 0;
    pub const ASKED: usize = 1;
    pub const WRONG_COUNT: usize = 2;
    pub const NOT_FINITE: usize = 3;
}

impl ChainSimDrive {
    /// Moves every joint toward `target` for `dt`: returns the velocities.
    pub fn advance(&mut self, target: &[f64], dt: f64) -> [f64; MAX_ARM_JOINTS] {
        let mut v = [0.0; MAX_ARM_JOINTS];
        for (k, vk) in v.iter_mut().enumerate().take(self.q.count) {
            let (lo, hi, speed) = self.limits[k];
            let q = &mut self.q.values[k];
            let want = (target[k] - *q) / self.c.time_constant_s.max(dt);
            *vk = want.clamp(-speed, speed);
            *q = (*q + *vk * dt).clamp(lo, hi);
        }
        v
    }

    /// The joints now.
    pub fn joints(&self) -> &[f64] {
        self.q.as_slice()
    }
}

impl Stage for ChainSimDrive {
    type Inputs<'a> = ChainDriveInputs<'a>;
    type Outputs<'a> = ChainDriveOutputs<'a>;

    const EVENTS: &'static [&'static str] = &[
        "the drives hold: the joint command is stale",
        "the drives hold: the command asks to hold",
        "the drives hold: the command is for {} joints, the arm has {}",
        "the drives hold: the command is not finite",
    ];

    fn create(config: &str, _context: &Context<'_>) -> Result<Self, StageError> {
        let c: ChainSimDriveConfig = parse_config(config)?;
        let f = Fields::of(config);
        f.within("time_constant_s", c.time_constant_s, 0.0, 10.0, "s")?;
        f.count("max_stale_ticks", c.max_stale_ticks, 1000, "periods")?;
        let chain = Chain::load_arm(&c.urdf, c.tip.as_deref())?;
        let limits: Vec<(f64, f64, f64)> = chain
            .movable()
            .map(|j| (j.limits.0, j.limits.1, j.max_speed))
            .collect();
        let q = ArmJoints::of(&chain.start_joints(&c.start, "start", &c.urdf)?);
        Ok(ChainSimDrive {
            c,
            limits,
            hold: q,
            q,
            holding: false,
        })
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        i: ChainDriveInputs<'_>,
        mut o: ChainDriveOutputs<'_>,
    ) -> Result<(), StageError> {
        let n = self.q.count;
        let cmd = i.command.get();
        let why = if i
            .command
            .staleness()
            .is_none_or(|s| s > self.c.max_stale_ticks)
        {
            Some((said::STALE, [0.0; 2], 0))
        } else if cmd.hold != 0 {
            Some((said::ASKED, [0.0; 2], 0))
        } else if cmd.count as usize != n {
            Some((said::WRONG_COUNT, [f64::from(cmd.count), n as f64], 2))
        } else if !cmd.position[..n].iter().all(|v| v.is_finite()) {
            Some((said::NOT_FINITE, [0.0; 2], 0))
        } else {
            None
        };
        let target = match &why {
            None => cmd.position,
            Some(_) => self.hold.values,
        };
        // Said once per hold (the first command's absence at start is a hold too).
        match why {
            Some((event, values, count)) if !self.holding => {
                self.holding = true;
                tick.event(event, &values[..count]);
            }
            Some(_) => {}
            None => self.holding = false,
        }
        let v = self.advance(&target, tick.dt());
        if !self.holding {
            self.hold = self.q;
        }
        let mut state = ArmJointState {
            count: n as u32,
            ..Default::default()
        };
        state.position[..n].copy_from_slice(self.q.as_slice());
        state.velocity = v;
        o.joint_state.put(state);
        Ok(())
    }
}

pliant_sdk::export_stage!(ChainSimDrive, "chain_sim_drive");

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::testing::TestStage;

    fn urdf() -> String {
        format!("{}/../../robots/ur5e.urdf", env!("CARGO_MANIFEST_DIR"))
    }

    fn drive() -> TestStage<ChainSimDrive> {
        TestStage::new(&format!(
            "(urdf: {:?}, tip: Some(\"flange\"), start: [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])",
            urdf()
        ))
        .unwrap()
    }

    fn command(q: [f64; 6]) -> ArmJointCommand {
        let mut c = ArmJointCommand {
            count: 6,
            ..Default::default()
        };
        c.position[..6].copy_from_slice(&q);
        c
    }

    fn joints(d: &TestStage<ChainSimDrive>) -> Vec<f64> {
        d.output::<ArmJointState>("joint_state")
            .unwrap()
            .positions()
            .to_vec()
    }

    #[test]
    fn it_follows_a_command_within_the_urdf_speed_and_holds_on_every_bad_command() {
        let mut d = drive();
        let start = joints_after_step(&mut d);
        assert!(
            d.said()[0].contains("stale"),
            "no command yet: {:?}",
            d.said()
        );
        // A command: each joint moves at most π rad/s × 1 ms.
        let goal = [0.5, -1.0, 1.0, -1.0, -1.0, 0.5];
        d.set_input("command", command(goal));
        d.step().unwrap();
        let q = joints(&d);
        for (a, b) in start.iter().zip(&q) {
            assert!((b - a).abs() <= std::f64::consts::PI * 0.001 + 1e-12);
            assert!(b != a);
        }
        // Not finite, another arm's, asking to hold, stale: the drives hold where they are.
        let mut bad = command(goal);
        bad.position[2] = f64::NAN;
        let mut other = command(goal);
        other.count = 7;
        let mut hold = command(goal);
        hold.hold = 1;
        for (c, said) in [
            (bad, "not finite"),
            (other, "for 7 joints, the arm has 6"),
            (hold, "asks to hold"),
        ] {
            // Moving again first, so each hold begins (and is said) anew.
            d.set_input("command", command(goal));
            d.step().unwrap();
            let here = joints(&d);
            d.set_input("command", c);
            d.step().unwrap();
            assert!(
                d.said().iter().any(|e| e.contains(said)),
                "{said}: {:?}",
                d.said()
            );
            for _ in 0..4 {
                d.step().unwrap();
            }
            let after = joints(&d);
            // The lag's last velocity is not carried: the hold is where it stood, within a tick.
            for (a, b) in here.iter().zip(&after) {
                assert!(
                    (a - b).abs() <= std::f64::consts::PI * 0.001 + 1e-12,
                    "{said}"
                );
            }
            d.step().unwrap();
            assert_eq!(joints(&d), after, "{said}: held");
        }
        d.set_input_aged("command", command(goal), 10);
        d.step().unwrap();
        let held = joints(&d);
        d.step().unwrap();
        assert_eq!(joints(&d), held, "stale: held");
    }

    fn joints_after_step(d: &mut TestStage<ChainSimDrive>) -> Vec<f64> {
        d.step().unwrap();
        joints(d)
    }

    #[test]
    fn a_start_or_urdf_that_does_not_fit_is_refused() {
        let e = TestStage::<ChainSimDrive>::create(&format!("(urdf: {:?}, start: [0.0])", urdf()))
            .err()
            .unwrap();
        assert!(e.contains("`start` has 1 joints"), "{e}");
        let e = TestStage::<ChainSimDrive>::create(&format!(
            "(urdf: {:?}, start: [0.0, 0.0, 9.0, 0.0, 0.0, 0.0])",
            urdf()
        ))
        .err()
        .unwrap();
        assert!(e.contains("outside its range"), "{e}");
        let e = TestStage::<ChainSimDrive>::create("(urdf: \"no/such.urdf\")")
            .err()
            .unwrap();
        assert!(e.contains("no/such.urdf"), "{e}");
        let e = TestStage::<ChainSimDrive>::create("()").err().unwrap();
        assert!(e.contains("name the arm's URDF"), "{e}");
    }
}
