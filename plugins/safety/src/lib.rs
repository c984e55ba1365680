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

use nalgebra::Vector3;
use pliant_arm::{ArmGeometry, JointLimits};
use pliant_sdk::{
    CartesianTarget, DetourProposal, JointState, ModeReport, SafetyEvent, SafetyMode, Stage,
    StageError, Tick, Twist, Wrench, WristReference, inputs, outputs, parse_config,
};

/// Configuration of `safety`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// Cruise speed of the motion mode [m/s] (the thesis's safe speed: 0.17).
    pub speed_m_s: f64,
    /// Acceleration limit [m/s²].
    pub accel_m_s2: f64,
    /// Contact threshold per axis [N] (8 thesis units ≈ 0.77 N).
    pub threshold_n: [f64; 3],
    /// A new contact is armed only when every component is below `hysteresis × threshold`.
    pub hysteresis: f64,
    /// How long to hold after a contact before the detour [s].
    pub hold_s: f64,
    /// Detours per target before giving up.
    pub max_detours: u32,
    /// Inputs older than this many periods (ticks) are faults: a count of periods because a
    /// period is what it means (that many samples missed in a row).
    pub max_stale_ticks: u32,
    /// How long the inputs must be healthy before the fault hold ends [s].
    pub recover_s: f64,
    /// Distance kept from the workspace boundary [m].
    pub workspace_margin_m: f64,
    /// Arm geometry.
    pub geometry: ArmGeometry,
    /// Joint limits, for checking targets.
    pub limits: JointLimits,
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
            geometry: ArmGeometry::default(),
            limits: JointLimits::default(),
        }
    }
}

inputs! {
    /// Base-frame wrench, compliant velocity, detour proposal, target and joints (feedback).
    pub struct SafetyInputs { wrench: Wrench, twist: Twist, detour: DetourProposal, target: CartesianTarget, joints: JointState }
}
outputs! {
    /// The wrist reference for IK and the mode report.
    pub struct SafetyOutputs { reference: WristReference, mode: ModeReport }
}

/// The stage.
pub struct Safety {
    c: SafetyConfig,
    mode: SafetyMode,
    reference: Option<Vector3<f64>>,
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
    report: ModeReport,
}

impl Safety {
    fn event(&mut self, event: SafetyEvent, seq: u64) {
        self.report.event = event;
        self.report.event_seq = seq as u32;
    }

    /// Why `goal` cannot be a target from `from` at joints `q`, if it cannot: the target, or
    /// a point of the straight path to it, is out of reach or outside the joint limits.
    pub fn check_target(
        &self,
        from: &Vector3<f64>,
        goal: &Vector3<f64>,
        q: &[f64; 4],
    ) -> Result<(), String> {
        // The target itself first, so its own problem (reach, joint limit) is what is said.
        self.c
            .geometry
            .ik(goal, q, &self.c.limits)
            .map_err(|e| e.to_string())?;
        let mut q = *q;
        for k in 1..=20 {
            let p = from + (goal - from) * (k as f64 / 20.0);
            q = self
                .c
                .geometry
                .ik(&p, &q, &self.c.limits)
                .map_err(|e| format!("the straight path to it leaves the workspace: {e}"))?;
        }
        Ok(())
    }

    /// A target that arrives during the fault hold is refused, with the reason.
    fn refuse_in_fault(&mut self, seq: u64) {
        if let Some(t) = self.next_target.take() {
            eprintln!(
                "safety: target #{} rejected: the arm holds in a fault (stale, NaN or saturated inputs); send it again when the fault has cleared",
                t.id
            );
            self.event(SafetyEvent::TARGET_REJECTED, seq);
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

impl Stage for Safety {
    type Inputs<'a> = SafetyInputs<'a>;
    type Outputs<'a> = SafetyOutputs<'a>;

    fn create(config: &str) -> Result<Self, StageError> {
        let c: SafetyConfig = parse_config(config)?;
        if !(c.speed_m_s > 0.0 && c.accel_m_s2 > 0.0) || c.threshold_n.iter().any(|t| *t <= 0.0) {
            return Err("speed_m_s, accel_m_s2 and threshold_n must be positive".into());
        }
        if !(c.recover_s.is_finite() && (0.0..=60.0).contains(&c.recover_s)) {
            return Err(format!(
                "recover_s must be a number of seconds from 0 to 60, not {}",
                c.recover_s
            )
            .into());
        }
        Ok(Safety {
            c,
            mode: SafetyMode::WAITING,
            reference: None,
            speed: 0.0,
            target: None,
            last_target_id: 0,
            detour_point: Vector3::zeros(),
            hold_until: 0.0,
            armed: true,
            healthy_s: 0.0,
            next_target: None,
            report: ModeReport::default(),
        })
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        i: SafetyInputs<'_>,
        mut o: SafetyOutputs<'_>,
    ) -> Result<(), StageError> {
        let dt = tick.dt();
        let stale = |s: Option<u32>| s.is_none_or(|s| s > self.c.max_stale_ticks);
        let Some(joints) = i.joints.latest() else {
            return Ok(());
        };
        let q = joints.position;
        if self.reference.is_none() {
            self.reference = Some(self.c.geometry.fk(&q));
        }
        let w = i.wrench.get();
        let wrench_ok = !stale(i.wrench.staleness())
            && w.flags & (Wrench::INVALID | Wrench::SATURATED) == 0
            && w.force.iter().all(|f| f.is_finite());
        let joints_ok = !stale(i.joints.staleness());
        let tared = w.flags & Wrench::UNTARED == 0;
        let force = Vector3::from(w.force);
        let mut velocity = Vector3::zeros();
        // A new target is never dropped: taken when the machine can, queued while the sensor
        // tares, refused with a reason in the fault hold.
        if let Some(t) = i.target.fresh()
            && t.id != 0
            && t.id != self.last_target_id
        {
            self.last_target_id = t.id;
            self.next_target = Some(*t);
        }

        if !(wrench_ok && joints_ok) {
            // While starting up, inputs that have not arrived yet are expected; a reading
            // that arrived but is NaN or saturated is a fault even then.
            let bad_reading = !stale(i.wrench.staleness()) && !wrench_ok;
            let enter_fault = match self.mode {
                SafetyMode::FAULT => false,
                SafetyMode::WAITING => bad_reading,
                _ => true,
            };
            if enter_fault {
                self.mode = SafetyMode::FAULT;
                self.target = None;
                self.speed = 0.0;
                self.event(SafetyEvent::FAULT, tick.seq());
            }
            self.healthy_s = 0.0;
            self.refuse_in_fault(tick.seq());
        } else if self.mode == SafetyMode::FAULT {
            self.healthy_s += dt;
            if self.healthy_s >= self.c.recover_s - 1e-3 * dt {
                self.mode = SafetyMode::STANDBY;
                self.event(SafetyEvent::FAULT_CLEARED, tick.seq());
            } else {
                self.refuse_in_fault(tick.seq());
            }
        } else if self.mode == SafetyMode::WAITING {
            if let Some(t) = &self.next_target
                && self.report.event != SafetyEvent::TARGET_QUEUED
            {
                eprintln!(
                    "safety: target #{} queued: the sensor is still taring (or the joints have not arrived); it is taken when the arm is ready",
                    t.id
                );
                self.event(SafetyEvent::TARGET_QUEUED, tick.seq());
            }
            if tared {
                self.mode = SafetyMode::STANDBY;
            }
        } else {
            // New target?
            if let Some(t) = self.next_target.take() {
                let goal = Vector3::from(t.position);
                let from = self.reference.expect("set");
                match self.check_target(&from, &goal, &q) {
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
                        self.event(SafetyEvent::TARGET_ACCEPTED, tick.seq());
                    }
                    Err(why) => {
                        eprintln!(
                            "safety: target #{} ({:.3}, {:.3}, {:.3}) m rejected: {why}; the arm stays where it is",
                            t.id, goal.x, goal.y, goal.z
                        );
                        self.event(SafetyEvent::TARGET_REJECTED, tick.seq());
                    }
                }
            }
            let over = (0..3).any(|k| force[k].abs() > self.c.threshold_n[k]);
            let under = (0..3).all(|k| force[k].abs() < self.c.threshold_n[k] * self.c.hysteresis);
            if under {
                self.armed = true;
            }
            if matches!(
                self.mode,
                SafetyMode::MOTION | SafetyMode::CONTACT | SafetyMode::DETOUR
            ) {
                self.report.peak_force = self.report.peak_force.max(w.max_abs_force());
            }
            match self.mode {
                SafetyMode::STANDBY => {
                    // At rest (no push beyond the admittance dead band) there is nothing to check.
                    if let Some(tw) = i.twist.fresh().filter(|tw| tw.linear != [0.0; 3]) {
                        let v = Vector3::from(tw.linear);
                        let r = self.reference.expect("set") + v * dt;
                        let clamped = self
                            .c
                            .geometry
                            .clamp_to_workspace(&r, self.c.workspace_margin_m);
                        // Yield only where the arm can go (joint limits included).
                        if self.c.geometry.ik(&clamped, &q, &self.c.limits).is_ok() {
                            self.reference = Some(clamped);
                            velocity = v;
                        }
                    }
                }
                SafetyMode::MOTION => {
                    let (goal, cruise, _) = self.target.expect("motion has a target");
                    if over && self.armed {
                        self.armed = false;
                        self.report.collisions += 1;
                        self.event(SafetyEvent::CONTACT, tick.seq());
                        if self.report.detours >= self.c.max_detours {
                            self.mode = SafetyMode::GAVE_UP;
                            self.event(SafetyEvent::GAVE_UP, tick.seq());
                        } else {
                            let p = i
                                .detour
                                .fresh()
                                .filter(|d| d.valid != 0)
                                .map(|d| Vector3::from(d.point));
                            let r = self.reference.expect("set");
                            self.detour_point =
                                p.unwrap_or_else(|| r - (goal - r).normalize() * 0.02);
                            self.report.detour_point = self.detour_point.into();
                            self.mode = SafetyMode::CONTACT;
                            self.hold_until = tick.time() + self.c.hold_s;
                        }
                        self.speed = 0.0;
                    } else {
                        let (arrived, v) = self.move_toward(&goal, cruise, dt);
                        velocity = v;
                        if arrived {
                            self.mode = SafetyMode::STANDBY;
                            self.target = None;
                            self.event(SafetyEvent::TARGET_REACHED, tick.seq());
                        }
                    }
                }
                SafetyMode::CONTACT => {
                    if tick.time() >= self.hold_until {
                        self.mode = SafetyMode::DETOUR;
                        self.event(SafetyEvent::DETOUR, tick.seq());
                    }
                }
                SafetyMode::DETOUR => {
                    let goal = self.detour_point;
                    let (arrived, v) = self.move_toward(&goal, self.c.speed_m_s, dt);
                    velocity = v;
                    if arrived {
                        self.report.detours += 1;
                        self.mode = SafetyMode::MOTION;
                        self.event(SafetyEvent::RESUMED, tick.seq());
                    }
                }
                _ => {}
            }
        }
        self.report.mode = self.mode;
        o.reference.put(WristReference {
            position: self.reference.expect("set").into(),
            velocity: velocity.into(),
            ..Default::default()
        });
        o.mode.put(self.report);
        Ok(())
    }
}

pliant_sdk::export_stage!(Safety, "safety");

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::testing::TestStage;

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
        let mut t = TestStage::<Safety>::new("()").unwrap();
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
    fn a_target_sent_while_taring_is_queued_and_one_sent_in_a_fault_is_refused() {
        let (mut t, joints) = ready();
        // Back to an untared sensor: a fresh stage that sees UNTARED wrenches.
        let mut w = TestStage::<Safety>::new("()").unwrap();
        let untared = Wrench {
            frame: 1,
            flags: Wrench::UNTARED,
            ..Default::default()
        };
        w.set_input("wrench", untared);
        w.set_input("twist", Twist::default());
        w.set_input("detour", DetourProposal::default());
        w.set_input("joints", joints);
        w.set_input(
            "target",
            CartesianTarget {
                position: [0.3, -0.2, -0.2],
                id: 3,
                ..Default::default()
            },
        );
        w.step().unwrap();
        let m = w.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.event),
            (SafetyMode::WAITING, SafetyEvent::TARGET_QUEUED)
        );
        w.set_input_aged(
            "target",
            CartesianTarget {
                position: [0.3, -0.2, -0.2],
                id: 3,
                ..Default::default()
            },
            5,
        );
        w.set_input(
            "wrench",
            Wrench {
                frame: 1,
                ..Default::default()
            },
        ); // tared now
        w.step().unwrap();
        w.step().unwrap();
        let m = w.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.event, m.target_id),
            (SafetyMode::MOTION, SafetyEvent::TARGET_ACCEPTED, 3),
            "the queued target is taken once the sensor is tared"
        );
        // In the fault hold a target is refused, not kept for later.
        t.set_input(
            "wrench",
            Wrench {
                frame: 1,
                force: [f64::NAN, 0.0, 0.0],
                ..Default::default()
            },
        );
        t.step().unwrap();
        t.set_input(
            "target",
            CartesianTarget {
                position: [0.3, -0.2, -0.2],
                id: 9,
                ..Default::default()
            },
        );
        t.step().unwrap();
        let m = t.output::<ModeReport>("mode").unwrap();
        assert_eq!(
            (m.mode, m.event),
            (SafetyMode::FAULT, SafetyEvent::TARGET_REJECTED)
        );
    }

    #[test]
    fn the_fault_hold_lasts_recover_s_at_every_rate() {
        for rate in [100.0, 1000.0, 4000.0] {
            let (_, joints) = ready();
            let mut t = TestStage::<Safety>::create("(recover_s: 0.1)").unwrap();
            t.tick = pliant_sdk::Tick::simulated(0, 1.0 / rate);
            t.start().unwrap();
            t.set_input("twist", Twist::default());
            t.set_input("detour", DetourProposal::default());
            t.clear_input("target");
            t.set_input("joints", joints);
            t.set_input(
                "wrench",
                Wrench {
                    frame: 1,
                    ..Default::default()
                },
            );
            t.step().unwrap();
            t.set_input(
                "wrench",
                Wrench {
                    frame: 1,
                    force: [f64::NAN, 0.0, 0.0],
                    ..Default::default()
                },
            );
            t.step().unwrap();
            t.set_input(
                "wrench",
                Wrench {
                    frame: 1,
                    ..Default::default()
                },
            );
            let mut held = 0;
            while t.output::<ModeReport>("mode").unwrap().mode == SafetyMode::FAULT {
                t.step().unwrap();
                held += 1;
            }
            assert_eq!(held, (0.1 * rate) as u32, "{rate} Hz");
        }
    }

    #[test]
    fn an_unreachable_target_is_rejected_and_the_arm_stays() {
        let (mut t, _) = ready();
        let before = t.output::<WristReference>("reference").unwrap().position;
        t.set_input(
            "target",
            CartesianTarget {
                position: [0.45, -0.1, -0.3],
                id: 7,
                ..Default::default()
            },
        );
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
    fn motion_stops_on_contact_above_the_threshold_then_detours() {
        let (mut t, _) = ready();
        t.set_input(
            "target",
            CartesianTarget {
                position: [0.3, -0.2, -0.2],
                id: 1,
                ..Default::default()
            },
        );
        t.step().unwrap();
        assert_eq!(
            t.output::<ModeReport>("mode").unwrap().mode,
            SafetyMode::MOTION
        );
        t.age_inputs();
        for _ in 0..50 {
            t.set_input(
                "wrench",
                Wrench {
                    frame: 1,
                    ..Default::default()
                },
            );
            t.step().unwrap();
        }
        let moving = t.output::<WristReference>("reference").unwrap().position;
        // 0.8 N on x: above 8 thesis units (0.77 N).
        t.set_input(
            "wrench",
            Wrench {
                frame: 1,
                force: [0.8, 0.0, 0.0],
                ..Default::default()
            },
        );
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
            t.set_input(
                "wrench",
                Wrench {
                    frame: 1,
                    ..Default::default()
                },
            );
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
        for bad in [
            Wrench {
                frame: 1,
                force: [f64::NAN, 0.0, 0.0],
                ..Default::default()
            },
            Wrench {
                frame: 1,
                flags: Wrench::SATURATED,
                ..Default::default()
            },
        ] {
            let (mut t, _) = ready();
            let before = t.output::<WristReference>("reference").unwrap().position;
            t.set_input("wrench", bad);
            t.step().unwrap();
            let m = t.output::<ModeReport>("mode").unwrap();
            assert_eq!((m.mode, m.event), (SafetyMode::FAULT, SafetyEvent::FAULT));
            assert_eq!(
                t.output::<WristReference>("reference").unwrap().position,
                before
            );
        }
        let (mut t, joints) = ready();
        t.set_input_aged(
            "wrench",
            Wrench {
                frame: 1,
                ..Default::default()
            },
            4,
        );
        t.set_input("joints", joints);
        t.step().unwrap();
        assert_eq!(
            t.output::<ModeReport>("mode").unwrap().mode,
            SafetyMode::FAULT,
            "a wrench 4 ticks old is a fault"
        );
    }
}
