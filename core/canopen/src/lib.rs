//! # pliant-canopen
//!
//! The CANopen pieces a CiA 402 position drive needs (CiA 301 and CiA 402), as plain data:
//! classic CAN frames ([`Frame`]), the COB-IDs of the predefined connection set ([`cob`]),
//! NMT, SYNC, expedited SDO ([`Sdo`]), PDOs, EMCY, heartbeat, the drive's power state machine
//! ([`DriveState`], [`control`]), the bus time a frame takes ([`frame_bits`], [`bus_load`]) and the
//! candump log format ([`candump_line`]). No I/O: the stage, its simulator and the tests share it.

#![warn(missing_docs)]

pub mod sim;
#[cfg(feature = "socketcan")]
pub mod socketcan_bus;

/// A bus a stage talks through: the virtual one of [`sim`] in tests and simulation, SocketCAN
/// on a robot.
pub trait Bus {
    /// Sends a frame.
    fn send(&mut self, frame: &Frame) -> std::io::Result<()>;
    /// The next frame received, if any (never blocks).
    fn recv(&mut self) -> Option<Frame>;
    /// The time now [s] on the clock of whoever drives the bus. A bus of simulated devices
    /// moves their own timers (the heartbeat producer's) by it; a real bus has real devices
    /// with clocks of their own and ignores it.
    fn at(&mut self, _now_s: f64) {}
}

/// A classic CAN frame: an 11-bit identifier and up to 8 data bytes.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Default)]
pub struct Frame {
    /// The 11-bit identifier (COB-ID).
    pub id: u16,
    /// Data length (0…8).
    pub len: u8,
    /// Data (the first `len` bytes count).
    pub data: [u8; 8],
}

impl Frame {
    /// A frame with `data` (at most 8 bytes; more is refused).
    pub fn new(id: u16, data: &[u8]) -> Option<Frame> {
        if data.len() > 8 || id > 0x7FF {
            return None;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Some(Frame {
            id,
            len: data.len() as u8,
            data: d,
        })
    }

    /// Its data bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.data[..(self.len as usize).min(8)]
    }
}

/// COB-IDs of the predefined connection set (CiA 301 §7.3.5).
pub mod cob {
    /// NMT commands (from the master).
    pub const NMT: u16 = 0x000;
    /// SYNC.
    pub const SYNC: u16 = 0x080;
    /// Emergency of node `n`: 0x080 + n.
    pub const EMCY: u16 = 0x080;
    /// TPDO1 of node `n` (drive → master): 0x180 + n.
    pub const TPDO1: u16 = 0x180;
    /// RPDO1 of node `n` (master → drive): 0x200 + n.
    pub const RPDO1: u16 = 0x200;
    /// SDO response of node `n` (server → client): 0x580 + n.
    pub const SDO_TX: u16 = 0x580;
    /// SDO request to node `n` (client → server): 0x600 + n.
    pub const SDO_RX: u16 = 0x600;
    /// Heartbeat of node `n`: 0x700 + n.
    pub const HEARTBEAT: u16 = 0x700;

    /// The function code (base) and node of a COB-ID.
    pub fn split(id: u16) -> (u16, u8) {
        (id & 0x780, (id & 0x7F) as u8)
    }
}

/// NMT command specifiers.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Nmt {
    /// 0x01: start (operational).
    Start = 0x01,
    /// 0x02: stop.
    Stop = 0x02,
    /// 0x80: enter pre-operational.
    PreOperational = 0x80,
    /// 0x81: reset node.
    ResetNode = 0x81,
    /// 0x82: reset communication.
    ResetCommunication = 0x82,
}

/// An NMT command to `node` (0: all nodes).
pub fn nmt(command: Nmt, node: u8) -> Frame {
    Frame::new(cob::NMT, &[command as u8, node]).expect("2 bytes")
}

/// The SYNC frame (no data).
pub fn sync() -> Frame {
    Frame::new(cob::SYNC, &[]).expect("empty")
}

/// Heartbeat states (CiA 301 §7.2.8.3.2.2).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum NmtState {
    /// 0x00: boot-up.
    BootUp,
    /// 0x04: stopped.
    Stopped,
    /// 0x05: operational.
    Operational,
    /// 0x7F: pre-operational.
    PreOperational,
}

impl NmtState {
    /// Its byte in a heartbeat.
    pub fn code(self) -> u8 {
        match self {
            NmtState::BootUp => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }

    /// The state a heartbeat byte names.
    pub fn from_code(b: u8) -> Option<NmtState> {
        [
            NmtState::BootUp,
            NmtState::Stopped,
            NmtState::Operational,
            NmtState::PreOperational,
        ]
        .into_iter()
        .find(|s| s.code() == b)
    }
}

/// The heartbeat of `node` in `state`.
pub fn heartbeat(node: u8, state: NmtState) -> Frame {
    Frame::new(cob::HEARTBEAT + node as u16, &[state.code()]).expect("1 byte")
}

/// An expedited SDO transfer (at most 4 data bytes), CiA 301 §7.2.4.3. In every variant
/// `index` and `sub` name the object; `value` holds its `size` bytes (1…4, little-endian).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
#[allow(missing_docs)] // the fields are named once, above
pub enum Sdo {
    /// Write `value` to `index:sub`.
    Download {
        index: u16,
        sub: u8,
        value: u32,
        size: u8,
    },
    /// The server's confirmation of a download.
    DownloadOk { index: u16, sub: u8 },
    /// Read `index:sub`.
    Upload { index: u16, sub: u8 },
    /// The server's answer to an upload.
    UploadOk {
        index: u16,
        sub: u8,
        value: u32,
        size: u8,
    },
    /// Either side gives up, with a CiA 301 abort code.
    Abort { index: u16, sub: u8, code: u32 },
}

impl Sdo {
    /// Its 8 data bytes.
    pub fn encode(&self) -> [u8; 8] {
        let mut b = [0u8; 8];
        let (cs, index, sub, value) = match *self {
            Sdo::Download {
                index,
                sub,
                value,
                size,
            } => (0x23 | ((4 - size.clamp(1, 4)) << 2), index, sub, value),
            Sdo::DownloadOk { index, sub } => (0x60, index, sub, 0),
            Sdo::Upload { index, sub } => (0x40, index, sub, 0),
            Sdo::UploadOk {
                index,
                sub,
                value,
                size,
            } => (0x43 | ((4 - size.clamp(1, 4)) << 2), index, sub, value),
            Sdo::Abort { index, sub, code } => (0x80, index, sub, code),
        };
        b[0] = cs;
        b[1..3].copy_from_slice(&index.to_le_bytes());
        b[3] = sub;
        b[4..8].copy_from_slice(&value.to_le_bytes());
        b
    }

    /// The transfer an 8-byte SDO frame carries; `None` for other lengths or segmented
    /// transfers (not used by pliant).
    pub fn decode(bytes: &[u8]) -> Option<Sdo> {
        if bytes.len() != 8 {
            return None;
        }
        let index = u16::from_le_bytes([bytes[1], bytes[2]]);
        let sub = bytes[3];
        let value = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]);
        let size = |cs: u8| 4 - ((cs >> 2) & 3);
        let keep = |v: u32, n: u8| {
            if n >= 4 {
                v
            } else {
                v & ((1u32 << (8 * n as u32)) - 1)
            }
        };
        Some(match bytes[0] {
            cs @ (0x23 | 0x27 | 0x2B | 0x2F) => Sdo::Download {
                index,
                sub,
                value: keep(value, size(cs)),
                size: size(cs),
            },
            0x60 => Sdo::DownloadOk { index, sub },
            0x40 => Sdo::Upload { index, sub },
            cs @ (0x43 | 0x47 | 0x4B | 0x4F) => Sdo::UploadOk {
                index,
                sub,
                value: keep(value, size(cs)),
                size: size(cs),
            },
            0x80 => Sdo::Abort {
                index,
                sub,
                code: value,
            },
            _ => return None,
        })
    }
}

/// CiA 402 objects pliant uses.
pub mod object {
    /// Controlword (u16).
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword (u16).
    pub const STATUSWORD: u16 = 0x6041;
    /// Modes of operation (i8).
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    /// Position actual value (i32, increments).
    pub const POSITION_ACTUAL: u16 = 0x6064;
    /// Target position (i32, increments).
    pub const TARGET_POSITION: u16 = 0x607A;
    /// Producer heartbeat time (u16, ms).
    pub const HEARTBEAT_TIME: u16 = 0x1017;
    /// RPDO1 communication parameter (CiA 301 §7.5.2.35): sub 1 COB-ID (bit 31 set: the PDO
    /// is invalid), sub 2 transmission type (1…240: acted on at the next SYNC).
    pub const RPDO1_COMM: u16 = 0x1400;
    /// TPDO1 communication parameter (CiA 301 §7.5.2.37): sub 1 COB-ID (bit 31: invalid), sub 2
    /// transmission type (1: sent on every SYNC).
    pub const TPDO1_COMM: u16 = 0x1800;
    /// The COB-ID bit that marks a PDO invalid (CiA 301: while set, its mapping may change).
    pub const PDO_INVALID: u32 = 0x8000_0000;
    /// Interpolation time period (CiA 402 §7.2.3): sub 1 the value, sub 2 the exponent of 10 s.
    pub const INTERPOLATION_PERIOD: u16 = 0x60C2;
    /// Modes of operation display (i8, CiA 402): the mode the drive is in.
    pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
    /// RPDO1 mapping.
    pub const RPDO1_MAPPING: u16 = 0x1600;
    /// TPDO1 mapping.
    pub const TPDO1_MAPPING: u16 = 0x1A00;
    /// Cyclic synchronous position (mode 8).
    pub const MODE_CSP: i8 = 8;
    /// Profile position (mode 1).
    pub const MODE_PROFILE_POSITION: i8 = 1;
    /// Maxon EPOS (first generation) position mode (mode −1).
    pub const MODE_EPOS_POSITION: i8 = -1;
    /// A PDO mapping entry: index, sub-index and length in bits, as CiA 301 packs it.
    pub fn mapping(index: u16, sub: u8, bits: u8) -> u32 {
        (u32::from(index) << 16) | (u32::from(sub) << 8) | u32::from(bits)
    }
}

/// Controlwords of the CiA 402 power state machine (CiA 402 §8.4.1).
pub mod control {
    /// Shutdown: → ready to switch on.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on: → switched on.
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation: → operation enabled.
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Quick stop: → quick stop active.
    pub const QUICK_STOP: u16 = 0x0002;
    /// Disable voltage: → switch on disabled.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Fault reset (its rising edge): fault → switch on disabled.
    pub const FAULT_RESET: u16 = 0x0080;
}

/// The states of the CiA 402 power state machine, read from the statusword.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum DriveState {
    /// Not ready to switch on.
    NotReadyToSwitchOn,
    /// Switch on disabled.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on.
    SwitchedOn,
    /// Operation enabled: the drive follows its target.
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
}

/// Statusword bit 13 in position modes: following error.
pub const STATUS_FOLLOWING_ERROR: u16 = 1 << 13;

impl DriveState {
    /// The state a statusword says (CiA 402 Table 30); `None` for an undefined pattern.
    pub fn of_statusword(sw: u16) -> Option<DriveState> {
        use DriveState::*;
        Some(match (sw & 0x004F, sw & 0x006F) {
            (0x0000, _) => NotReadyToSwitchOn,
            (0x0040, _) => SwitchOnDisabled,
            (_, 0x0021) => ReadyToSwitchOn,
            (_, 0x0023) => SwitchedOn,
            (_, 0x0027) => OperationEnabled,
            (_, 0x0007) => QuickStopActive,
            (0x000F, _) => FaultReactionActive,
            (0x0008, _) => Fault,
            _ => return None,
        })
    }

    /// The statusword bits a drive in this state shows (bits 0–3, 5, 6).
    pub fn statusword(self) -> u16 {
        use DriveState::*;
        match self {
            NotReadyToSwitchOn => 0x0000,
            SwitchOnDisabled => 0x0040,
            ReadyToSwitchOn => 0x0021,
            SwitchedOn => 0x0023,
            OperationEnabled => 0x0027,
            QuickStopActive => 0x0007,
            FaultReactionActive => 0x000F,
            Fault => 0x0008,
        }
    }
}

/// Bits on the bus for a classic frame with `data_len` bytes, worst-case bit stuffing included
/// (CAN 2.0A: 47 + 8·n bits, plus a stuff bit after every 4 of the 34 + 8·n stuffable bits).
pub fn frame_bits(data_len: u8) -> u32 {
    let n = u32::from(data_len.min(8));
    47 + 8 * n + (34 + 8 * n - 1) / 4
}

/// The fraction of a bus of `bitrate` [bit/s] that frames of the given data lengths, sent once
/// per period at `rate_hz`, occupy.
pub fn bus_load(frames_per_tick: &[u8], rate_hz: f64, bitrate: f64) -> f64 {
    let bits: u32 = frames_per_tick.iter().map(|&n| frame_bits(n)).sum();
    f64::from(bits) * rate_hz / bitrate
}

/// One line of a candump log (`candump -l`): `(SECONDS.MICROS) BUS ID#DATA`.
pub fn candump_line(time_s: f64, bus: &str, f: &Frame) -> String {
    let data: String = f.bytes().iter().map(|b| format!("{b:02X}")).collect();
    format!("({:.6}) {bus} {:03X}#{data}", time_s.max(0.0), f.id)
}

/// A frame from a candump log line; `None` if the line is not one.
pub fn parse_candump_line(line: &str) -> Option<(f64, String, Frame)> {
    let mut parts = line.split_whitespace();
    let time = parts
        .next()?
        .strip_prefix('(')?
        .strip_suffix(')')?
        .parse()
        .ok()?;
    let bus = parts.next()?.to_string();
    let (id, data) = parts.next()?.split_once('#')?;
    let id = u16::from_str_radix(id, 16).ok()?;
    if data.len() % 2 != 0 {
        return None;
    }
    let bytes: Option<Vec<u8>> = (0..data.len())
        .step_by(2)
        .map(|k| u8::from_str_radix(&data[k..k + 2], 16).ok())
        .collect();
    Some((time, bus, Frame::new(id, &bytes?)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sdo_frames_match_cia_301() {
        // Write modes of operation = 8 (CSP) to node 1: 601#2F60600008000000.
        let w = Sdo::Download {
            index: object::MODES_OF_OPERATION,
            sub: 0,
            value: 8,
            size: 1,
        };
        assert_eq!(w.encode(), [0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0]);
        // Write the controlword 0x000F (two bytes): 2B 40 60 00 0F 00 00 00.
        let cw = Sdo::Download {
            index: object::CONTROLWORD,
            sub: 0,
            value: 0x000F,
            size: 2,
        };
        assert_eq!(cw.encode(), [0x2B, 0x40, 0x60, 0x00, 0x0F, 0x00, 0, 0]);
        // A four-byte mapping entry: 23 00 16 01 20 00 7A 60 (0x607A00 20 = target position, 32 bits).
        let map = Sdo::Download {
            index: object::RPDO1_MAPPING,
            sub: 1,
            value: object::mapping(object::TARGET_POSITION, 0, 32),
            size: 4,
        };
        assert_eq!(
            map.encode(),
            [0x23, 0x00, 0x16, 0x01, 0x20, 0x00, 0x7A, 0x60]
        );
        assert_eq!(
            Sdo::DownloadOk {
                index: 0x6060,
                sub: 0
            }
            .encode(),
            [0x60, 0x60, 0x60, 0, 0, 0, 0, 0]
        );
        // Read the statusword; the answer 4B 41 60 00 37 02 00 00 is 0x0237 (operation enabled).
        assert_eq!(
            Sdo::Upload {
                index: object::STATUSWORD,
                sub: 0
            }
            .encode(),
            [0x40, 0x41, 0x60, 0, 0, 0, 0, 0]
        );
        let up = Sdo::decode(&[0x4B, 0x41, 0x60, 0x00, 0x37, 0x02, 0xFF, 0xFF]).unwrap();
        assert_eq!(
            up,
            Sdo::UploadOk {
                index: 0x6041,
                sub: 0,
                value: 0x0237,
                size: 2
            }
        );
        assert_eq!(
            DriveState::of_statusword(0x0237),
            Some(DriveState::OperationEnabled)
        );
        // An abort: object does not exist (0x06020000).
        let a = Sdo::decode(&[0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06]).unwrap();
        assert_eq!(
            a,
            Sdo::Abort {
                index: 0x2000,
                sub: 0,
                code: 0x0602_0000
            }
        );
        for x in [w, cw, map, up, a] {
            assert_eq!(Sdo::decode(&x.encode()), Some(x));
        }
        assert_eq!(Sdo::decode(&[0x2B, 0x40]), None, "short");
        assert_eq!(
            Sdo::decode(&[0x21, 0, 0, 0, 0, 0, 0, 0]),
            None,
            "segmented: not used"
        );
    }

    #[test]
    fn nmt_sync_heartbeat_and_the_state_machine() {
        assert_eq!(nmt(Nmt::Start, 3).bytes(), [0x01, 0x03]);
        assert_eq!((sync().id, sync().len), (0x080, 0));
        assert_eq!(
            heartbeat(5, NmtState::Operational),
            Frame::new(0x705, &[0x05]).unwrap()
        );
        assert_eq!(cob::split(0x185), (cob::TPDO1, 5));
        use DriveState::*;
        for s in [
            NotReadyToSwitchOn,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled,
            QuickStopActive,
            FaultReactionActive,
            Fault,
        ] {
            assert_eq!(DriveState::of_statusword(s.statusword()), Some(s));
            // Bits outside the state pattern (voltage, remote, target reached, …) do not matter.
            assert_eq!(DriveState::of_statusword(s.statusword() | 0x0610), Some(s));
        }
        assert_eq!(DriveState::of_statusword(0x0218), Some(Fault));
    }

    #[test]
    fn four_joints_at_1_khz_do_not_fit_a_1_mbit_bus_and_500_hz_does() {
        assert_eq!(frame_bits(8), 135); // the "≈ 130 µs a frame at 1 Mbit/s"
        assert_eq!(frame_bits(0), 55);
        // SYNC, and per joint an RPDO (target position, 4 bytes) and a TPDO (status + position, 6).
        let per_tick = [0, 4, 6, 4, 6, 4, 6, 4, 6];
        let load = bus_load(&per_tick, 1000.0, 1e6);
        assert!(load > 0.85 && load < 0.95, "{load}");
        assert!(bus_load(&per_tick, 500.0, 1e6) < 0.5);
    }

    #[test]
    fn candump_lines_round_trip_and_garbage_is_refused() {
        let f = Frame::new(0x601, &[0x2B, 0x40, 0x60, 0x00, 0x06, 0x00, 0x00, 0x00]).unwrap();
        let line = candump_line(12.5, "vcan0", &f);
        assert_eq!(line, "(12.500000) vcan0 601#2B40600006000000");
        assert_eq!(parse_candump_line(&line), Some((12.5, "vcan0".into(), f)));
        assert_eq!(
            candump_line(0.0, "virtual", &sync()),
            "(0.000000) virtual 080#"
        );
        for bad in [
            "",
            "(x) can0 601#00",
            "(1.0) can0 601#0",
            "(1.0) can0 801#00",
            "(1.0) can0 601#001122334455667788",
        ] {
            assert_eq!(parse_candump_line(bad), None, "{bad}");
        }
        assert_eq!(Frame::new(0x601, &[0; 9]), None);
    }
}
