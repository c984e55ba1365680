//! `canopen_drive`: the arm's four joints as CiA 402 position drives on a CANopen bus (the
//! thesis's Maxon EPOS), speaking the protocol frame by frame (`pliant-canopen`).
//!
//! `create` checks the bus budget: SYNC plus, per joint, an RPDO (target position) and a TPDO
//! (statusword, position actual) every period must fit in 80 % of the bit rate (worst-case bit
//! stuffing), or `pliant check` refuses the pipeline with the load and what fits. `start` brings
//! every drive up: NMT pre-operational, SDO writes of the mode (cyclic synchronous position, 8,
//! or EPOS position mode, −1), the PDO mapping (0x607A → RPDO1; 0x6041 and 0x6064 → TPDO1) and
//! the heartbeat, NMT start, then the power state machine (shutdown 0x06 → switch on 0x07 →
//! enable operation 0x0F; a drive in fault first gets a fault reset, a rising edge of bit 7),
//! each drive enabled where it stands. Every tick: SYNC, then each joint's command as an RPDO;
//! the TPDOs that come back are the measured `JointState`. An EMCY, a missing heartbeat, a
//! following error (statusword bit 13), a drive leaving "operation enabled", a stale or held
//! command, or a command beyond a joint's range: every drive holds where it is and the joint and
//! the reason are said; a command beyond the range is never sent. A drive that faulted is not
//! re-enabled by itself. `stop` disables every drive in order (quick stop, then disable
//! voltage), also on Ctrl-C. Gear ratios, encoder counts and ranges: the robot description.
//!
//! The bus: `Simulated` — the drives simulated on a virtual bus in this process
//! (`pliant_canopen::sim`). SocketCAN (`can0`) is the next step of this stage.

use std::io::Write;
use std::time::{Duration, Instant};

use pliant_arm::scenario::Scenario;
use pliant_arm::{JointLimits, Robot};
use pliant_canopen::Bus;
use pliant_canopen::sim::{Cia402Drive, DriveSpec, VirtualBus};
use pliant_canopen::socketcan_bus::SocketCanBus;
use pliant_canopen::{DriveState, Frame, Nmt, STATUS_FOLLOWING_ERROR, Sdo, cob, control, object};
use pliant_sdk::{
    Context, Fields, JointCommand, JointState, Stage, StageError, Tick, inputs, outputs,
    parse_config,
};

/// The share of the bus the periodic frames may take (the rest: EMCY, heartbeats, SDO).
pub const BUS_BUDGET: f64 = 0.8;

/// Which operation mode the drives run in.
#[derive(serde::Deserialize, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DriveMode {
    /// Cyclic synchronous position (mode 8), current drives.
    #[default]
    Csp,
    /// The position mode of first-generation EPOS (mode −1), which the thesis used.
    EposPosition,
}

/// The bus.
#[derive(serde::Deserialize, Clone, Debug, PartialEq)]
pub enum BusKind {
    /// Simulated CiA 402 drives on a virtual bus in this process.
    Simulated {
        /// Scenario whose `start` gives the joints' starting position (or the ready pose).
        #[serde(default)]
        scenario: Option<String>,
        /// Make a drive fault: node and time [s].
        #[serde(default)]
        fault: Option<(u8, f64)>,
    },
    /// A SocketCAN interface (`can0`; `vcan0` for a virtual one), brought up outside pliant
    /// (`ip link set can0 up type can bitrate 1000000`).
    SocketCan {
        /// The interface.
        interface: String,
    },
}

/// Configuration of `canopen_drive`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CanopenConfig {
    /// The bus and what is on it.
    pub bus: BusKind,
    /// Bit rate [bit/s] (10 000…1 000 000).
    pub bitrate: f64,
    /// Node ids of θ1…θ4 (1…127, distinct).
    pub nodes: [u8; 4],
    /// Operation mode.
    pub mode: DriveMode,
    /// Heartbeat period each drive produces [ms] (10…10 000); three missed: the arm holds.
    pub heartbeat_ms: u32,
    /// Commands older than this many periods are not used: the drives hold (0…1000).
    pub max_stale_ticks: u32,
    /// How long an SDO answer may take at start and stop [s] (0.001…5).
    pub sdo_timeout_s: f64,
    /// Write every frame sent and received to this file in the candump log format.
    pub can_log: Option<String>,
}

impl Default for CanopenConfig {
    fn default() -> Self {
        CanopenConfig {
            bus: BusKind::Simulated {
                scenario: None,
                fault: None,
            },
            bitrate: 1e6,
            nodes: [1, 2, 3, 4],
            mode: DriveMode::Csp,
            heartbeat_ms: 100,
            max_stale_ticks: 3,
            sdo_timeout_s: 0.1,
            can_log: None,
        }
    }
}

inputs! {
    /// Joint commands.
    pub struct CanopenInputs { command: JointCommand }
}
outputs! {
    /// The measured joints.
    pub struct CanopenOutputs { joint_state: JointState }
}

/// What is known of one drive.
#[derive(Clone, Copy, Debug, Default)]
struct Joint {
    statusword: u16,
    position: i32,
    /// Tick of the last TPDO, and pipeline time of the last heartbeat.
    tpdo_seq: u64,
    heartbeat_s: f64,
    emcy: Option<u16>,
}

/// The stage.
pub struct CanopenDrive {
    c: CanopenConfig,
    joints: JointLimits,
    /// Increments per radian of each joint (encoder counts × gear ratio / 2π).
    per_rad: [f64; 4],
    bus: Option<Box<dyn Bus + Send>>,
    state: [Joint; 4],
    hold: Option<([i32; 4], Hold)>,
    log: Option<std::io::BufWriter<std::fs::File>>,
    /// The log's clock: seconds since the Unix epoch when it opened, and a monotonic clock
    /// from then, so its stamps never run backwards (candump's own: wall time at capture).
    log_clock: (f64, Instant),
    /// The interface name the log gives (the SocketCAN interface, or `virtual`).
    log_interface: String,
    /// The loop's period [s] (the CSP interpolation period).
    period_s: f64,
    last_position: Option<[f64; 4]>,
    start_q: [f64; 4],
    frames: u64,
    /// Frames of a joint's node that were not what their COB-ID promises (wrong length).
    malformed: u64,
}

/// The frames a period needs: SYNC, and per joint an RPDO (4 bytes) and a TPDO (6 bytes).
pub fn periodic_frames() -> [u8; 9] {
    [0, 4, 6, 4, 6, 4, 6, 4, 6]
}

impl CanopenDrive {
    /// One line of the log in candump's own format (`candump -l`: `(SECONDS.MICROS) IFACE
    /// ID#DATA`, nothing after it), stamped by the log's clock whatever the pipeline's time.
    fn log(&mut self, _time: f64, _dir: &str, f: &Frame) {
        if let Some(w) = &mut self.log {
            let (epoch, t0) = self.log_clock;
            let now = epoch + t0.elapsed().as_secs_f64();
            let _ = writeln!(
                w,
                "{}",
                pliant_canopen::candump_line(now, &self.log_interface, f)
            );
        }
    }

    fn send(&mut self, time: f64, f: Frame) -> Result<(), StageError> {
        self.log(time, "tx", &f);
        self.bus
            .as_mut()
            .expect("started")
            .send(&f)
            .map_err(|e| StageError::new(format!("cannot send on the CAN bus: {e}")))
    }

    /// One received frame: TPDO, EMCY or heartbeat of a joint's node.
    fn take(&mut self, seq: u64, time: f64, f: &Frame) {
        let (function, node) = cob::split(f.id);
        let Some(k) = self.c.nodes.iter().position(|&n| n == node) else {
            return;
        };
        let j = &mut self.state[k];
        match function {
            cob::TPDO1 if f.len == 6 => {
                j.statusword = u16::from_le_bytes([f.data[0], f.data[1]]);
                j.position = i32::from_le_bytes([f.data[2], f.data[3], f.data[4], f.data[5]]);
                j.tpdo_seq = seq;
            }
            cob::EMCY if f.len >= 2 => j.emcy = Some(u16::from_le_bytes([f.data[0], f.data[1]])),
            cob::HEARTBEAT if f.len == 1 => j.heartbeat_s = time,
            cob::TPDO1 | cob::EMCY | cob::HEARTBEAT => self.malformed += 1, // counted, ignored
            _ => {}
        }
    }

    fn drain(&mut self, seq: u64, time: f64) {
        if let Some(bus) = self.bus.as_mut() {
            bus.at(time);
        }
        while let Some(f) = self.bus.as_mut().and_then(|b| b.recv()) {
            self.log(time, "rx", &f);
            self.frames += 1;
            self.take(seq, time, &f);
        }
    }

    /// An SDO request to joint `k`'s node and its answer.
    fn sdo(&mut self, k: usize, request: Sdo) -> Result<Sdo, String> {
        let node = self.c.nodes[k];
        self.send(
            0.0,
            Frame::new(cob::SDO_RX + node as u16, &request.encode()).expect("8 bytes"),
        )
        .map_err(|e| e.message)?;
        let until = Instant::now() + Duration::from_secs_f64(self.c.sdo_timeout_s);
        loop {
            while let Some(f) = self.bus.as_mut().and_then(|b| b.recv()) {
                self.log(0.0, "rx", &f);
                if f.id == cob::SDO_TX + node as u16 {
                    return match Sdo::decode(f.bytes()) {
                        Some(Sdo::Abort { index, sub, code }) => Err(format!(
                            "θ{} (node {node}) refused SDO {index:#06x}:{sub}: abort code {code:#010x}",
                            k + 1
                        )),
                        Some(answer) => Ok(answer),
                        None => Err(format!(
                            "θ{} (node {node}) sent a malformed SDO answer",
                            k + 1
                        )),
                    };
                }
                self.take(0, 0.0, &f);
            }
            if Instant::now() >= until {
                return Err(format!(
                    "θ{} (node {node}) did not answer an SDO within {} s: is it powered, on the bus, with that node id?",
                    k + 1,
                    self.c.sdo_timeout_s
                ));
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }

    fn write(&mut self, k: usize, index: u16, sub: u8, value: u32, size: u8) -> Result<(), String> {
        self.sdo(
            k,
            Sdo::Download {
                index,
                sub,
                value,
                size,
            },
        )
        .map(drop)
    }

    fn read_state(&mut self, k: usize) -> Result<Option<DriveState>, String> {
        match self.sdo(
            k,
            Sdo::Upload {
                index: object::STATUSWORD,
                sub: 0,
            },
        )? {
            Sdo::UploadOk { value, .. } => Ok(DriveState::of_statusword(value as u16)),
            other => Err(format!("θ{}: an unexpected SDO answer {other:?}", k + 1)),
        }
    }

    /// The bring-up of joint `k`'s drive, pre-operational (README, "bring-up"): the mode,
    /// read back from its display; for CSP the interpolation period; each PDO remapped by
    /// CiA 301's procedure (invalidate, count 0, entries, count, transmission type, valid);
    /// the heartbeat.
    fn bring_up(&mut self, k: usize) -> Result<(), String> {
        let mode = match self.c.mode {
            DriveMode::Csp => object::MODE_CSP,
            DriveMode::EposPosition => object::MODE_EPOS_POSITION,
        };
        self.write(k, object::MODES_OF_OPERATION, 0, mode as u8 as u32, 1)?;
        let shown = match self.sdo(
            k,
            Sdo::Upload {
                index: object::MODES_OF_OPERATION_DISPLAY,
                sub: 0,
            },
        )? {
            Sdo::UploadOk { value, .. } => value as u8 as i8,
            other => return Err(format!("θ{}: an unexpected SDO answer {other:?}", k + 1)),
        };
        if shown != mode {
            return Err(format!(
                "θ{} (node {}) was set to mode {mode} but displays mode {shown} (0x6061): check that the drive supports it",
                k + 1,
                self.c.nodes[k]
            ));
        }
        if self.c.mode == DriveMode::Csp {
            // The loop's period in ms (a period of 10⁻³ s units): 0x60C2:01 value, :02 = −3.
            let ms = (self.period_s * 1e3).round().clamp(1.0, 255.0) as u32;
            self.write(k, object::INTERPOLATION_PERIOD, 1, ms, 1)?;
            self.write(k, object::INTERPOLATION_PERIOD, 2, (-3i8) as u8 as u32, 1)?;
        }
        let node = u32::from(self.c.nodes[k]);
        self.remap(
            k,
            object::RPDO1_COMM,
            object::RPDO1_MAPPING,
            u32::from(cob::RPDO1) + node,
            &[object::mapping(object::TARGET_POSITION, 0, 32)],
        )?;
        self.remap(
            k,
            object::TPDO1_COMM,
            object::TPDO1_MAPPING,
            u32::from(cob::TPDO1) + node,
            &[
                object::mapping(object::STATUSWORD, 0, 16),
                object::mapping(object::POSITION_ACTUAL, 0, 32),
            ],
        )?;
        self.write(k, object::HEARTBEAT_TIME, 0, self.c.heartbeat_ms, 2)?;
        Ok(())
    }

    /// CiA 301's PDO remapping: invalidate (COB-ID bit 31), mapping count 0, the entries, the
    /// count, transmission type 1 (synchronous, every SYNC), valid again.
    fn remap(
        &mut self,
        k: usize,
        comm: u16,
        mapping: u16,
        cob_id: u32,
        entries: &[u32],
    ) -> Result<(), String> {
        self.write(k, comm, 1, object::PDO_INVALID | cob_id, 4)?;
        self.write(k, mapping, 0, 0, 1)?;
        for (sub, entry) in entries.iter().enumerate() {
            self.write(k, mapping, sub as u8 + 1, *entry, 4)?;
        }
        self.write(k, mapping, 0, entries.len() as u32, 1)?;
        self.write(k, comm, 2, 1, 1)?;
        self.write(k, comm, 1, cob_id, 4)
    }

    fn enable(&mut self, k: usize) -> Result<(), String> {
        if self.read_state(k)? == Some(DriveState::Fault) {
            self.write(k, object::CONTROLWORD, 0, 0, 2)?;
            self.write(
                k,
                object::CONTROLWORD,
                0,
                u32::from(control::FAULT_RESET),
                2,
            )?;
        }
        for (cw, want) in [
            (control::SHUTDOWN, DriveState::ReadyToSwitchOn),
            (control::SWITCH_ON, DriveState::SwitchedOn),
            (control::ENABLE_OPERATION, DriveState::OperationEnabled),
        ] {
            self.write(k, object::CONTROLWORD, 0, u32::from(cw), 2)?;
            let now = self.read_state(k)?;
            if now != Some(want) {
                return Err(format!(
                    "θ{} (node {}) is {now:?} after controlword {cw:#06x}, not {want:?}",
                    k + 1,
                    self.c.nodes[k]
                ));
            }
        }
        Ok(())
    }

    /// Why every drive must hold this tick, if one must (no allocation).
    fn reason_to_hold(
        &self,
        seq: u64,
        time: f64,
        command: Option<&JointCommand>,
        targets: &[i32; 4],
    ) -> Option<Hold> {
        for (joint, j) in self.state.iter().enumerate() {
            if let Some(code) = j.emcy {
                return Some(Hold::Emergency { joint, code });
            }
            if j.statusword & STATUS_FOLLOWING_ERROR != 0 {
                return Some(Hold::FollowingError { joint });
            }
            if DriveState::of_statusword(j.statusword) != Some(DriveState::OperationEnabled) {
                return Some(Hold::LeftEnabled {
                    joint,
                    statusword: j.statusword,
                });
            }
            if seq.saturating_sub(j.tpdo_seq) > u64::from(self.c.max_stale_ticks) + 1 {
                return Some(Hold::NoPosition {
                    joint,
                    periods: seq - j.tpdo_seq,
                });
            }
            if time - j.heartbeat_s > 3.0 * f64::from(self.c.heartbeat_ms) * 1e-3 {
                return Some(Hold::MissedHeartbeats { joint });
            }
        }
        let Some(c) = command else {
            return Some(Hold::StaleCommand);
        };
        if c.hold != 0 {
            return Some(Hold::AskedToHold);
        }
        if let Some(joint) = self.joints.violated_joint(&c.position) {
            return Some(Hold::BeyondRange {
                joint,
                position: c.position[joint],
            });
        }
        if targets
            .iter()
            .zip(&self.state)
            .any(|(t, j)| (*t as i64 - j.position as i64).unsigned_abs() > i32::MAX as u64 / 2)
        {
            return Some(Hold::NotAPosition);
        }
        None
    }

    /// Says `hold` as an event ([`CanopenDrive::EVENTS`]) with its numbers.
    fn say_hold(&self, tick: &mut Tick, hold: Hold) {
        let node = |joint: usize| f64::from(self.c.nodes[joint]);
        match hold {
            Hold::Emergency { joint, code } => {
                tick.event(0, &[joint as f64, node(joint), f64::from(code)])
            }
            Hold::FollowingError { joint } => tick.event(1, &[joint as f64, node(joint)]),
            Hold::LeftEnabled { joint, statusword } => {
                tick.event(2, &[joint as f64, node(joint), f64::from(statusword)])
            }
            Hold::NoPosition { joint, periods } => {
                tick.event(3, &[joint as f64, node(joint), periods as f64])
            }
            Hold::MissedHeartbeats { joint } => tick.event(4, &[joint as f64, node(joint)]),
            Hold::StaleCommand => tick.event(5, &[]),
            Hold::AskedToHold => tick.event(6, &[]),
            Hold::BeyondRange { joint, position } => {
                // Said to the millirad.
                let mrad = |x: f64| (x * 1e3).round() / 1e3;
                tick.event(
                    7,
                    &[
                        joint as f64,
                        mrad(position),
                        mrad(self.joints.min[joint]),
                        mrad(self.joints.max[joint]),
                    ],
                )
            }
            Hold::NotAPosition => tick.event(8, &[]),
        }
    }
}

/// Why every drive holds (said once per kind: a count that grows is not news).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Hold {
    Emergency { joint: usize, code: u16 },
    FollowingError { joint: usize },
    LeftEnabled { joint: usize, statusword: u16 },
    NoPosition { joint: usize, periods: u64 },
    MissedHeartbeats { joint: usize },
    StaleCommand,
    AskedToHold,
    BeyondRange { joint: usize, position: f64 },
    NotAPosition,
}

impl Hold {
    /// The same reason, whatever its numbers that change by themselves (periods, position).
    fn same_as(&self, other: &Hold) -> bool {
        match (self, other) {
            (Hold::NoPosition { joint: a, .. }, Hold::NoPosition { joint: b, .. })
            | (Hold::BeyondRange { joint: a, .. }, Hold::BeyondRange { joint: b, .. }) => a == b,
            _ => self == other,
        }
    }
}

/// [`CanopenDrive::EVENTS`]: the drives follow the command again.
const FOLLOWING_AGAIN: usize = 9;

impl Stage for CanopenDrive {
    type Inputs<'a> = CanopenInputs<'a>;
    type Outputs<'a> = CanopenOutputs<'a>;

    const USES_ROBOT: bool = true;
    /// What `step` says (a [`Hold`] each, then [`FOLLOWING_AGAIN`]).
    const EVENTS: &'static [&'static str] = &[
        "every drive holds: θ{n} (node {}) sent an emergency, error code {x}",
        "every drive holds: θ{n} (node {}) reports a following error",
        "every drive holds: θ{n} (node {}) left operation enabled (statusword {x})",
        "every drive holds: θ{n} (node {}) has sent no position for {} periods",
        "every drive holds: θ{n} (node {}) missed three heartbeats",
        "every drive holds: the joint command is stale",
        "every drive holds: the command asks to hold",
        "every drive holds: the command θ{n} = {} rad is beyond its range {} … {} rad; it is not sent",
        "every drive holds: the command is not a position",
        "following the command again",
    ];

    fn create(text: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let c: CanopenConfig = parse_config(text)?;
        let f = Fields::of(text);
        f.within("bitrate", c.bitrate, 1e4, 1e6, "bit/s")?;
        f.within(
            "heartbeat_ms",
            f64::from(c.heartbeat_ms),
            10.0,
            10_000.0,
            "ms",
        )?;
        f.count("max_stale_ticks", c.max_stale_ticks, 1000, "periods")?;
        f.within("sdo_timeout_s", c.sdo_timeout_s, 0.001, 5.0, "s")?;
        if c.nodes.iter().any(|&n| !(1..=127).contains(&n))
            || (1..4).any(|k| c.nodes[..k].contains(&c.nodes[k]))
        {
            return Err(f.error(
                "nodes",
                format!(
                    "`nodes` = {:?}: four distinct node ids in 1…127, for example (1, 2, 3, 4)",
                    c.nodes
                ),
            ));
        }
        // The bus budget, at the pipeline's rate.
        let rate = context.rate_hz();
        let load = pliant_canopen::bus_load(&periodic_frames(), rate, c.bitrate);
        if load > BUS_BUDGET {
            let fits = BUS_BUDGET / pliant_canopen::bus_load(&periodic_frames(), 1.0, c.bitrate);
            return Err(f.error("bitrate", format!(
                "4 joints at {rate} Hz need {:.0} % of a {} bit/s bus (SYNC, and per joint an RPDO and a TPDO, worst-case bit stuffing), more than the {:.0} % budget that leaves room for emergencies, heartbeats and SDO: run the loop at {:.0} Hz or less (4 joints at 500 Hz fit), or use a faster bus",
                load * 100.0, c.bitrate, BUS_BUDGET * 100.0, fits.floor()
            )));
        }
        let robot = Robot::from_context(context)?;
        let per_rad = core::array::from_fn(|k| robot.drives.counts_per_rad(k));
        let start = match &c.bus {
            BusKind::Simulated {
                scenario: Some(path),
                ..
            } => Scenario::load(path)?.start,
            _ => [0.3, -0.1, -0.1],
        };
        let start_q = robot.joints_at(start)?;
        Ok(CanopenDrive {
            c,
            joints: robot.joints,
            per_rad,
            bus: None,
            state: [Joint::default(); 4],
            hold: None,
            log: None,
            log_clock: (0.0, Instant::now()),
            log_interface: "virtual".into(),
            period_s: 0.001,
            last_position: None,
            start_q,
            frames: 0,
            malformed: 0,
        })
    }

    fn start(&mut self, tick: &Tick) -> Result<(), StageError> {
        if let Some(path) = &self.c.can_log {
            if let Some(dir) = std::path::Path::new(path)
                .parent()
                .filter(|d| !d.as_os_str().is_empty())
            {
                std::fs::create_dir_all(dir).map_err(|e| {
                    format!("cannot create the folder of the CAN log `{path}`: {e}")
                })?;
            }
            let file = std::fs::File::create(path)
                .map_err(|e| format!("cannot create the CAN log `{path}`: {e}"))?;
            self.log = Some(std::io::BufWriter::new(file));
            let epoch = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64());
            self.log_clock = (epoch, Instant::now());
            if let BusKind::SocketCan { interface } = &self.c.bus {
                self.log_interface = interface.clone();
            }
        }
        let fault = match self.c.bus.clone() {
            BusKind::SocketCan { interface } => {
                let socket = SocketCanBus::open(&interface, self.c.bitrate)?;
                self.bus = Some(Box::new(socket));
                None
            }
            BusKind::Simulated { fault, .. } => Some(fault),
        };
        // Simulated CiA 402 drives on a virtual bus in this process.
        if let Some(fault) = fault {
            let drives = (0..4)
                .map(|k| {
                    let mut d = Cia402Drive::new(DriveSpec::for_joint(
                        self.c.nodes[k],
                        tick.dt(),
                        self.per_rad[k],
                        self.joints.max_speed[k],
                        self.start_q[k],
                    ));
                    if let Some((node, at_s)) = fault
                        && node == self.c.nodes[k]
                    {
                        d.fault_after((at_s / tick.dt()).round() as u64);
                    }
                    d
                })
                .collect();
            self.bus = Some(Box::new(VirtualBus::new(drives)));
        }
        self.period_s = tick.dt();
        self.send(0.0, pliant_canopen::nmt(Nmt::PreOperational, 0))?;
        for k in 0..4 {
            self.bring_up(k)?;
        }
        self.send(0.0, pliant_canopen::nmt(Nmt::Start, 0))?;
        for k in 0..4 {
            self.enable(k)?;
            self.state[k].heartbeat_s = 0.0;
        }
        // The first positions: one SYNC before the first tick.
        self.send(0.0, pliant_canopen::sync())?;
        self.drain(0, 0.0);
        eprintln!(
            "canopen_drive: 4 drives (nodes {:?}) enabled in {:?}",
            self.c.nodes, self.c.mode
        );
        Ok(())
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        i: CanopenInputs<'_>,
        mut o: CanopenOutputs<'_>,
    ) -> Result<(), StageError> {
        let (seq, time) = (tick.seq(), tick.time());
        self.drain(seq, time);
        let command = i.command.latest().filter(|_| {
            i.command
                .staleness()
                .is_some_and(|s| s <= self.c.max_stale_ticks)
        });
        let wanted: [i32; 4] = match command {
            Some(c) if c.position.iter().all(|v| v.is_finite()) => {
                core::array::from_fn(|k| (c.position[k] * self.per_rad[k]).round() as i32)
            }
            _ => core::array::from_fn(|k| self.state[k].position),
        };
        let why = self.reason_to_hold(seq, time, command, &wanted);
        let targets = match (why, self.hold) {
            (None, _) => {
                if self.hold.take().is_some() {
                    tick.event(FOLLOWING_AGAIN, &[]);
                }
                wanted
            }
            (Some(why), None) => {
                self.say_hold(tick, why);
                let here = core::array::from_fn(|k| self.state[k].position);
                self.hold = Some((here, why));
                here
            }
            (Some(why), Some((here, said))) => {
                if !why.same_as(&said) {
                    self.say_hold(tick, why);
                    self.hold = Some((here, why));
                }
                here
            }
        };
        self.send(time, pliant_canopen::sync())?;
        for k in 0..4 {
            let f = Frame::new(
                cob::RPDO1 + self.c.nodes[k] as u16,
                &targets[k].to_le_bytes(),
            )
            .expect("4 bytes");
            self.send(time, f)?;
        }
        self.drain(seq, time);
        if self
            .state
            .iter()
            .any(|j| seq.saturating_sub(j.tpdo_seq) > u64::from(self.c.max_stale_ticks))
        {
            return Ok(()); // no fresh positions: the joints go stale, the safety stage holds
        }
        let position: [f64; 4] =
            core::array::from_fn(|k| f64::from(self.state[k].position) / self.per_rad[k]);
        let velocity = match self.last_position {
            Some(p) => core::array::from_fn(|k| (position[k] - p[k]) / tick.dt()),
            None => [0.0; 4],
        };
        self.last_position = Some(position);
        o.joint_state.put(JointState {
            position,
            velocity,
            ..Default::default()
        });
        Ok(())
    }

    fn stop(&mut self, tick: &Tick) -> Result<(), StageError> {
        if self.bus.is_none() {
            return Ok(());
        }
        let mut failures = Vec::new();
        for k in 0..4 {
            for cw in [control::QUICK_STOP, control::DISABLE_VOLTAGE] {
                if let Err(e) = self.write(k, object::CONTROLWORD, 0, u32::from(cw), 2) {
                    failures.push(e);
                }
            }
        }
        let _ = self.send(tick.time(), pliant_canopen::nmt(Nmt::Stop, 0));
        if let Some(mut w) = self.log.take() {
            let _ = w.flush();
        }
        eprintln!(
            "canopen_drive: every drive disabled (quick stop, then disable voltage); {} frames received, {} malformed (ignored)",
            self.frames, self.malformed
        );
        self.bus = None;
        if failures.is_empty() {
            Ok(())
        } else {
            Err(failures.join("; ").into())
        }
    }
}

pliant_sdk::export_stage!(CanopenDrive, "canopen_drive");

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::testing::TestStage;

    fn ctx(rate: f64) -> Context<'static> {
        pliant_arm::thesis_context().at_rate(rate)
    }

    #[test]
    fn a_can_interface_that_is_not_there_fails_the_start_with_how_to_bring_it_up() {
        let e = TestStage::<CanopenDrive>::new_in(
            "(bus: SocketCan(interface: \"pliantcan9\"))",
            ctx(500.0),
        )
        .err()
        .expect("no such interface");
        assert!(
            e.contains("cannot open the CAN interface `pliantcan9`") && e.contains("ip link"),
            "{e}"
        );
    }

    #[test]
    fn on_vcan_the_bring_up_goes_out_as_frames() {
        // Needs the vcan module and `ip link add dev vcan0 type vcan && ip link set up vcan0`.
        if !std::path::Path::new("/sys/class/net/vcan0").exists() {
            eprintln!(
                "skipped: this machine has no vcan0 (no vcan module); the SocketCAN path is checked against a missing interface only"
            );
            return;
        }
        // No drive answers on a bare vcan0: the first SDO times out, naming the joint.
        let e = TestStage::<CanopenDrive>::new_in(
            "(bus: SocketCan(interface: \"vcan0\"), sdo_timeout_s: 0.05)",
            ctx(500.0),
        )
        .err()
        .expect("nobody answers");
        assert!(e.contains("θ1 (node 1) did not answer an SDO"), "{e}");
    }

    #[test]
    fn malformed_frames_of_a_joint_are_counted_and_ignored() {
        let mut d = CanopenDrive::create("()", &ctx(500.0)).unwrap();
        let good = Frame::new(0x181, &[0x27, 0x02, 0x10, 0, 0, 0]).unwrap();
        d.take(5, 0.01, &good);
        assert_eq!((d.state[0].position, d.state[0].tpdo_seq), (16, 5));
        for bad in [
            Frame::new(0x181, &[1, 2, 3]).unwrap(),
            Frame::new(0x701, &[]).unwrap(),
            Frame::new(0x081, &[7]).unwrap(),
        ] {
            d.take(6, 0.02, &bad);
        }
        assert_eq!(d.malformed, 3);
        assert_eq!(
            (d.state[0].position, d.state[0].tpdo_seq, d.state[0].emcy),
            (16, 5, None),
            "nothing taken from them"
        );
        // Frames of other nodes are not this stage's.
        d.take(7, 0.03, &Frame::new(0x189, &[0; 6]).unwrap());
        assert_eq!(d.malformed, 3);
    }

    #[test]
    fn four_joints_at_1_khz_on_1_mbit_are_refused_with_the_load_and_what_fits() {
        let e = TestStage::<CanopenDrive>::create_in("()", ctx(1000.0))
            .err()
            .expect("refused");
        assert!(e.contains("need 90 %") && e.contains("500 Hz fit"), "{e}");
        assert!(TestStage::<CanopenDrive>::create_in("()", ctx(500.0)).is_ok());
        let e = TestStage::<CanopenDrive>::create_in("(nodes: (1, 2, 2, 4))", ctx(500.0))
            .err()
            .unwrap();
        assert!(e.contains("distinct"), "{e}");
    }

    #[test]
    fn the_drives_come_up_follow_the_command_hold_beyond_the_range_and_on_a_fault() {
        let log = std::env::temp_dir().join(format!("pliant-can-{}.log", std::process::id()));
        let cfg = format!(
            "(bus: Simulated(fault: Some((3, 0.22))), can_log: Some({:?}))",
            log.to_string_lossy()
        );
        let mut t = TestStage::<CanopenDrive>::create_in(&cfg, ctx(500.0)).unwrap();
        t.tick = pliant_sdk::Tick::simulated(0, 1.0 / 500.0);
        t.start().unwrap();
        let q0 = t.output::<JointState>("joint_state");
        assert!(q0.is_none(), "nothing published before the first step");
        let mut q = [0.0; 4];
        t.set_input("command", JointCommand::default());
        t.clear_input("command");
        t.step().unwrap();
        q = t
            .output::<JointState>("joint_state")
            .map_or(q, |j| j.position);
        // Follow a command 0.1 rad away on θ1.
        let mut target = q;
        target[0] += 0.1;
        for _ in 0..100 {
            t.set_input(
                "command",
                JointCommand {
                    position: target,
                    ..Default::default()
                },
            );
            t.step().unwrap();
        }
        let now = t.output::<JointState>("joint_state").unwrap().position;
        assert!((now[0] - target[0]).abs() < 2e-3, "{now:?} vs {target:?}");
        // A command beyond θ2's range (115°) is not sent: every drive holds.
        let mut beyond = now;
        beyond[1] = 2.5;
        let mut said = Vec::new();
        for _ in 0..20 {
            t.set_input(
                "command",
                JointCommand {
                    position: beyond,
                    ..Default::default()
                },
            );
            t.step().unwrap();
            said.extend(t.said());
        }
        let held = t.output::<JointState>("joint_state").unwrap().position;
        assert!((held[1] - now[1]).abs() < 1e-3, "{held:?}");
        // Said once, as an event with the joint and its range, not every held tick.
        assert_eq!(
            said[0],
            "every drive holds: the command θ2 = 2.5 rad is beyond its range -0.524 … 2.007 rad; it is not sent"
        );
        assert_eq!(
            said.iter()
                .filter(|s| s.contains("beyond its range"))
                .count(),
            1,
            "{said:?}"
        );
        // θ3's drive faulted at 0.22 s (EMCY): every drive holds; a new command is not followed,
        // and the faulted drive is not re-enabled by itself.
        let mut back = held;
        back[0] -= 0.1;
        for _ in 0..200 {
            t.set_input(
                "command",
                JointCommand {
                    position: back,
                    ..Default::default()
                },
            );
            t.step().unwrap();
            said.extend(t.said());
        }
        assert_eq!(
            said[1..],
            ["every drive holds: θ3 (node 3) sent an emergency, error code 0x2310"],
            "the fault, said once in 200 held ticks"
        );
        let after = t.output::<JointState>("joint_state").unwrap().position;
        assert!(
            (after[0] - held[0]).abs() < 1e-3,
            "followed after a fault: {held:?} → {after:?}"
        );
        drop(t);
        let text = std::fs::read_to_string(&log).unwrap();
        // The bring-up is in the log, as candump lines: mode 8 to node 1, then enable operation.
        assert!(
            text.contains(" virtual 601#2F60600008000000\n"),
            "{}",
            &text[..400.min(text.len())]
        );
        assert!(text.contains(" virtual 601#2B4060000F000000\n"));
        // CiA 301's remapping of node 1's RPDO, byte for byte and in this order: invalidate
        // (COB-ID 0x201 with bit 31), count 0, target position 0x607A:00 (32 bits), count 1,
        // transmission type 1, valid again; the mode read back from 0x6061; CSP's period.
        let sequence = [
            "601#2300140101020080",
            "601#2F00160000000000",
            "601#2300160120007A60",
            "601#2F00160001000000",
            "601#2F00140201000000",
            "601#2300140101020000",
        ];
        let mut from = 0;
        for frame in sequence {
            let at = text[from..]
                .find(frame)
                .unwrap_or_else(|| panic!("{frame} missing or out of order"));
            from += at + frame.len();
        }
        assert!(text.contains("601#4061600000000000"), "0x6061 read back");
        // The test's 500 Hz: 2 × 10⁻³ s (0x60C2:01 = 2, :02 = −3).
        assert!(text.contains("601#2FC2600102000000") && text.contains("601#2FC26002FD000000"));
        assert!(text.contains("083#1023"), "the EMCY of node 3");
        // candump's own format, nothing after the frame, and a clock that never runs back.
        let mut last = 0.0;
        for l in text.lines() {
            let (t, iface, _) =
                pliant_canopen::parse_candump_line(l).unwrap_or_else(|| panic!("{l}"));
            assert!(t >= last && t > 1e9, "{l} after {last}");
            assert_eq!(iface, "virtual");
            last = t;
        }
        std::fs::remove_file(log).ok();
    }
}
