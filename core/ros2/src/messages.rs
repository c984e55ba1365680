//! The messages pliant publishes, as values, each with its CDR encoding (field order and types
//! as [`crate::types::TYPES`] describes them).

use crate::cdr::{CdrError, CdrReader, CdrWriter};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// The time `ns` nanoseconds after the epoch of its clock.
    pub fn from_ns(ns: u64) -> Time {
        Time {
            sec: (ns / 1_000_000_000).min(i32::MAX as u64) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    /// The time of validity.
    pub stamp: Time,
    /// The frame the data is in.
    pub frame_id: String,
}

/// `geometry_msgs/msg/WrenchStamped`: force [N] and torque [N·m] in `header.frame_id`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WrenchStamped {
    /// Stamp and frame.
    pub header: Header,
    /// Force [N].
    pub force: [f64; 3],
    /// Torque [N·m].
    pub torque: [f64; 3],
}

/// `geometry_msgs/msg/PoseStamped`: a position [m] and orientation `[x, y, z, w]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// Position [m].
    pub position: [f64; 3],
    /// Orientation, a unit quaternion `[x, y, z, w]`.
    pub orientation: [f64; 4],
}

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// Translation [m].
    pub translation: [f64; 3],
    /// Rotation `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

/// `sensor_msgs/msg/JointState`: positions [rad], velocities [rad/s], efforts [N·m] by name.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointState {
    /// Stamp (frame empty).
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions [rad].
    pub position: Vec<f64>,
    /// Velocities [rad/s].
    pub velocity: Vec<f64>,
    /// Efforts [N·m] (empty: not measured).
    pub effort: Vec<f64>,
}

/// A message pliant writes: its ROS 2 type and its CDR bytes.
pub trait Ros2Message {
    /// `package/msg/Name`.
    const TYPE_NAME: &'static str;
    /// Writes the fields (after the encapsulation header).
    fn write(&self, w: &mut CdrWriter);
    /// The whole CDR payload, header included.
    fn to_cdr(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.write(&mut w);
        w.finish()
    }
}

fn header(w: &mut CdrWriter, h: &Header) {
    w.i32(h.stamp.sec).u32(h.stamp.nanosec).string(&h.frame_id);
}

fn triple(w: &mut CdrWriter, v: &[f64; 3]) {
    for x in v {
        w.f64(*x);
    }
}

fn quad(w: &mut CdrWriter, v: &[f64; 4]) {
    for x in v {
        w.f64(*x);
    }
}

fn doubles(w: &mut CdrWriter, v: &[f64]) {
    w.len(v.len());
    for x in v {
        w.f64(*x);
    }
}

impl Ros2Message for WrenchStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/WrenchStamped";
    fn write(&self, w: &mut CdrWriter) {
        header(w, &self.header);
        triple(w, &self.force);
        triple(w, &self.torque);
    }
}

impl Ros2Message for PoseStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/PoseStamped";
    fn write(&self, w: &mut CdrWriter) {
        header(w, &self.header);
        triple(w, &self.position);
        quad(w, &self.orientation);
    }
}

impl Ros2Message for TfMessage {
    const TYPE_NAME: &'static str = "tf2_msgs/msg/TFMessage";
    fn write(&self, w: &mut CdrWriter) {
        w.len(self.transforms.len());
        for t in &self.transforms {
            header(w, &t.header);
            w.string(&t.child_frame_id);
            triple(w, &t.translation);
            quad(w, &t.rotation);
        }
    }
}

impl Ros2Message for JointState {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/JointState";
    fn write(&self, w: &mut CdrWriter) {
        header(w, &self.header);
        w.len(self.name.len());
        for n in &self.name {
            w.string(n);
        }
        doubles(w, &self.position);
        doubles(w, &self.velocity);
        doubles(w, &self.effort);
    }
}

impl Header {
    fn read(r: &mut CdrReader<'_>) -> Result<Header, CdrError> {
        let sec = r.i32()?;
        let nanosec = r.u32()?;
        Ok(Header {
            stamp: Time { sec, nanosec },
            frame_id: r.string()?.to_string(),
        })
    }
}

impl PoseStamped {
    /// A `geometry_msgs/msg/PoseStamped` from its CDR bytes (a payload from the network:
    /// bounds-checked, never panicking).
    pub fn from_cdr(payload: &[u8]) -> Result<PoseStamped, CdrError> {
        let mut r = CdrReader::new(payload)?;
        let header = Header::read(&mut r)?;
        let mut position = [0.0; 3];
        for p in &mut position {
            *p = r.f64()?;
        }
        let mut orientation = [0.0; 4];
        for q in &mut orientation {
            *q = r.f64()?;
        }
        Ok(PoseStamped {
            header,
            position,
            orientation,
        })
    }
}

#[cfg(test)]
mod read_tests {
    use super::*;

    #[test]
    fn a_pose_reads_back_as_written() {
        let p = PoseStamped {
            header: Header {
                stamp: Time {
                    sec: 12,
                    nanosec: 34,
                },
                frame_id: "base_link".into(),
            },
            position: [0.3, -0.1, 0.2],
            orientation: [0.0, 0.0, 0.0, 1.0],
        };
        assert_eq!(PoseStamped::from_cdr(&p.to_cdr()), Ok(p.clone()));
        assert!(PoseStamped::from_cdr(&[0, 1, 0, 0, 1]).is_err());
        // Every cut of a good payload, and bytes from anywhere, are refused or read — never
        // a panic (the payload comes from the network).
        let good = p.to_cdr();
        for cut in 0..good.len() {
            assert!(PoseStamped::from_cdr(&good[..cut]).is_err(), "cut at {cut}");
        }
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for n in 0..20_000usize {
            let mut bytes = vec![0u8, 1, 0, 0];
            for _ in 0..(n % 130) {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                bytes.push(x as u8);
            }
            if n % 3 == 0 && bytes.len() > 16 {
                // A plausible string length, so the reader gets past the header often.
                bytes[12..16].copy_from_slice(&((n % 40) as u32).to_le_bytes());
            }
            let _ = PoseStamped::from_cdr(&bytes);
        }
    }
}
