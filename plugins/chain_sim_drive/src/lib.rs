//! `chain_sim_drive`: simulated position drives of any serial arm described by a URDF (its
//! movable joints, base to tip). Each joint follows its command as a first-order lag (time
//! constant `time_constant_s`) within the joint's URDF speed limit and range; when commands go
//! stale (more than `max_stale_ticks`), ask to hold, are for another number of joints or are
//! not finite, the drives hold where they are: a controlled stop, power kept.
//!
//! Config: `(urdf: "robots/ur5e.urdf", tip: Some("flange"), start: [..], time_constant_s:
//! 0.02, max_stale_ticks: 3)`; `start` empty: the middle of each joint's range.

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
    q: Vec<f64>,
    hold: Vec<f64>,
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
    pub fn advance(&mut self, target: &[f64], dt: f64) -> Vec<f64> {
        (0..self.q.len())
            .map(|k| {
                let (lo, hi, speed) = self.limits[k];
                let want = (target[k] - self.q[k]) / self.c.time_constant_s.max(dt);
                let v = want.clamp(-speed, speed);
                self.q[k] = (self.q[k] + v * dt).clamp(lo, hi);
                v
            })
            .collect()
    }

    /// The joints now.
    pub fn joints(&self) -> &[f64] {
        &self.q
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
        if c.urdf.is_empty() {
            return Err(StageError::new(
                "name the arm's URDF: `urdf: \"robots/ur5e.urdf\"`",
            ));
        }
        let chain = Chain::load(&c.urdf, c.tip.as_deref())?;
        let n = chain.dof();
        if n == 0 || n > MAX_ARM_JOINTS {
            return Err(StageError::new(format!(
                "{}: {n} movable joints; an arm has 1 to {MAX_ARM_JOINTS}",
                c.urdf
            )));
        }
        let limits: Vec<(f64, f64, f64)> = chain
            .movable()
            .map(|j| (j.limits.0, j.limits.1, j.max_speed))
            .collect();
        let q = c.start.values().map_err(|e| format!("`start`: {e}"))?;
        let q = if q.is_empty() { chain.mid_range() } else { q };
        if q.len() != n {
            return Err(StageError::new(format!(
                "`start` has {} joints; {} has {n}",
                q.len(),
                c.urdf
            )));
        }
        for (k, (v, (lo, hi, _))) in q.iter().zip(&limits).enumerate() {
            if !(v.is_finite() && lo <= v && v <= hi) {
                return Err(StageError::new(format!(
                    "`start` joint {k} = {v} is outside its range {lo} … {hi}"
                )));
            }
        }
        Ok(ChainSimDrive {
            c,
            limits,
            hold: q.clone(),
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
        let n = self.q.len();
        let cmd = i.command.get();
        let why = if i
            .command
            .staleness()
            .is_none_or(|s| s > self.c.max_stale_ticks)
        {
            Some((said::STALE, vec![]))
        } else if cmd.hold != 0 {
            Some((said::ASKED, vec![]))
        } else if cmd.count as usize != n {
            Some((said::WRONG_COUNT, vec![f64::from(cmd.count), n as f64]))
        } else if !cmd.position[..n].iter().all(|v| v.is_finite()) {
            Some((said::NOT_FINITE, vec![]))
        } else {
            None
        };
        let target: Vec<f64> = match &why {
            None => cmd.position[..n].to_vec(),
            Some(_) => self.hold.clone(),
        };
        // Said once per hold (the first command's absence at start is a hold too).
        match why {
            Some((event, values)) if !self.holding => {
                self.holding = true;
                tick.event(event, &values);
            }
            Some(_) => {}
            None => self.holding = false,
        }
        let v = self.advance(&target, tick.dt());
        if !self.holding {
            self.hold = self.q.clone();
        }
        let mut state = ArmJointState {
            count: n as u32,
            ..Default::default()
        };
        state.position[..n].copy_from_slice(&self.q);
        state.velocity[..n].copy_from_slice(&v);
        o.joint_state.put(state);
        Ok(())
    }
}

pliant_sdk::export_stage!(ChainSimDrive, "chain_sim_drive");
