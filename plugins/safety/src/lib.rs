//! `safety`: the safety mode machine of chapter 5.
//!
//! Modes ([`SafetyMode`], in `ModeReport::mode`): `WAITING` (no joints or untared sensor
//! yet), `STANDBY` (follow the admittance velocity), `MOTION` (straight line to the target at
//! the configured speed with an acceleration limit), `CONTACT` (a force component exceeded the
//! threshold: stop and hold), `DETOUR` (move to the detour point, then resume), `GAVE_UP` (too
//! many detours: hold), `FAULT` (stale/NaN/saturated wrench or stale joints: hold — a
//! category-2 stop, power kept — until the inputs are healthy again, then standby).
//! Events: [`SafetyEvent`], in `ModeReport::event`. Both are named constants of the message
//! catalog (pliant-sdk), so every tool and test speaks of them by name.
//!
//! The same source builds `chain_safety` (feature `chain`, plugins/chain_safety): the machine
//! on any serial arm from its URDF (`urdf`, `tip`: the wrist link) — a target's reach and the
//! joint ranges along its path checked by solving the arm's chain (damped least squares within
//! the ranges), the workspace the ball its links reach. A solve there is up to 100 iterations,
//! so a new target's check (the target, then 20 points of its path) runs one solve a tick: the
//! target is decided 21 ticks after it arrives, the machine going on as it was meanwhile (the
//! thesis arm's closed form decides in the arrival tick). The reference it publishes carries no
//! joints for such an arm (`solved: 0`): `chain_reference_ik` solves it.

use nalgebra::Vector3;
use pliant_arm::WristKinematics;
use pliant_sdk::{
    CartesianTarget, Context, DetourProposal, FaultCause, Fields, ModeReport, MotionLimits,
    SafetyEvent, SafetyMode, Stage, StageError, TargetRefusal, Tick, Twist, Wrench, WristReference,
    inputs, outputs, parse_config,
};

/// The thesis arm, from the pipeline's robot description.
#[cfg(not(feature = "chain"))]
mod arm {
    pub use pliant_arm::wrist::thesis::*;

    pub fn load(
        _: &super::SafetyConfig,
        context: &pliant_sdk::Context<'_>,
    ) -> Result<Arm, pliant_sdk::StageError> {
        pliant_arm::wrist::thesis::load(context)
    }

    /// The joints first measured (nothing to keep for the thesis arm).
    pub fn first_joints(_: &mut Arm, _: &super::SafetyConfig, _: &[f64; 4]) {}

    /// The reference's joints and `solved` flag.
    pub fn reference_joints(q: Option<[f64; 4]>) -> ([f64; 4], u32) {
        (q.unwrap_or_default(), q.is_some() as u32)
    }

    /// Solves of a new target's check per tick: all of them — the closed form's 21 solves
    /// are a few microseconds, so a target is decided in the tick it arrives.
    pub const CHECK_SOLVES_PER_TICK: usize = usize::MAX;
}

/// Any serial arm, from the URDF the config names.
#[cfg(feature = "chain")]
mod arm {
    pub use pliant_arm::wrist::any_arm::*;

    pub fn load(
        c: &super::SafetyConfig,
        _: &pliant_sdk::Context<'_>,
    ) -> Result<Arm, pliant_sdk::StageError> {
        pliant_arm::wrist::any_arm::load(&c.urdf, c.tip.as_deref())
    }

    /// The joints first measured: the wrist's orientation there is kept, unless
    /// `hold_orientation` is false (or the arm has fewer than six joints).
    pub fn first_joints(arm: &mut Arm, c: &super::SafetyConfig, q: &pliant_arm::ArmJoints) {
        if c.hold_orientation {
            arm.hold(q);
        }
    }

    /// (A reference carries the thesis arm's four joints only: none here.)
    pub fn reference_joints(_: Option<pliant_arm::ArmJoints>) -> ([f64; 4], u32) {
        ([0.0; 4], 0)
    }

    /// Solves of a new target's check per tick: one — a solve is up to 100 damped-least-squares
    /// iterations (a tenth of a millisecond or more when it fails), and 21 in one tick would
    /// overrun a 1 kHz period; a target is decided 21 ticks after it arrives.
    pub const CHECK_SOLVES_PER_TICK: usize = 1;
}

/// One set of the arm's joint values.
type Joints = <arm::Arm as WristKinematics>::Joints;

/// Configuration of `safety`. The arm (geometry, joint ranges) comes from the pipeline's robot
/// description; speed, acceleration and threshold are bounded by its motion ceilings.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// Cruise speed of the motion mode [m/s] (the thesis's safe speed: 0.17); above 0, at
    /// most the Cartesian speed ceiling (0.25 m/s unless `limits:` raises it).
    pub speed_m_s: f64,
    /// Acceleration limit [m/s²]; above 0, at most the acceleration ceiling (2.5 m/s²).
    pub accel_m_s2: f64,
    /// Contact threshold per axis [N] (8 thesis units ≈ 0.77 N); above 0, at most the contact
    /// threshold ceiling (65 N).
    pub threshold_n: [f64; 3],
    /// A new contact is armed only when every component is below `hysteresis × threshold`
    /// (0…1).
    pub hysteresis: f64,
    /// How long to hold after a contact before the detour [s] (0…60).
    pub hold_s: f64,
    /// Detours per target before giving up (0…1000).
    pub max_detours: u32,
    /// Inputs older than this many periods (ticks) are faults: a count of periods because a
    /// period is what it means (that many samples missed in a row); 0…1000.
    pub max_stale_ticks: u32,
    /// How long the inputs must be healthy before the fault hold ends [s] (0…60).
    pub recover_s: f64,
    /// Distance kept from the workspace boundary [m] (0…0.5).
    pub workspace_margin_m: f64,
    /// Where the arm stops on a contact.
    pub contact_stop: ContactStop,
    /// `chain_safety`: the arm's URDF.
    #[cfg(feature = "chain")]
    pub urdf: String,
    /// `chain_safety`: the wrist link (the URDF's last link when `None`).
    #[cfg(feature = "chain")]
    pub tip: Option<String>,
    /// `chain_safety`: targets and pushes move the wrist with its orientation held at the one
    /// first measured (true), or leave the orientation free (false); as `chain_reference_ik`'s.
    #[cfg(feature = "chain")]
    pub hold_orientation: bool,
}

/// Where the arm stops on a contact (docs/results/contact-vs-rate.md measures both).
#[derive(serde::Deserialize, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ContactStop {
    /// The reference stops where it is (the thesis's rule). The wrist lags the reference by
    /// the drive's delay, so it runs on into the contact by about speed × drive time constant.
    #[default]
    HoldReference,
    /// The reference is set to the measured wrist position (FK of the measured joints): the
    /// drive is told to stay where the arm is, so it stops within the loop's detection delay.
    /// The joints do not jump: the command is where they are.
    AtMeasured,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        let t = pliant_arm::units::THESIS_CONTACT_THRESHOLD_N;
        SafetyConfig {
            speed_m_s: 0.17,
            accel_m_s2: 1.0,
            threshold_n: [t; 3],
            hysteresis: 0.5,
            hold_s: 0.2,
            max_detours: 12,
            max_stale_ticks: 3,
            recover_s: 0.2,
            workspace_margin_m: 0.005,
            contact_stop: ContactStop::HoldReference,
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
    /// Base-frame wrench, compliant velocity, detour proposal, target and joints (feedback).
    pub struct SafetyInputs { wrench: Wrench, twist: Twist, detour: DetourProposal, target: CartesianTarget, joints: arm::Joints }
}
outputs! {
    /// The wrist reference for IK and the mode report.
    pub struct SafetyOutputs { reference: WristReference, mode: ModeReport }
}

/// The stage.
pub struct Safety {
    c: SafetyConfig,
    /// The arm (its kinematics and joint ranges), from its description.
    arm: arm::Arm,
    /// The ceilings in force (a target's speed is checked against them).
    limits: MotionLimits,
    mode: SafetyMode,
    reference: Option<Vector3<f64>>,
    /// The joints of the last reference published with a solution: the seed of the next
    /// solve, as the IK stage seeds with its last command (so its command does not change).
    solution: Option<Joints>,
    speed: f64,
    target: Option<(Vector3<f64>, f64, u32)>,
    last_target_id: u32,
    detour_point: Vector3<f64>,
    hold_until: f64,
    armed: bool,
    /// How long the inputs have been healthy in the fault hold [s].
    healthy_s: f64,
    /// A target that arrived and waits to be checked (or, while taring, to be taken).
    next_target: Option<CartesianTarget>,
    /// The check of the target taken, while it goes on (over ticks on arms whose solves are
    /// long: [`arm::CHECK_SOLVES_PER_TICK`]).
    checking: Option<TargetCheck>,
    report: ModeReport,
    /// What this step decided about a target, said when the step publishes ([`said`]).
    to_say: Option<Said>,
}

/// An event of [`Safety::EVENTS`] with its numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Said {
    event: usize,
    values: [f64; 4],
    count: usize,
}

/// What `step` says about targets ([`Safety::EVENTS`], by index).
mod said {
    pub const QUEUED: usize = 0;
    pub const IN_FAULT: usize = 1;
    pub const OUT_OF_REACH: usize = 2;
    pub const JOINT_LIMIT: usize = 3;
    pub const PATH_LEAVES_WORKSPACE: usize = 4;
    pub const SPEED_ABOVE_CEILING: usize = 5;
    pub const NOT_FINITE: usize = 6;
    pub const SPEED_TOO_LOW: usize = 7;
}

impl Safety {
    fn event(&mut self, event: SafetyEvent, seq: u64) {
        self.report.event = event;
        self.report.event_seq = seq as u32;
    }

    /// A target event: accepted, queued or (with a reason) rejected, naming the target, so a
    /// sender (`pliant send`) learns what became of its target.
    fn decide(&mut self, event: SafetyEvent, id: u32, refusal: TargetRefusal, seq: u64) {
        self.event(event, seq);
        self.report.decided_id = id;
        self.report.refusal = refusal;
    }

    /// Says event `event` of [`Safety::EVENTS`] when the step publishes.
    fn say(&mut self, event: usize, numbers: &[f64]) {
        let mut values = [0.0; 4];
        values[..numbers.len()].copy_from_slice(numbers);
        self.to_say = Some(Said {
            event,
            values,
            count: numbers.len(),
        });
    }

    /// Says why target `t` was refused (at joints `q`), with its numbers.
    fn say_refusal(&mut self, refusal: TargetRefusal, t: &CartesianTarget, q: &Joints) {
        let id = f64::from(t.id);
        let [x, y, z] = t.position;
        let ceiling = self.limits.cartesian_speed().value;
        let mm = |m: f64| (m * 1e4).round() / 10.0;
        // The numbers of the reach (a solve that says it at once), only where they are said.
        let reach = match refusal {
            TargetRefusal::OUT_OF_REACH => match self.arm.solve(&Vector3::from(t.position), q) {
                Err(pliant_arm::IkError::OutOfReach { distance, min, max }) => {
                    Some([id, mm(distance), mm(min), mm(max)])
                }
                _ => None,
            },
            _ => None,
        };
        match refusal {
            TargetRefusal::OUT_OF_REACH => match reach {
                Some(numbers) => self.say(said::OUT_OF_REACH, &numbers),
                None => self.say(said::PATH_LEAVES_WORKSPACE, &[id, x, y, z]),
            },
            TargetRefusal::JOINT_LIMIT => self.say(said::JOINT_LIMIT, &[id, x, y, z]),
            TargetRefusal::SPEED_ABOVE_CEILING => {
                self.say(said::SPEED_ABOVE_CEILING, &[id, t.speed, ceiling])
            }
            TargetRefusal::SPEED_TOO_LOW => self.say(said::SPEED_TOO_LOW, &[id, t.speed]),
            TargetRefusal::NOT_FINITE => self.say(said::NOT_FINITE, &[id]),
            _ => self.say(said::PATH_LEAVES_WORKSPACE, &[id, x, y, z]),
        }
    }

    /// Why a target's own numbers (not its place) refuse it: a speed that is not a number of
    /// m/s ≥ 0, below [`MIN_SPEED_M_S`] (it would never arrive) or above the ceiling. Said
    /// by [`Safety::say_refusal`], with the numbers.
    fn refuse_speed(&self, t: &CartesianTarget) -> Option<TargetRefusal> {
        if !t.speed.is_finite() || t.speed < 0.0 {
            Some(TargetRefusal::NOT_FINITE)
        } else if t.speed > 0.0 && t.speed < MIN_SPEED_M_S {
            Some(TargetRefusal::SPEED_TOO_LOW)
        } else if t.speed > self.limits.cartesian_speed().value {
            Some(TargetRefusal::SPEED_ABOVE_CEILING)
        } else {
            None
        }
    }

    /// A target that arrives during the fault hold is refused, with the reason — the one under
    /// check first (a step says one decision; the next step refuses a waiting one).
    fn refuse_in_fault(&mut self, seq: u64) {
        if let Some(t) = self
            .checking
            .take()
            .map(|c| c.target)
            .or_else(|| self.next_target.take())
        {
            self.say(said::IN_FAULT, &[f64::from(t.id)]);
            self.decide(
                SafetyEvent::TARGET_REJECTED,
                t.id,
                TargetRefusal::IN_FAULT,
                seq,
            );
        }
    }

    /// Moves the reference toward `goal` with speed and acceleration limits; true on arrival.
    fn move_toward(&mut self, goal: &Vector3<f64>, cruise: f64, dt: f64) -> (bool, Vector3<f64>) {
        let r = self.reference.expect("reference set");
        let to = goal - r;
        let dist = to.norm();
        if dist < 1e-6 {
            self.reference = Some(*goal);
            self.speed = 0.0;
            return (true, Vector3::zeros());
        }
        let a = self.c.accel_m_s2;
        self.speed = (self.speed + a * dt)
            .min(cruise)
            .min((2.0 * a * dist).sqrt());
        let step = (self.speed * dt).min(dist);
        let dir = to / dist;
        self.reference = Some(r + dir * step);
        (false, dir * self.speed)
    }
}

/// The slowest approach a target may ask for [m/s] (0: the configured speed).
const MIN_SPEED_M_S: f64 = 1e-3;

impl Stage for Safety {
    type Inputs<'a> = SafetyInputs<'a>;
    type Outputs<'a> = SafetyOutputs<'a>;

    const USES_ROBOT: bool = arm::USES_ROBOT;
    const EVENTS: &'static [&'static str] = &[
        "target #{} queued: the sensor is still taring (or the joints have not arrived); it is taken when the arm is ready",
        "target #{} rejected: the arm holds in a fault (stale, NaN or saturated inputs); send it again when the fault has cleared",
        "target #{} rejected: unreachable: the target is {} mm from the shoulder, the arm reaches {}…{} mm; the arm stays where it is",
        "target #{} ({}, {}, {}) m rejected: every joint solution puts a joint outside its range; the arm stays where it is",
        "target #{} ({}, {}, {}) m rejected: the straight path to it leaves the workspace; the arm stays where it is",
        "target #{} rejected: its speed {} m/s is above the pipeline's ceiling {} m/s (limits: cartesian_speed_m_s); the arm stays where it is",
        "target #{} rejected: its position or speed is not a finite number; the arm stays where it is",
        "target #{} rejected: its speed {} m/s is below 0.001 m/s, so the arm would never arrive (0 asks for the configured speed); the arm stays where it is",
    ];
    /// `pliant echo safety.values`, the recording's `/safety/values`.
    const VALUES: &'static [&'static str] = &["distance_to_target_m", "contact_force_n"];

    fn create(config: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let c: SafetyConfig = parse_config(config)?;
        let limits = *context.limits();
        let f = Fields::of(config);
        f.at_most("speed_m_s", c.speed_m_s, limits.cartesian_speed())?;
        f.at_most("accel_m_s2", c.accel_m_s2, limits.cartesian_accel())?;
        f.each_at_most("threshold_n", &c.threshold_n, limits.contact_threshold())?;
        f.within("hysteresis", c.hysteresis, 0.0, 1.0, "")?;
        f.within("hold_s", c.hold_s, 0.0, 60.0, "s")?;
        f.count("max_detours", c.max_detours, 1000, "")?;
        f.count("max_stale_ticks", c.max_stale_ticks, 1000, "periods")?;
        f.within("recover_s", c.recover_s, 0.0, 60.0, "s")?;
        f.within("workspace_margin_m", c.workspace_margin_m, 0.0, 0.5, "m")?;
        Ok(Safety {
            arm: arm::load(&c, context)?,
            c,
            limits,
            mode: SafetyMode::WAITING,
            reference: None,
            solution: None,
            speed: 0.0,
            target: None,
            last_target_id: 0,
            detour_point: Vector3::zeros(),
            hold_until: 0.0,
            armed: true,
            healthy_s: 0.0,
            next_target: None,
            checking: None,
            to_say: None,
            report: ModeReport::default(),
        })
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        i: SafetyInputs<'_>,
        mut o: SafetyOutputs<'_>,
    ) -> Result<(), StageError> {
        // (`chain_safety`: joints of another arm are none; the IK stage then holds too)
        let Some(q) = i.joints.latest().and_then(|j| arm::joints(&self.arm, j)) else {
            return Ok(());
        };
        if self.reference.is_none() {
            arm::first_joints(&mut self.arm, &self.c, &q);
            self.reference = Some(self.arm.position(&q));
        }
        let now = Now::of(tick, &q, self.solution.unwrap_or(q));
        let health = self.health(&i);
        // A new target is never dropped: taken when the machine can, queued while the sensor
        // tares, refused with a reason in the fault hold. New by its id, whatever its age: a
        // target from another process whose frame came late is still the target sent.
        if let Some(t) = i.target.latest()
            && t.id != 0
            && t.id != self.last_target_id
        {
            self.last_target_id = t.id;
            self.next_target = Some(*t);
        }
        let moved = if !health.ok() {
            self.on_bad_inputs(&health, now.seq);
            Moved::default()
        } else if self.mode == SafetyMode::FAULT {
            self.recover(now.seq, now.dt);
            Moved::default()
        } else if self.mode == SafetyMode::WAITING {
            self.wait_for_tare(health.tared, now.seq);
            Moved::default()
        } else {
            self.take_next_target(&now);
            self.step_mode(&now, &health.force, i.twist.fresh(), i.detour.fresh())
        };
        self.publish(tick, &now, &health.force, moved, &mut o);
        Ok(())
    }
}

/// Points of a target's straight path that its check solves, after the target itself.
const PATH_POINTS: usize = 20;

/// The check of a new target: the target itself, then [`PATH_POINTS`] points of the straight
/// path from the reference to it, each solved from the joints of the one before — within reach
/// and the joint ranges, or refused with the first reason found.
struct TargetCheck {
    target: CartesianTarget,
    from: Vector3<f64>,
    goal: Vector3<f64>,
    /// The measured joints when the check began: the first solves' seed, and where a refusal's
    /// numbers are said.
    q: Joints,
    /// The seed of the next path point's solve.
    seed: Joints,
    /// The next solve: 0 the target, k = 1…PATH_POINTS the path's k-th point.
    next: usize,
}

impl TargetCheck {
    fn new(target: CartesianTarget, from: Vector3<f64>, q: Joints) -> TargetCheck {
        TargetCheck {
            goal: Vector3::from(target.position),
            target,
            from,
            q,
            seed: q,
            next: 0,
        }
    }

    /// At most `solves` more solves: `Some(Ok)` when the target and its path are within reach
    /// and the ranges, `Some(Err)` with the reason when not (said by [`Safety::say_refusal`],
    /// nothing formatted here), `None` while undecided.
    fn advance(&mut self, arm: &arm::Arm, solves: usize) -> Option<Result<(), TargetRefusal>> {
        for _ in 0..solves {
            if self.next == 0 {
                // The target itself first, so its own problem (reach, joint limit) is said.
                if let Err(e) = arm.solve(&self.goal, &self.q) {
                    return Some(Err(match e {
                        pliant_arm::IkError::OutOfReach { .. } => TargetRefusal::OUT_OF_REACH,
                        pliant_arm::IkError::NotFinite => TargetRefusal::NOT_FINITE,
                        pliant_arm::IkError::JointLimit(_)
                        | pliant_arm::IkError::Unreached { .. } => TargetRefusal::JOINT_LIMIT,
                    }));
                }
            } else {
                let k = self.next;
                let p = self.from + (self.goal - self.from) * (k as f64 / PATH_POINTS as f64);
                match arm.solve(&p, &self.seed) {
                    Ok(q) => self.seed = q,
                    Err(_) => return Some(Err(TargetRefusal::PATH_LEAVES_WORKSPACE)),
                }
            }
            self.next += 1;
            if self.next > PATH_POINTS {
                return Some(Ok(()));
            }
        }
        None
    }
}

/// What a step knows of the tick and the arm.
struct Now {
    seq: u64,
    time: f64,
    dt: f64,
    /// The measured joints.
    q: Joints,
    /// The joints the next solve starts from (the last reference's, else the measured).
    seed: Joints,
}

impl Now {
    fn of(tick: &Tick, q: &Joints, seed: Joints) -> Now {
        Now {
            seq: tick.seq(),
            time: tick.time(),
            dt: tick.dt(),
            q: *q,
            seed,
        }
    }
}

/// The inputs' health this tick.
struct Health {
    /// The wrench is fresh enough, valid, unsaturated and finite.
    wrench_ok: bool,
    joints_ok: bool,
    /// The wrench is stale (or never came).
    wrench_stale: bool,
    /// The sensor has been tared.
    tared: bool,
    /// The wrench's flags and force, as read.
    flags: u32,
    force: Vector3<f64>,
}

impl Health {
    fn ok(&self) -> bool {
        self.wrench_ok && self.joints_ok
    }
}

/// How the reference moved this tick, and the point solved on the way, if any (published with
/// its joints when it is the reference: one solve per tick for checking and for the IK stage).
#[derive(Default)]
struct Moved {
    velocity: Vector3<f64>,
    solved: Option<(Vector3<f64>, Joints)>,
}

impl Safety {
    fn health(&self, i: &SafetyInputs<'_>) -> Health {
        let stale = |s: Option<u32>| s.is_none_or(|s| s > self.c.max_stale_ticks);
        let w = i.wrench.get();
        let wrench_stale = stale(i.wrench.staleness());
        Health {
            wrench_ok: !wrench_stale
                && w.flags & (Wrench::INVALID | Wrench::SATURATED) == 0
                && w.force.iter().all(|f| f.is_finite()),
            joints_ok: !stale(i.joints.staleness()),
            wrench_stale,
            tared: w.flags & Wrench::UNTARED == 0,
            flags: w.flags,
            force: Vector3::from(w.force),
        }
    }

    /// Inputs stale, NaN or saturated: the fault hold (entered once, with its cause), and any
    /// new target refused.
    fn on_bad_inputs(&mut self, h: &Health, seq: u64) {
        // While starting up, inputs that have not arrived yet are expected; a reading that
        // arrived but is NaN or saturated is a fault even then.
        let bad_reading = !h.wrench_stale && !h.wrench_ok;
        let enter_fault = match self.mode {
            SafetyMode::FAULT => false,
            SafetyMode::WAITING => bad_reading,
            _ => true,
        };
        if enter_fault {
            self.mode = SafetyMode::FAULT;
            self.target = None;
            self.speed = 0.0;
            self.report.fault = if h.wrench_stale {
                FaultCause::WRENCH_STALE
            } else if !h.force.iter().all(|f| f.is_finite()) {
                FaultCause::WRENCH_NOT_A_NUMBER
            } else if h.flags & Wrench::SATURATED != 0 {
                FaultCause::WRENCH_SATURATED
            } else if h.flags & Wrench::INVALID != 0 {
                FaultCause::WRENCH_INVALID
            } else {
                FaultCause::JOINTS_STALE
            };
            self.event(SafetyEvent::FAULT, seq);
        }
        self.healthy_s = 0.0;
        self.refuse_in_fault(seq);
    }

    /// In the fault hold with healthy inputs: standby again after `recover_s` of them.
    fn recover(&mut self, seq: u64, dt: f64) {
        self.healthy_s += dt;
        if self.healthy_s >= self.c.recover_s - 1e-3 * dt {
            self.mode = SafetyMode::STANDBY;
            self.event(SafetyEvent::FAULT_CLEARED, seq);
        } else {
            self.refuse_in_fault(seq);
        }
    }

    /// Waiting for the sensor's tare: a target meanwhile is queued (said once); standby when
    /// tared.
    fn wait_for_tare(&mut self, tared: bool, seq: u64) {
        if let Some(t) = &self.next_target
            && self.report.event != SafetyEvent::TARGET_QUEUED
        {
            let id = t.id;
            self.say(said::QUEUED, &[f64::from(id)]);
            self.decide(SafetyEvent::TARGET_QUEUED, id, TargetRefusal::NONE, seq);
        }
        if tared {
            self.mode = SafetyMode::STANDBY;
        }
    }

    /// A waiting target, checked (speed, reach, path; the path's solves spread over ticks
    /// where they are long): accepted into motion, or refused with its reason while the arm
    /// stays.
    fn take_next_target(&mut self, now: &Now) {
        if self.checking.is_none() {
            let Some(t) = self.next_target.take() else {
                return;
            };
            if let Some(refusal) = self.refuse_speed(&t) {
                self.say_refusal(refusal, &t, &now.q);
                self.decide(SafetyEvent::TARGET_REJECTED, t.id, refusal, now.seq);
                return;
            }
            self.checking = Some(TargetCheck::new(t, self.reference.expect("set"), now.q));
        }
        let c = self.checking.as_mut().expect("a check");
        let Some(verdict) = c.advance(&self.arm, arm::CHECK_SOLVES_PER_TICK) else {
            return; // decided in a later tick
        };
        let TargetCheck {
            target: t, q, goal, ..
        } = self.checking.take().expect("a check");
        match verdict {
            Ok(()) => {
                let speed = if t.speed > 0.0 {
                    t.speed
                } else {
                    self.c.speed_m_s
                };
                self.target = Some((goal, speed, t.id));
                self.report.collisions = 0;
                self.report.detours = 0;
                self.report.peak_force = 0.0;
                self.report.target = t.position;
                self.report.target_id = t.id;
                self.mode = SafetyMode::MOTION;
                self.speed = 0.0;
                self.decide(
                    SafetyEvent::TARGET_ACCEPTED,
                    t.id,
                    TargetRefusal::NONE,
                    now.seq,
                );
            }
            Err(refusal) => {
                self.say_refusal(refusal, &t, &q);
                self.decide(SafetyEvent::TARGET_REJECTED, t.id, refusal, now.seq);
            }
        }
    }

    /// One step of the mode machine with healthy inputs (the thesis's Fig. 4.x): standby
    /// yields, motion drives and stops on contact, contact holds, detour retreats.
    fn step_mode(
        &mut self,
        now: &Now,
        force: &Vector3<f64>,
        twist: Option<&Twist>,
        detour: Option<&DetourProposal>,
    ) -> Moved {
        let over = (0..3).any(|k| force[k].abs() > self.c.threshold_n[k]);
        let under = (0..3).all(|k| force[k].abs() < self.c.threshold_n[k] * self.c.hysteresis);
        if under {
            self.armed = true;
        }
        if matches!(
            self.mode,
            SafetyMode::MOTION | SafetyMode::CONTACT | SafetyMode::DETOUR
        ) {
            let peak = force.abs().max();
            self.report.peak_force = self.report.peak_force.max(peak);
        }
        match self.mode {
            SafetyMode::STANDBY => self.yield_to_push(now, twist),
            SafetyMode::MOTION => self.drive_to_target(now, over, detour),
            SafetyMode::CONTACT => {
                if now.time >= self.hold_until {
                    self.mode = SafetyMode::DETOUR;
                    self.event(SafetyEvent::DETOUR, now.seq);
                }
                Moved::default()
            }
            SafetyMode::DETOUR => self.go_to_detour_point(now),
            _ => Moved::default(),
        }
    }

    /// Standby: the reference follows the compliant velocity, only where the arm can go.
    fn yield_to_push(&mut self, now: &Now, twist: Option<&Twist>) -> Moved {
        // At rest (no push beyond the admittance dead band) there is nothing to check.
        let Some(tw) = twist.filter(|tw| tw.linear != [0.0; 3]) else {
            return Moved::default();
        };
        let v = Vector3::from(tw.linear);
        let r = self.reference.expect("set") + v * now.dt;
        let clamped = self.arm.clamp_to_workspace(&r, self.c.workspace_margin_m);
        // Yield only where the arm can go (joint limits included).
        match self.arm.solve(&clamped, &now.seed) {
            Ok(joints) => {
                self.reference = Some(clamped);
                Moved {
                    velocity: v,
                    solved: Some((clamped, joints)),
                }
            }
            Err(_) => Moved::default(),
        }
    }

    /// Motion: toward the target; on contact (armed, above the threshold) stop, count it and
    /// take the detour point (the rule's, else 2 cm back) — or give up after `max_detours`.
    fn drive_to_target(&mut self, now: &Now, over: bool, detour: Option<&DetourProposal>) -> Moved {
        let (goal, cruise, _) = self.target.expect("motion has a target");
        if !(over && self.armed) {
            let (arrived, velocity) = self.move_toward(&goal, cruise, now.dt);
            if arrived {
                self.mode = SafetyMode::STANDBY;
                self.target = None;
                self.event(SafetyEvent::TARGET_REACHED, now.seq);
            }
            return Moved {
                velocity,
                solved: None,
            };
        }
        self.armed = false;
        self.report.collisions += 1;
        self.event(SafetyEvent::CONTACT, now.seq);
        if self.report.detours >= self.c.max_detours {
            self.mode = SafetyMode::GAVE_UP;
            self.event(SafetyEvent::GAVE_UP, now.seq);
        } else {
            let p = detour
                .filter(|d| d.valid != 0)
                .map(|d| Vector3::from(d.point));
            let r = self.reference.expect("set");
            self.detour_point = p.unwrap_or_else(|| r - (goal - r).normalize() * 0.02);
            self.report.detour_point = self.detour_point.into();
            self.mode = SafetyMode::CONTACT;
            self.hold_until = now.time + self.c.hold_s;
            if self.c.contact_stop == ContactStop::AtMeasured {
                self.reference = Some(self.arm.position(&now.q));
            }
        }
        self.speed = 0.0;
        Moved::default()
    }

    /// Detour: to the detour point at the configured speed, then motion again.
    fn go_to_detour_point(&mut self, now: &Now) -> Moved {
        let goal = self.detour_point;
        let (arrived, velocity) = self.move_toward(&goal, self.c.speed_m_s, now.dt);
        if arrived {
            self.report.detours += 1;
            self.mode = SafetyMode::MOTION;
            self.event(SafetyEvent::RESUMED, now.seq);
        }
        Moved {
            velocity,
            solved: None,
        }
    }

    /// The mode report, the named values and the reference with the joints that put the
    /// wrist there (solved here unless this tick's solve was of the reference itself).
    fn publish(
        &mut self,
        tick: &mut Tick,
        now: &Now,
        force: &Vector3<f64>,
        moved: Moved,
        o: &mut SafetyOutputs<'_>,
    ) {
        if let Some(said) = self.to_say.take() {
            tick.event(said.event, &said.values[..said.count]);
        }
        self.report.mode = self.mode;
        let r = self.reference.expect("set");
        // Inside, per tick: how far the wrist reference is from the target it drives to
        // (not set without a target) and the contact force it compares with its threshold.
        if let Some((goal, _, _)) = self.target {
            tick.set_value(0, (goal - r).norm());
        }
        tick.set_value(1, force.abs().max());
        let joints = match moved.solved {
            Some((p, joints)) if p == r => Some(joints),
            _ => self.arm.solve(&r, &now.seed).ok(),
        };
        if joints.is_some() {
            self.solution = joints;
        }
        let (joints, solved) = arm::reference_joints(joints);
        o.reference.put(WristReference {
            position: r.into(),
            velocity: moved.velocity.into(),
            joints,
            solved,
            ..Default::default()
        });
        o.mode.put(self.report);
    }
}

#[cfg(not(feature = "chain"))]
pliant_sdk::export_stage!(Safety, "safety");
#[cfg(feature = "chain")]
pliant_sdk::export_stage!(Safety, "chain_safety");

#[cfg(all(test, not(feature = "chain")))]
mod tests {
    use super::*;
    use pliant_arm::{ArmGeometry, JointLimits};
    use pliant_sdk::JointState;
    use pliant_sdk::testing::TestStage;

    #[global_allocator]
    static ALLOCATOR: pliant_sdk::testing::CountingAllocator =
        pliant_sdk::testing::CountingAllocator;

    #[test]
    fn a_push_against_the_joint_limits_holds_the_reference_and_allocates_nothing() {
        let (mut t, joints) = ready();
        // Up, toward the shoulder: the wrist yields until no joint solution is in range.
        t.set_input(
            "twist",
            Twist {
                linear: [0.0, 0.0, 0.25],
                ..Default::default()
            },
        );
        // The test harness's own allocations per step (binding ports, collecting what was
        // said), measured on a step at rest: the stage's are what a step makes beyond them.
        let (mut held_steps, mut beyond) = (0, 0);
        let mut last = [f64::NAN; 3];
        for _ in 0..3000 {
            t.set_input("joints", joints);
            let a = pliant_sdk::testing::counted(|| t.step().unwrap()).1;
            let r = t.output::<WristReference>("reference").unwrap().position;
            if r == last {
                held_steps += 1;
                beyond = beyond.max(a);
            }
            last = r;
        }
        assert!(held_steps > 100, "the push reached a joint limit: {last:?}");
        let mut rest = ready().0;
        let harness = pliant_sdk::testing::counted(|| rest.step().unwrap()).1;
        assert_eq!(
            beyond, harness,
            "a step held at the limits allocates beyond the harness's {harness}"
        );
    }

    /// A base-frame wrench of `force` [N], tared and valid.
    fn base_wrench(force: [f64; 3]) -> Wrench {
        Wrench {
            frame: 1,
            force,
            ..Default::default()
        }
    }

    /// Target `id` at `position` [m], at the configured speed.
    fn target(id: u32, position: [f64; 3]) -> CartesianTarget {
        CartesianTarget {
            position,
            id,
            ..Default::default()
        }
    }

    fn ready() -> (TestStage<Safety>, JointState) {
        let g = ArmGeometry::default();
        let q = g
            .ik(
                &Vector3::new(0.3, -0.1, -0.2),
                &[0.0; 4],
                &JointLimits::default(),
            )
            .unwrap();
        let joints = JointState {
            position: q,
            ..Default::default()
        };
        let mut t = TestStage::<Safety>::new_in("()", pliant_arm::thesis_context()).unwrap();
        t.set_input("wrench", base_wrench([0.0; 3]));
        t.set_input("twist", Twist::default());
        t.set_input("detour", DetourProposal::default());
        t.clear_input("target");
        t.set_input("joints", joints);
        t.step().unwrap();
        t.step().unwrap();
        assert_eq!(
            t.output::<ModeReport>("mode").unwrap().mode,
            SafetyMode::STANDBY
        );
        (t, joints)
    }

    #[test]
    fn a_target_too_slow_to_ever_arrive_is_refused() {
        let (mut t, joints) = ready();
        let mut slow = target(1, [0.3, 0.1, -0.2]);
        slow.speed = 1e-300;
        t.set_input("target", slow);
        t.set_input("joints", joints);
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.event, m.refusal),
            (SafetyEvent::TARGET_REJECTED, TargetRefusal::SPEED_TOO_LOW)
        );
        assert_eq!(
            t.said(),
            [
                "target #1 rejected: its speed 1e-300 m/s is below 0.001 m/s, so the arm would never arrive (0 asks for the configured speed); the arm stays where it is"
            ]
        );
    }

    #[test]
    fn a_target_out_of_reach_is_refused_and_said_once_with_its_place() {
        let (mut t, joints) = ready();
        t.set_input("target", target(4, [2.0, 0.0, 0.0]));
        t.set_input("joints", joints);
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(m.refusal, TargetRefusal::OUT_OF_REACH);
        assert_eq!(
            t.said(),
            [
                "target #4 rejected: unreachable: the target is 2000 mm from the shoulder, the arm reaches 18…522 mm; the arm stays where it is"
            ]
        );
        // The same target is not decided again, nor said again.
        t.set_input_aged("target", target(4, [2.0, 0.0, 0.0]), 1);
        t.set_input("joints", joints);
        t.step().unwrap();
        assert!(t.said().is_empty(), "{:?}", t.said());
    }

    #[test]
    fn it_says_how_far_the_target_is_and_the_force_it_compares() {
        let (mut t, joints) = ready();
        assert_eq!(t.value("distance_to_target_m"), None, "no target yet");
        assert_eq!(t.value("contact_force_n"), Some(0.0));
        t.set_input("target", target(1, [0.3, 0.1, -0.2]));
        t.set_input("joints", joints);
        t.step().unwrap();
        let d = t.value("distance_to_target_m").expect("a target");
        assert!((d - 0.2).abs() < 0.01, "{d}");
    }

    #[test]
    fn the_reference_carries_the_joints_that_put_the_wrist_there() {
        let (mut t, joints) = ready();
        // At rest and while yielding to a push: one solve, published with the reference.
        for push in [[0.0; 3], [0.05, 0.0, 0.0]] {
            t.set_input(
                "twist",
                Twist {
                    linear: push,
                    ..Default::default()
                },
            );
            t.set_input("joints", joints);
            t.step().unwrap();
            let r = t.output::<WristReference>("reference").unwrap();
            assert_eq!(r.solved, 1);
            let at = ArmGeometry::default().fk(&r.joints);
            assert!((at - Vector3::from(r.position)).norm() < 1e-9, "{r:?}");
        }
    }

    #[test]
    fn a_target_sent_while_taring_is_queued_and_one_sent_in_a_fault_is_refused() {
        let (mut t, joints) = ready();
        // Back to an untared sensor: a fresh stage that sees UNTARED wrenches.
        let mut w = TestStage::<Safety>::new_in("()", pliant_arm::thesis_context()).unwrap();
        let untared = Wrench {
            frame: 1,
            flags: Wrench::UNTARED,
            ..Default::default()
        };
        w.set_input("wrench", untared);
        w.set_input("twist", Twist::default());
        w.set_input("detour", DetourProposal::default());
        w.set_input("joints", joints);
        w.set_input("target", target(3, [0.3, -0.2, -0.2]));
        w.step().unwrap();
        let m = w.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.event),
            (SafetyMode::WAITING, SafetyEvent::TARGET_QUEUED)
        );
        assert_eq!(
            w.said(),
            [
                "target #3 queued: the sensor is still taring (or the joints have not arrived); it is taken when the arm is ready"
            ]
        );
        w.set_input_aged("target", target(3, [0.3, -0.2, -0.2]), 5);
        w.set_input("wrench", base_wrench([0.0; 3])); // tared now
        w.step().unwrap();
        w.step().unwrap();
        let m = w.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.event, m.target_id),
            (SafetyMode::MOTION, SafetyEvent::TARGET_ACCEPTED, 3),
            "the queued target is taken once the sensor is tared"
        );
        // In the fault hold a target is refused, not kept for later.
        t.set_input("wrench", base_wrench([f64::NAN, 0.0, 0.0]));
        t.step().unwrap();
        t.set_input("target", target(9, [0.3, -0.2, -0.2]));
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.event),
            (SafetyMode::FAULT, SafetyEvent::TARGET_REJECTED)
        );
        assert_eq!(
            t.said(),
            [
                "target #9 rejected: the arm holds in a fault (stale, NaN or saturated inputs); send it again when the fault has cleared"
            ]
        );
    }

    #[test]
    fn the_fault_hold_lasts_recover_s_at_every_rate() {
        for rate in [100.0, 1000.0, 4000.0] {
            let (_, joints) = ready();
            let mut t =
                TestStage::<Safety>::create_in("(recover_s: 0.1)", pliant_arm::thesis_context())
                    .unwrap();
            t.tick = pliant_sdk::Tick::simulated(0, 1.0 / rate);
            t.start().unwrap();
            t.set_input("twist", Twist::default());
            t.set_input("detour", DetourProposal::default());
            t.clear_input("target");
            t.set_input("joints", joints);
            t.set_input("wrench", base_wrench([0.0; 3]));
            t.step().unwrap();
            t.set_input("wrench", base_wrench([f64::NAN, 0.0, 0.0]));
            t.step().unwrap();
            t.set_input("wrench", base_wrench([0.0; 3]));
            let mut held = 0;
            while t.output::<ModeReport>("mode").unwrap().mode == SafetyMode::FAULT {
                t.step().unwrap();
                held += 1;
            }
            assert_eq!(held, (0.1 * rate) as u32, "{rate} Hz");
        }
    }

    #[test]
    fn settings_beyond_the_ceilings_or_not_finite_are_refused_where_written() {
        let ctx = pliant_arm::thesis_context;
        let e = TestStage::<Safety>::create_in("(speed_m_s: 17.0)", ctx())
            .err()
            .unwrap();
        assert!(e.contains("above its ceiling 0.25 m/s"), "{e}");
        let e = TestStage::<Safety>::create_in("(threshold_n: (NaN, 1.0, 1.0))", ctx())
            .err()
            .unwrap();
        assert!(e.contains("`threshold_n[0]` = NaN"), "{e}");
        let e = TestStage::<Safety>::create_in("(speed_m_s: inf)", ctx())
            .err()
            .unwrap();
        assert!(e.contains("`speed_m_s` = inf"), "{e}");
        assert!(TestStage::<Safety>::create_in("(hysteresis: NaN)", ctx()).is_err());
        // A raised ceiling admits the faster speed.
        let raised = MotionLimits {
            cartesian_speed_m_s: 0.5,
            ..MotionLimits::DEFAULT
        };
        let robot = Context::new(Some(pliant_arm::THESIS_ARM_RON), raised);
        assert!(TestStage::<Safety>::create_in("(speed_m_s: 0.4)", robot).is_ok());
    }

    #[test]
    fn a_target_faster_than_the_ceiling_is_refused_with_its_reason() {
        let (mut t, _) = ready();
        t.set_input(
            "target",
            CartesianTarget {
                position: [0.3, -0.15, -0.2],
                speed: 1e9,
                id: 11,
                ..Default::default()
            },
        );
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.event, m.decided_id, m.refusal),
            (
                SafetyMode::STANDBY,
                SafetyEvent::TARGET_REJECTED,
                11,
                TargetRefusal::SPEED_ABOVE_CEILING
            )
        );
        t.set_input(
            "target",
            CartesianTarget {
                position: [0.3, -0.15, -0.2],
                speed: 0.2,
                id: 12,
                ..Default::default()
            },
        );
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.decided_id, m.refusal),
            (SafetyMode::MOTION, 12, TargetRefusal::NONE)
        );
    }

    #[test]
    fn an_unreachable_target_is_rejected_and_the_arm_stays() {
        let (mut t, _) = ready();
        let before = t.output::<WristReference>("reference").unwrap().position;
        t.set_input("target", target(7, [0.45, -0.1, -0.3]));
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.event),
            (SafetyMode::STANDBY, SafetyEvent::TARGET_REJECTED)
        );
        assert_eq!(
            t.output::<WristReference>("reference").unwrap().position,
            before
        );
    }

    #[test]
    fn with_contact_stop_at_measured_the_reference_goes_to_where_the_arm_is() {
        let (_, joints) = ready();
        let mut t =
            TestStage::<Safety>::new_in("(contact_stop: AtMeasured)", pliant_arm::thesis_context())
                .unwrap();
        t.set_input("wrench", base_wrench([0.0; 3]));
        t.set_input("twist", Twist::default());
        t.set_input("detour", DetourProposal::default());
        t.clear_input("target");
        t.set_input("joints", joints);
        t.step().unwrap();
        t.step().unwrap();
        t.set_input("target", target(1, [0.3, -0.2, -0.2]));
        t.step().unwrap();
        t.age_inputs();
        for _ in 0..50 {
            t.set_input("wrench", base_wrench([0.0; 3]));
            t.step().unwrap();
        }
        let moving = t.output::<WristReference>("reference").unwrap().position;
        // The measured joints lag the reference (they stayed at the start in this test).
        t.set_input("wrench", base_wrench([0.8, 0.0, 0.0]));
        t.step().unwrap();
        assert_eq!(
            t.output::<ModeReport>("mode").unwrap().mode,
            SafetyMode::CONTACT
        );
        let held = Vector3::from(t.output::<WristReference>("reference").unwrap().position);
        let measured = ArmGeometry::default().fk(&joints.position);
        assert!((held - measured).norm() < 1e-9, "{held:?} vs {measured:?}");
        assert!(
            (held - Vector3::from(moving)).norm() > 1e-3,
            "not where the reference was"
        );
    }

    #[test]
    fn motion_stops_on_contact_above_the_threshold_then_detours() {
        let (mut t, _) = ready();
        t.set_input("target", target(1, [0.3, -0.2, -0.2]));
        t.step().unwrap();
        assert_eq!(
            t.output::<ModeReport>("mode").unwrap().mode,
            SafetyMode::MOTION
        );
        t.age_inputs();
        for _ in 0..50 {
            t.set_input("wrench", base_wrench([0.0; 3]));
            t.step().unwrap();
        }
        let moving = t.output::<WristReference>("reference").unwrap().position;
        // 0.8 N on x: above 8 thesis units (0.77 N).
        t.set_input("wrench", base_wrench([0.8, 0.0, 0.0]));
        t.set_input(
            "detour",
            DetourProposal {
                point: [0.31, -0.12, -0.2],
                valid: 1,
                ..Default::default()
            },
        );
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.event, m.collisions),
            (SafetyMode::CONTACT, SafetyEvent::CONTACT, 1)
        );
        assert_eq!(m.detour_point, [0.31, -0.12, -0.2]);
        let held = t.output::<WristReference>("reference").unwrap().position;
        assert!(
            (Vector3::from(held) - Vector3::from(moving)).norm() < 1e-3,
            "the stop holds where it is"
        );
        for _ in 0..250 {
            t.set_input("wrench", base_wrench([0.0; 3]));
            t.step().unwrap();
        }
        assert_eq!(
            t.output::<ModeReport>("mode").unwrap().mode,
            SafetyMode::DETOUR,
            "after the hold it moves to the detour point"
        );
    }

    #[test]
    fn a_nan_saturated_or_stale_wrench_holds_the_arm() {
        for (bad, cause) in [
            (
                base_wrench([f64::NAN, 0.0, 0.0]),
                FaultCause::WRENCH_NOT_A_NUMBER,
            ),
            (
                Wrench {
                    frame: 1,
                    flags: Wrench::SATURATED,
                    ..Default::default()
                },
                FaultCause::WRENCH_SATURATED,
            ),
            (
                Wrench {
                    frame: 1,
                    flags: Wrench::INVALID,
                    ..Default::default()
                },
                FaultCause::WRENCH_INVALID,
            ),
        ] {
            let (mut t, _) = ready();
            let before = t.output::<WristReference>("reference").unwrap().position;
            t.set_input("wrench", bad);
            t.step().unwrap();
            let m = t.output::<ModeReport>("mode").unwrap();
            assert_eq!((m.mode, m.event), (SafetyMode::FAULT, SafetyEvent::FAULT));
            assert_eq!(m.fault, cause, "the fault names its cause");
            assert_eq!(
                t.output::<WristReference>("reference").unwrap().position,
                before
            );
        }
        let (mut t, joints) = ready();
        t.set_input_aged("wrench", base_wrench([0.0; 3]), 4);
        t.set_input("joints", joints);
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(m.mode, SafetyMode::FAULT, "a wrench 4 ticks old is a fault");
        assert_eq!(m.fault, FaultCause::WRENCH_STALE);
    }
}

#[cfg(all(test, feature = "chain"))]
mod chain_tests {
    use super::*;
    use pliant_arm::{ArmJoints, ChainArm};
    use pliant_sdk::ArmJointState;
    use pliant_sdk::testing::TestStage;

    const HOME: [f64; 6] = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];

    fn urdf() -> String {
        format!("{}/../../robots/ur5e.urdf", env!("CARGO_MANIFEST_DIR"))
    }

    fn arm() -> ChainArm {
        ChainArm::new(pliant_arm::chain::Chain::load(&urdf(), Some("flange")).unwrap())
    }

    fn joints(q: &[f64]) -> ArmJointState {
        let mut j = ArmJointState {
            count: q.len() as u32,
            ..Default::default()
        };
        j.position[..q.len()].copy_from_slice(q);
        j
    }

    fn target(id: u32, p: Vector3<f64>) -> CartesianTarget {
        CartesianTarget {
            position: p.into(),
            id,
            ..Default::default()
        }
    }

    /// The UR5e at home, tared, in standby.
    fn ready() -> TestStage<Safety> {
        let mut t = TestStage::<Safety>::new(&format!(
            "(urdf: {:?}, tip: Some(\"flange\"), speed_m_s: 0.1)",
            urdf()
        ))
        .unwrap();
        t.set_input(
            "wrench",
            Wrench {
                frame: 1,
                ..Default::default()
            },
        );
        t.set_input("twist", Twist::default());
        t.set_input("detour", DetourProposal::default());
        t.clear_input("target");
        t.set_input("joints", joints(&HOME));
        t.step().unwrap();
        t.step().unwrap();
        assert_eq!(
            t.output::<ModeReport>("mode").unwrap().mode,
            SafetyMode::STANDBY
        );
        t
    }

    #[test]
    fn on_the_ur5e_a_reachable_target_is_driven_to_along_a_line_at_the_speed() {
        let mut t = ready();
        let home = arm().position(&ArmJoints::of(&HOME));
        let goal = home + Vector3::new(0.05, 0.03, -0.04);
        t.set_input("target", target(1, goal));
        // Its check is one solve a tick (the target, then 20 points of its path), so no tick
        // waits for 21 solves; meanwhile the arm stays in standby where it is.
        for tick in 1..PATH_POINTS + 1 {
            t.step().unwrap();
            let m = t.output::<ModeReport>("mode").unwrap();
            assert_eq!(
                (m.mode, m.decided_id),
                (SafetyMode::STANDBY, 0),
                "undecided at tick {tick}"
            );
            let r = Vector3::from(t.output::<WristReference>("reference").unwrap().position);
            assert_eq!(r, home, "the arm stays while its target is checked");
        }
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.event, m.decided_id),
            (SafetyMode::MOTION, SafetyEvent::TARGET_ACCEPTED, 1)
        );
        let mut last = home;
        for _ in 0..2000 {
            t.step().unwrap();
            let r = Vector3::from(t.output::<WristReference>("reference").unwrap().position);
            assert!((r - last).norm() <= 0.1 * 1e-3 + 1e-12, "at most 0.1 m/s");
            // On the straight line from home to the goal.
            let along = (goal - home).normalize();
            assert!(((r - home) - along * (r - home).dot(&along)).norm() < 1e-9);
            last = r;
            if t.output::<ModeReport>("mode").unwrap().mode == SafetyMode::STANDBY {
                break;
            }
        }
        assert_eq!(last, goal, "arrived");
        let r = t.output::<WristReference>("reference").unwrap();
        assert_eq!(r.solved, 0, "no thesis joints for another arm");
    }

    #[test]
    fn on_the_ur5e_a_fault_during_a_targets_check_refuses_it_and_the_arm_never_moves() {
        let mut t = ready();
        let home = arm().position(&ArmJoints::of(&HOME));
        t.set_input("target", target(4, home + Vector3::new(0.05, 0.0, 0.0)));
        for _ in 0..5 {
            t.step().unwrap();
        }
        assert_eq!(t.output::<ModeReport>("mode").unwrap().decided_id, 0);
        t.set_input(
            "wrench",
            Wrench {
                frame: 1,
                force: [f64::NAN, 0.0, 0.0],
                ..Default::default()
            },
        );
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.decided_id, m.refusal),
            (SafetyMode::FAULT, 4, TargetRefusal::IN_FAULT)
        );
        // Healthy again: the check is gone, not resumed; the arm stayed throughout.
        t.set_input(
            "wrench",
            Wrench {
                frame: 1,
                ..Default::default()
            },
        );
        for _ in 0..2000 {
            t.step().unwrap();
            let r = Vector3::from(t.output::<WristReference>("reference").unwrap().position);
            assert_eq!(r, home);
        }
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!((m.mode, m.target_id), (SafetyMode::STANDBY, 0));
    }

    #[test]
    fn on_the_ur5e_a_target_beyond_its_links_or_its_joint_ranges_is_refused_and_said() {
        let mut t = ready();
        t.set_input("target", target(2, Vector3::new(3.0, 0.0, 0.0)));
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.refusal),
            (SafetyMode::STANDBY, TargetRefusal::OUT_OF_REACH)
        );
        assert!(
            t.said()[0].starts_with("target #2 rejected: unreachable"),
            "{:?}",
            t.said()
        );
        // Within the ball of its links but not of the arm (the UR5e reaches ~0.9 m from its
        // shoulder): no joints within the ranges put the flange there.
        t.set_input("target", target(3, Vector3::new(1.1, 0.0, 0.16)));
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.refusal),
            (SafetyMode::STANDBY, TargetRefusal::JOINT_LIMIT)
        );
    }

    #[test]
    fn on_the_ur5e_another_arms_joints_give_no_reference() {
        let mut t = ready();
        t.set_input("joints", joints(&[0.0; 7]));
        t.step().unwrap();
        assert!(t.output::<WristReference>("reference").is_none());
    }
}
