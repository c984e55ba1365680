//! # pliant-rdt
//!
//! The Raw Data Transfer (RDT) protocol of ATI's Net F/T and Axia sensors over UDP (ATI Net F/T
//! manual, "RDT"; default port 49152). Every number is big-endian.
//!
//! A request is 8 bytes: `u16 0x1234, u16 command, u32 sample_count` (0: endless). A record is
//! 36 bytes: `u32 rdt_sequence, u32 ft_sequence, u32 status, i32 Fx, Fy, Fz, Tx, Ty, Tz`, in
//! counts; force = counts / counts-per-force, torque = counts / counts-per-torque (the sensor's
//! calibration gives both; 1 000 000 is common but not universal).
//!
//! Shared by the `netft_sensor` stage and `pliant-netft-sim`, the device simulator.

#![warn(missing_docs)]

/// The UDP port a Net F/T listens on for RDT requests.
pub const PORT: u16 = 49152;
/// The first two bytes of every request.
pub const HEADER: u16 = 0x1234;
/// Length of a request [bytes].
pub const REQUEST_LEN: usize = 8;
/// Length of a record [bytes].
pub const RECORD_LEN: usize = 36;

/// An RDT command.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    /// 0x0000: stop streaming.
    Stop,
    /// 0x0002: start high-speed real-time streaming.
    StartRealTime,
    /// 0x0003: start high-speed buffered streaming.
    StartBuffered,
    /// 0x0042: set the software bias (the current reading becomes zero).
    SetBias,
}

impl Command {
    /// Its number on the wire.
    pub fn code(self) -> u16 {
        match self {
            Command::Stop => 0x0000,
            Command::StartRealTime => 0x0002,
            Command::StartBuffered => 0x0003,
            Command::SetBias => 0x0042,
        }
    }

    /// The command of number `code`, if RDT has one pliant uses.
    pub fn from_code(code: u16) -> Option<Command> {
        [
            Command::Stop,
            Command::StartRealTime,
            Command::StartBuffered,
            Command::SetBias,
        ]
        .into_iter()
        .find(|c| c.code() == code)
    }
}

/// A request to the sensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Request {
    /// What to do.
    pub command: Command,
    /// How many records to send (0: until told to stop).
    pub sample_count: u32,
}

impl Request {
    /// Its 8 bytes on the wire.
    pub fn encode(&self) -> [u8; REQUEST_LEN] {
        let mut b = [0u8; REQUEST_LEN];
        b[0..2].copy_from_slice(&HEADER.to_be_bytes());
        b[2..4].copy_from_slice(&self.command.code().to_be_bytes());
        b[4..8].copy_from_slice(&self.sample_count.to_be_bytes());
        b
    }

    /// A request from a datagram; `None` for anything else (wrong length, header or command).
    pub fn decode(bytes: &[u8]) -> Option<Request> {
        if bytes.len() != REQUEST_LEN || u16::from_be_bytes([bytes[0], bytes[1]]) != HEADER {
            return None;
        }
        Some(Request {
            command: Command::from_code(u16::from_be_bytes([bytes[2], bytes[3]]))?,
            sample_count: u32::from_be_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]),
        })
    }
}

/// One RDT record.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Record {
    /// Counts RDT records sent since streaming started.
    pub rdt_sequence: u32,
    /// Counts the sensor's internal samples.
    pub ft_sequence: u32,
    /// The sensor's status word; non-zero is an error (see the manual's status codes).
    pub status: u32,
    /// Fx, Fy, Fz, Tx, Ty, Tz [counts].
    pub counts: [i32; 6],
}

impl Record {
    /// Its 36 bytes on the wire.
    pub fn encode(&self) -> [u8; RECORD_LEN] {
        let mut b = [0u8; RECORD_LEN];
        b[0..4].copy_from_slice(&self.rdt_sequence.to_be_bytes());
        b[4..8].copy_from_slice(&self.ft_sequence.to_be_bytes());
        b[8..12].copy_from_slice(&self.status.to_be_bytes());
        for (k, c) in self.counts.iter().enumerate() {
            b[12 + 4 * k..16 + 4 * k].copy_from_slice(&c.to_be_bytes());
        }
        b
    }

    /// A record from a datagram; `None` unless it is exactly 36 bytes.
    pub fn decode(bytes: &[u8]) -> Option<Record> {
        if bytes.len() != RECORD_LEN {
            return None;
        }
        let u = |k: usize| u32::from_be_bytes([bytes[k], bytes[k + 1], bytes[k + 2], bytes[k + 3]]);
        Some(Record {
            rdt_sequence: u(0),
            ft_sequence: u(4),
            status: u(8),
            counts: core::array::from_fn(|k| u(12 + 4 * k) as i32),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_start_request_is_the_manuals_eight_bytes() {
        // The manual's example: start real-time streaming, endless.
        let r = Request {
            command: Command::StartRealTime,
            sample_count: 0,
        };
        assert_eq!(r.encode(), [0x12, 0x34, 0x00, 0x02, 0x00, 0x00, 0x00, 0x00]);
        assert_eq!(Request::decode(&r.encode()), Some(r));
        let bias = Request {
            command: Command::SetBias,
            sample_count: 0,
        };
        assert_eq!(bias.encode()[2..4], [0x00, 0x42]);
        let stop = Request {
            command: Command::Stop,
            sample_count: 0,
        };
        assert_eq!(stop.encode(), [0x12, 0x34, 0, 0, 0, 0, 0, 0]);
        assert_eq!(
            Request {
                command: Command::StartBuffered,
                sample_count: 10
            }
            .encode()[2..8],
            [0, 3, 0, 0, 0, 10]
        );
    }

    #[test]
    fn a_record_decodes_big_endian_counts_and_refuses_other_lengths() {
        let mut b = [0u8; RECORD_LEN];
        b[0..4].copy_from_slice(&[0, 0, 0, 7]); // rdt_sequence 7
        b[4..8].copy_from_slice(&[0, 0, 1, 0]); // ft_sequence 256
        b[8..12].copy_from_slice(&[0x80, 0, 0, 0]); // status: top bit set
        b[12..16].copy_from_slice(&(-1_000_000i32).to_be_bytes()); // Fx = −1 N at 1e6 counts/N
        b[32..36].copy_from_slice(&[0x00, 0x0F, 0x42, 0x40]); // Tz = 1 000 000
        let r = Record::decode(&b).unwrap();
        assert_eq!(
            (r.rdt_sequence, r.ft_sequence, r.status),
            (7, 256, 0x8000_0000)
        );
        assert_eq!(r.counts, [-1_000_000, 0, 0, 0, 0, 1_000_000]);
        assert_eq!(r.encode(), b);
        for bad in [&b[..35], &[0u8; 37][..], &[][..]] {
            assert_eq!(Record::decode(bad), None);
        }
        assert_eq!(
            Request::decode(&[0x12, 0x35, 0, 2, 0, 0, 0, 0]),
            None,
            "wrong header"
        );
        assert_eq!(
            Request::decode(&[0x12, 0x34, 0, 9, 0, 0, 0, 0]),
            None,
            "unknown command"
        );
    }
}
