//! `chain_ik`: inverse kinematics of any serial arm described by a URDF — the stage that turns
//! Cartesian targets into joint commands for a 6- or 7-axis arm, where the thesis arm uses its
//! closed form (`ik`).
//!
//! A new target (by id) farther from the base than the arm's links reach is refused at once;
//! any other is checked by solving it (pliant-arm's `chain_ik::solve`, from the joints now and
//! four fixed starts, 100 iterations each), at most 20 iterations per tick so no tick waits
//! for it: one that no joints within the limits reach to 1e-6 m is refused and said; meanwhile,
//! and after a refusal, the arm keeps its goal. An accepted target is
//! approached along a straight line at its speed (or `speed_m_s`), never above the pipeline's
//! Cartesian ceiling; each tick the tip's point on that line is tracked by one bounded
//! damped-least-squares step (`chain_ik::step`): within the joint limits, no joint faster than
//! its URDF speed limit, a posture held in the null space. The tip's orientation is free
//! (position task). With the measured joints stale or of another arm, it holds.
//!
//! Config: `(urdf: "robots/ur5e.urdf", tip: Some("flange"), speed_m_s: 0.1, posture: [..],
//! max_stale_ticks: 3)`; `posture` empty: the middle of each joint's range.

use nalgebra::Vector3;
use pliant_arm::chain::Chain;
use pliant_arm::chain_ik::{FixedJoints, IkSettings, IkTarget, solve_fixed, step_fixed};
use pliant_sdk::{
    ArmJointCommand, ArmJointState, CartesianTarget, Context, Fields, Stage, StageError, Tick,
    inputs, outputs, parse_config,
};

#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChainIkConfig {
    /// The arm's URDF (relative to the working directory).
    pub urdf: String,
    /// Its tip link (default: the URDF's one leaf).
    pub tip: Option<String>,
    /// Approach speed [m/s] of a target that gives none.
    pub speed_m_s: f64,
    /// The posture held in the null space [rad or m]; empty: mid-range.
    pub posture: pliant_arm::chain::JointValues,
    /// Measured joints older than this many periods are stale: hold.
    pub max_stale_ticks: u32,
}

impl Default for ChainIkConfig {
    fn default() -> Self {
        ChainIkConfig {
            urdf: String::new(),
            tip: None,
            speed_m_s: 0.1,
            posture: Default::default(),
            max_stale_ticks: 3,
        }
    }
}

inputs! {
    pub struct ChainIkInputs { target: CartesianTarget, joints: ArmJointState }
}
outputs! {
    pub struct ChainIkOutputs { command: ArmJointCommand }
}

/// The straight path to an accepted target.
#[derive(Clone, Copy, Debug)]
struct Goal {
    position: Vector3<f64>,
    speed: f64,
}

pub struct ChainIk {
    c: ChainIkConfig,
    chain: Chain,
    posture: Vec<f64>,
    settings: IkSettings,
    /// The Cartesian ceiling [m/s].
    max_speed: f64,
    goal: Option<Goal>,
    /// The tip's point on the path, this tick.
    reference: Option<Vector3<f64>>,
    /// The joints last commanded (the IK's state between ticks; fixed-size, as everything a
    /// step touches: a step allocates nothing).
    commanded: Option<FixedJoints>,
    last_target_id: u32,
    /// Holding (said once when it begins).
    holding: bool,
    /// A new target under check (the arm keeps its goal meanwhile).
    checking: Option<Checking>,
    /// An upper bound of the tip's distance from the base [m]: farther targets are refused
    /// without a solve.
    reach: f64,
}

/// What the stage says (events, by index).
mod said {
    pub const ACCEPTED: usize = 0;
    pub const UNREACHABLE: usize = 1;
    pub const NOT_FINITE: usize = 2;
    pub const HOLD_STALE: usize = 3;
    pub const HOLD_WRONG_ARM: usize = 4;
    pub const BEYOND_REACH: usize = 5;
}

/// The iterations a new target's check may take in one tick (~3.5 µs each on a 7-axis arm
/// here): the check goes on over the next ticks, so no tick waits for it.
const ITERATIONS_PER_TICK: usize = 20;
/// The iterations tried from each start.
const ITERATIONS_PER_START: usize = 100;

/// A new target being checked, start by start, over as many ticks as it takes.
struct Checking {
    id: u32,
    position: Vector3<f64>,
    speed: f64,
    starts: [FixedJoints; 1 + STARTS.len()],
    start: usize,
    iterations: usize,
    closest: f64,
}

/// Relative starts tried after the measured joints, as fractions of each joint's range from
/// its middle (fixed, so a run is deterministic).
const STARTS: [f64; 4] = [0.0, 0.3, -0.3, 0.6];

impl ChainIk {
    /// The starts a new target's check tries: the joints now, then the fixed ones.
    fn starts(&self, q: &FixedJoints) -> [FixedJoints; 1 + STARTS.len()] {
        let mut starts = [*q; 1 + STARTS.len()];
        for (start, f) in starts[1..].iter_mut().zip(STARTS) {
            for (v, j) in start.iter_mut().zip(self.chain.movable()) {
                // The middle of the range (as `Chain::mid_range`) and a fraction of it.
                let (lo, hi) = (j.limits.0.max(-3.0), j.limits.1.min(3.0));
                *v = 0.5 * (lo + hi) + f * (hi - lo) * 0.5;
            }
        }
        starts
    }

    /// Goes on with the check of a new target for at most [`ITERATIONS_PER_TICK`] iterations:
    /// `Some(Ok)` reachable, `Some(Err(short))` not from any start, `None` not decided yet.
    fn check(&mut self) -> Option<Result<(), f64>> {
        let c = self.checking.as_mut()?;
        let target = IkTarget {
            position: c.position,
            orientation: None,
        };
        let mut budget = ITERATIONS_PER_TICK;
        while budget > 0 {
            let Some(q0) = c.starts.get(c.start) else {
                return Some(Err(c.closest));
            };
            let n = budget.min(ITERATIONS_PER_START - c.iterations);
            match solve_fixed(
                &self.chain,
                &q0[..self.chain.dof()],
                &target,
                Some(&self.posture),
                1e-6,
                n,
                &self.settings,
            ) {
                Ok(_) => return Some(Ok(())),
                Err((q, position_error, _)) => {
                    c.closest = c.closest.min(position_error);
                    c.iterations += n;
                    budget -= n;
                    if c.iterations >= ITERATIONS_PER_START {
                        c.start += 1;
                        c.iterations = 0;
                    } else {
                        c.starts[c.start] = q;
                    }
                }
            }
        }
        None
    }

    fn hold(&mut self, q: Option<&[f64]>, o: &mut ChainIkOutputs<'_>) {
        self.holding = true;
        self.commanded = None;
        self.reference = None;
        let n = self.chain.dof();
        let mut cmd = ArmJointCommand {
            count: n as u32,
            hold: 1,
            ..Default::default()
        };
        if let Some(q) = q {
            cmd.position[..n].copy_from_slice(&q[..n]);
        }
        o.command.put(cmd);
    }
}

impl Stage for ChainIk {
    type Inputs<'a> = ChainIkInputs<'a>;
    type Outputs<'a> = ChainIkOutputs<'a>;

    const EVENTS: &'static [&'static str] = &[
        "target #{} ({}, {}, {}) m accepted",
        "target #{} refused: out of reach of the arm within its joint limits ({} m short at best)",
        "target #{} refused: its position is not finite",
        "holding: the measured joints are stale",
        "holding: the measured joints are for {} joints, the arm has {}",
        "target #{} refused: {} m from the base, beyond the arm's reach ({} m at most)",
    ];

    fn create(config: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let c: ChainIkConfig = parse_config(config)?;
        let f = Fields::of(config);
        f.within("speed_m_s", c.speed_m_s, 0.0, 10.0, "m/s")?;
        f.count("max_stale_ticks", c.max_stale_ticks, 1000, "periods")?;
        let chain = Chain::load_arm(&c.urdf, c.tip.as_deref())?;
        let n = chain.dof();
        let posture = c.posture.values().map_err(|e| format!("`posture`: {e}"))?;
        let posture = if posture.is_empty() {
            chain.mid_range()
        } else {
            posture
        };
        if posture.len() != n || !posture.iter().all(|v| v.is_finite()) {
            return Err(StageError::new(format!(
                "`posture` must be {n} finite joint values for {}",
                c.urdf
            )));
        }
        Ok(ChainIk {
            max_speed: context.limits().cartesian_speed_m_s,
            reach: chain.reach_bound(),
            c,
            chain,
            posture,
            settings: IkSettings::default(),
            goal: None,
            reference: None,
            commanded: None,
            last_target_id: 0,
            holding: false,
            checking: None,
        })
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        i: ChainIkInputs<'_>,
        mut o: ChainIkOutputs<'_>,
    ) -> Result<(), StageError> {
        let n = self.chain.dof();
        let measured = i.joints.get();
        if i.joints
            .staleness()
            .is_none_or(|s| s > self.c.max_stale_ticks)
        {
            if !self.holding {
                tick.event(said::HOLD_STALE, &[]);
            }
            self.hold(None, &mut o);
            return Ok(());
        }
        if measured.count as usize != n {
            if !self.holding {
                tick.event(said::HOLD_WRONG_ARM, &[f64::from(measured.count), n as f64]);
            }
            self.hold(None, &mut o);
            return Ok(());
        }
        self.holding = false;
        let q_measured = &measured.position[..n];
        let q = self.commanded.unwrap_or_else(|| {
            let mut q = [0.0; pliant_sdk::MAX_ARM_JOINTS];
            q[..n].copy_from_slice(q_measured);
            q
        });
        let here = self.chain.fk(&q[..n]).translation.vector;
        let reference = *self.reference.get_or_insert(here);
        if let Some(t) = i.target.latest()
            && t.id != 0
            && t.id != self.last_target_id
        {
            self.last_target_id = t.id;
            let p = Vector3::from(t.position);
            let speed = if t.speed > 0.0 {
                t.speed
            } else {
                self.c.speed_m_s
            };
            if !p.iter().all(|v| v.is_finite()) {
                tick.event(said::NOT_FINITE, &[f64::from(t.id)]);
            } else if p.norm() > self.reach {
                tick.event(said::BEYOND_REACH, &[f64::from(t.id), p.norm(), self.reach]);
            } else {
                // A newer target replaces one still under check.
                self.checking = Some(Checking {
                    id: t.id,
                    position: p,
                    speed: speed.min(self.max_speed),
                    starts: self.starts(&q),
                    start: 0,
                    iterations: 0,
                    closest: f64::INFINITY,
                });
            }
        }
        if let Some(verdict) = self.check() {
            let c = self.checking.take().expect("under check");
            match verdict {
                Ok(()) => {
                    self.goal = Some(Goal {
                        position: c.position,
                        speed: c.speed,
                    });
                    let p = c.position;
                    tick.event(said::ACCEPTED, &[f64::from(c.id), p.x, p.y, p.z]);
                }
                Err(short) => tick.event(said::UNREACHABLE, &[f64::from(c.id), short]),
            }
        }
        // The path's point this tick: at most speed × dt further toward the goal.
        let reference = match self.goal {
            Some(g) => {
                let d = g.position - reference;
                let reach = g.speed * tick.dt();
                if d.norm() <= reach {
                    g.position
                } else {
                    reference + d * (reach / d.norm())
                }
            }
            None => reference,
        };
        self.reference = Some(reference);
        let target = IkTarget {
            position: reference,
            orientation: None,
        };
        let next = step_fixed(
            &self.chain,
            &q[..n],
            &target,
            Some(&self.posture),
            tick.dt(),
            &self.settings,
        );
        let mut cmd = ArmJointCommand {
            count: n as u32,
            ..Default::default()
        };
        cmd.position[..n].copy_from_slice(&next[..n]);
        o.command.put(cmd);
        self.commanded = Some(next);
        Ok(())
    }
}

pliant_sdk::export_stage!(ChainIk, "chain_ik");

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::testing::TestStage;

    const HOME: [f64; 6] = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];

    fn urdf() -> String {
        format!("{}/../../robots/ur5e.urdf", env!("CARGO_MANIFEST_DIR"))
    }

    fn ik() -> TestStage<ChainIk> {
        TestStage::new(&format!(
            "(urdf: {:?}, tip: Some(\"flange\"), posture: {HOME:?})",
            urdf()
        ))
        .unwrap()
    }

    fn joints(q: &[f64]) -> ArmJointState {
        let mut j = ArmJointState {
            count: q.len() as u32,
            ..Default::default()
        };
        j.position[..q.len()].copy_from_slice(q);
        j
    }

    fn target(id: u32, p: [f64; 3]) -> CartesianTarget {
        CartesianTarget {
            position: p,
            id,
            ..Default::default()
        }
    }

    fn command(s: &TestStage<ChainIk>) -> ArmJointCommand {
        s.output::<ArmJointCommand>("command").unwrap()
    }

    #[test]
    fn a_target_is_refused_when_out_of_reach_or_not_finite_and_approached_when_reachable() {
        let mut s = ik();
        s.set_input("joints", joints(&HOME));
        s.set_input("target", target(1, [3.0, 0.0, 0.0]));
        s.step().unwrap();
        assert!(
            s.said()
                .iter()
                .any(|e| e.contains("#1 refused: 3 m from the base, beyond the arm's reach")),
            "{:?}",
            s.said()
        );
        let c = command(&s);
        assert_eq!((c.count, c.hold), (6, 0));
        for (a, b) in HOME.iter().zip(&c.position[..6]) {
            assert!((a - b).abs() < 1e-6, "no goal: it stays");
        }
        // Within the links' reach but not the arm's (the UR5e reaches ~0.9 m from its
        // shoulder): checked over ticks, at most 20 iterations in each, then refused.
        s.set_input("target", target(4, [1.1, 0.0, 0.16]));
        let mut ticks = 0;
        loop {
            s.step().unwrap();
            ticks += 1;
            if s.said()
                .iter()
                .any(|e| e.contains("#4 refused: out of reach"))
            {
                break;
            }
            assert!(s.said().is_empty(), "{:?}", s.said());
            assert!(ticks < 30, "decided within 5 × 100 / 20 = 25 ticks");
        }
        assert!(ticks > 1, "spread over ticks");
        s.set_input("target", target(2, [f64::NAN, 0.0, 0.0]));
        s.step().unwrap();
        assert!(
            s.said()
                .iter()
                .any(|e| e.contains("#2 refused: its position is not finite"))
        );
        s.set_input("target", target(3, [-0.40, -0.30, 0.30]));
        s.step().unwrap();
        assert!(
            s.said()
                .iter()
                .any(|e| e.contains("#3") && e.contains("accepted"))
        );
        let moved = command(&s);
        let chain = Chain::load(&urdf(), Some("flange")).unwrap();
        let from = chain.fk(&HOME).translation.vector;
        let to = chain.fk(&moved.position[..6]).translation.vector;
        // One tick along the line at 0.1 m/s: 0.1 mm.
        assert!(
            ((to - from).norm() - 1e-4).abs() < 1e-6,
            "{}",
            (to - from).norm()
        );
    }

    #[test]
    fn stale_joints_or_another_arms_joints_hold_the_arm_said_once() {
        let mut s = ik();
        s.set_input("joints", joints(&HOME));
        s.step().unwrap();
        assert_eq!(command(&s).hold, 0);
        s.set_input_aged("joints", joints(&HOME), 10);
        s.step().unwrap();
        assert_eq!(command(&s).hold, 1);
        assert!(
            s.said().iter().any(|e| e.contains("stale")),
            "{:?}",
            s.said()
        );
        s.step().unwrap();
        assert!(s.said().is_empty(), "said once: {:?}", s.said());
        s.set_input("joints", joints(&[0.0; 7]));
        s.step().unwrap();
        assert_eq!(command(&s).hold, 1);
        s.set_input("joints", joints(&HOME));
        s.step().unwrap();
        assert_eq!(
            command(&s).hold,
            0,
            "fresh again: it goes on from where the arm is"
        );
        for (a, b) in HOME.iter().zip(&command(&s).position[..6]) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn a_posture_that_does_not_fit_is_refused() {
        let e = TestStage::<ChainIk>::create(&format!("(urdf: {:?}, posture: [0.0, 1.0])", urdf()))
            .err()
            .unwrap();
        assert!(e.contains("`posture` must be 6 finite joint values"), "{e}");
        let e = TestStage::<ChainIk>::create(&format!("(urdf: {:?}, posture: \"nope\")", urdf()))
            .err()
            .unwrap();
        assert!(e.contains("is not a list of joint values"), "{e}");
    }
}
