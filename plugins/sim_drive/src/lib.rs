//! `sim_drive`: four simulated EPOS position drives. Each joint follows its command as a
//! first-order lag (time constant `time_constant_s`, the drive's PID loop) within the joint
//! speed limits and ranges of Table 2.1; positions are measured through a quantised encoder
//! (counts per motor revolution × gear ratio). When commands go stale (more than
//! `max_stale_ticks`) or ask to hold, the drive holds where it is: a controlled stop with power kept.
//! Joint ranges, speeds, gears and encoders come from the pipeline's robot description.

use pliant_arm::scenario::Scenario;
use pliant_arm::{Drives, JointLimits, Robot};
use pliant_sdk::{
    Context, Fields, JointCommand, JointState, Stage, StageError, Tick, inputs, outputs,
    parse_config,
};

/// Configuration of `sim_drive`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimDriveConfig {
    /// Scenario whose `start` gives the initial wrist position (or set `start`).
    pub scenario: Option<String>,
    /// Initial wrist position [m] when there is no scenario.
    pub start: [f64; 3],
    /// Position-loop time constant [s] (0…10).
    pub time_constant_s: f64,
    /// Commands older than this many periods are ignored and the drive holds (0…1000).
    pub max_stale_ticks: u32,
}

impl Default for SimDriveConfig {
    fn default() -> Self {
        SimDriveConfig {
            scenario: None,
            start: [0.3, -0.1, -0.1],
            time_constant_s: 0.02,
            max_stale_ticks: 3,
        }
    }
}

inputs! {
    /// Joint commands.
    pub struct DriveInputs { command: JointCommand }
}
outputs! {
    /// Measured joints (fed back to the other stages).
    pub struct DriveOutputs { joint_state: JointState }
}

/// The stage.
pub struct SimDrive {
    c: SimDriveConfig,
    limits: JointLimits,
    drives: Drives,
    q: [f64; 4],
    hold: [f64; 4],
}

impl SimDrive {
    /// Advances the joints toward `target` by `dt`; returns the velocities.
    pub fn advance(&mut self, target: &[f64; 4], dt: f64) -> [f64; 4] {
        let mut v = [0.0; 4];
        for k in 0..4 {
            let want = (target[k] - self.q[k]) / self.c.time_constant_s.max(dt);
            v[k] = want.clamp(-self.limits.max_speed[k], self.limits.max_speed[k]);
            self.q[k] = (self.q[k] + v[k] * dt).clamp(self.limits.min[k], self.limits.max[k]);
        }
        v
    }
    fn measured(&self) -> [f64; 4] {
        core::array::from_fn(|k| {
            let per_rad = self.drives.counts_per_rad(k);
            (self.q[k] * per_rad).round() / per_rad
        })
    }
}

impl Stage for SimDrive {
    type Inputs<'a> = DriveInputs<'a>;
    type Outputs<'a> = DriveOutputs<'a>;

    const USES_ROBOT: bool = true;

    fn create(config: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let c: SimDriveConfig = parse_config(config)?;
        let f = Fields::of(config);
        f.each_within("start", &c.start, -10.0, 10.0, "m")?;
        f.within("time_constant_s", c.time_constant_s, 0.0, 10.0, "s")?;
        f.count("max_stale_ticks", c.max_stale_ticks, 1000, "periods")?;
        let robot = Robot::from_context(context)?;
        let start = match &c.scenario {
            Some(path) => Scenario::load(path)?.start,
            None => c.start,
        };
        let q = robot.joints_at(start)?;
        Ok(SimDrive {
            c,
            limits: robot.joints,
            drives: robot.drives,
            q,
            hold: q,
        })
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        i: DriveInputs<'_>,
        mut o: DriveOutputs<'_>,
    ) -> Result<(), StageError> {
        let usable = i
            .command
            .staleness()
            .is_some_and(|s| s <= self.c.max_stale_ticks)
            && i.command.get().hold == 0;
        let target = if usable {
            let t = i.command.get().position;
            if t.iter().all(|v| v.is_finite()) {
                t
            } else {
                self.hold
            }
        } else {
            self.hold
        };
        let v = self.advance(&target, tick.dt());
        if usable {
            self.hold = self.q;
        }
        o.joint_state.put(JointState {
            position: self.measured(),
            velocity: v,
            ..Default::default()
        });
        Ok(())
    }
}

pliant_sdk::export_stage!(SimDrive, "sim_drive");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joints_respect_speed_limits_and_ranges() {
        let mut d =
            SimDrive::create("(start: (0.3, -0.1, -0.1))", &pliant_arm::thesis_context()).unwrap();
        let far = [3.0, 3.0, 3.0, 3.0];
        for _ in 0..100 {
            let v = d.advance(&far, 0.001);
            for k in 0..4 {
                assert!(v[k].abs() <= d.limits.max_speed[k] + 1e-12);
            }
        }
        for _ in 0..100_000 {
            d.advance(&far, 0.001);
        }
        assert!(
            (d.q[1] - d.limits.max[1]).abs() < 1e-12,
            "θ2 stops at its range"
        );
    }
}
