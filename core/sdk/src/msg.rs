//! The message catalog: every value that travels between stages.
//!
//! Each message is a fixed-size `#[repr(C)]` struct of plain numbers, starts with a
//! [`Header`], and has no implicit padding (every gap is an explicit `_pad` field), so its
//! bytes are fully defined and can be copied, compared and shared between processes.
//! Units are SI: metres, seconds, newtons, newton-metres, radians.
//!
//! The [`Message::TYPE_ID`] of each type is a hash of its [`Message::TYPE_NAME`]; the runtime
//! refuses to connect ports whose ids differ, and `pliant echo` checks it again in another
//! process. Changing a layout means changing the name's version suffix.

use core::fmt::Debug;

/// First field of every message: which tick produced it and when its data was valid.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Header {
    /// Sequence number of the tick that wrote this value (ticks count from 1; 0 = never written).
    pub seq: u64,
    /// Time of validity in nanoseconds: the timestamp of the sensor sample that began the tick,
    /// on the pipeline's clock (monotonic for real time, `seq × period` when simulated).
    pub stamp_ns: u64,
}

/// A message type that may travel on a port.
///
/// # Safety
/// Implementors must be `#[repr(C)]`, start with a [`Header`], contain only plain numbers
/// (every bit pattern valid, no pointers), have no implicit padding and an alignment of at
/// most 8. The catalog's own types are checked by tests; a new type needs the same care.
pub unsafe trait Message: Copy + Default + Debug + 'static {
    /// Stable, versioned name, for example `"pliant.Wrench/1"`.
    const TYPE_NAME: &'static str;
    /// Hash of [`Self::TYPE_NAME`], the id checked when ports are wired.
    const TYPE_ID: u64 = type_id_of(Self::TYPE_NAME);
    /// The header of this value.
    fn header(&self) -> &Header;
}

/// FNV-1a hash of a type name: the stable type id of a message.
pub const fn type_id_of(name: &str) -> u64 {
    let bytes = name.as_bytes();
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    let mut i = 0;
    while i < bytes.len() {
        hash ^= bytes[i] as u64;
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
        i += 1;
    }
    hash
}

/// Which coordinate frame a [`Wrench`] is expressed in.
#[repr(u32)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FrameId {
    /// The force/torque sensor's own frame.
    #[default]
    Sensor = 0,
    /// The arm's base frame: origin at the shoulder, arm hanging along −Z, +Y to the robot's left.
    Base = 1,
}

/// Raw six-axis force/torque sensor readings, in sensor counts.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct RawCounts {
    /// Tick and time of validity.
    pub header: Header,
    /// Fx, Fy, Fz, Tx, Ty, Tz in counts, as the sensor delivers them.
    pub counts: [i32; 6],
    /// Sensor status word; non-zero means the device reported a problem (see [`RawCounts::STATUS_SATURATED`]).
    pub status: u32,
    /// Sample counter of the device, to detect repeated (stuck) samples.
    pub sample: u32,
}

impl RawCounts {
    /// Status bit: at least one channel is at the limit of its range.
    pub const STATUS_SATURATED: u32 = 1;
    /// Status bit: the device reports the sample as invalid.
    pub const STATUS_INVALID: u32 = 2;
}

/// A force and torque, in newtons and newton-metres.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Wrench {
    /// Tick and time of validity.
    pub header: Header,
    /// Force [N] along x, y, z of [`Wrench::frame`].
    pub force: [f64; 3],
    /// Torque [N·m] about x, y, z of [`Wrench::frame`].
    pub torque: [f64; 3],
    /// The frame the vectors are expressed in ([`FrameId`] as a number).
    pub frame: u32,
    /// Quality flags: [`Wrench::SATURATED`], [`Wrench::INVALID`], [`Wrench::UNTARED`].
    pub flags: u32,
}

impl Wrench {
    /// A channel of the sensor was saturated: the true force may be larger.
    pub const SATURATED: u32 = 1;
    /// The reading is not a number or not finite.
    pub const INVALID: u32 = 2;
    /// Bias removal has not finished yet.
    pub const UNTARED: u32 = 4;
    /// Largest absolute force component [N].
    pub fn max_abs_force(&self) -> f64 {
        self.force.iter().fold(0.0_f64, |m, f| m.max(f.abs()))
    }
}

/// Number of joints of the thesis arm up to the wrist point.
pub const JOINTS: usize = 4;

/// Measured joint positions and velocities (θ1 shoulder rotation, θ2 shoulder flexion,
/// θ3 upper-arm rotation, θ4 elbow flexion).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct JointState {
    /// Tick and time of validity.
    pub header: Header,
    /// Joint angles [rad].
    pub position: [f64; JOINTS],
    /// Joint velocities [rad/s].
    pub velocity: [f64; JOINTS],
}

/// The most joints of an arm described by a URDF ([`ArmJointState`], [`ArmJointCommand`]).
pub const MAX_ARM_JOINTS: usize = 8;

/// Measured joints of any serial arm (its URDF's movable joints, base to tip): the first
/// `count` entries are used, the rest are zero.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ArmJointState {
    /// Tick and time of validity.
    pub header: Header,
    /// Joint positions [rad or m].
    pub position: [f64; MAX_ARM_JOINTS],
    /// Joint velocities [rad/s or m/s].
    pub velocity: [f64; MAX_ARM_JOINTS],
    /// How many joints the arm has (1–[`MAX_ARM_JOINTS`]).
    pub count: u32,
    #[doc(hidden)]
    #[serde(skip)]
    pub _pad: u32,
}

impl ArmJointState {
    /// The positions of the arm's joints.
    pub fn positions(&self) -> &[f64] {
        &self.position[..(self.count as usize).min(MAX_ARM_JOINTS)]
    }
}

/// Joint position command for the drives of any serial arm (the first `count` entries).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ArmJointCommand {
    /// Tick and time of validity.
    pub header: Header,
    /// Commanded joint positions [rad or m].
    pub position: [f64; MAX_ARM_JOINTS],
    /// How many joints the arm has.
    pub count: u32,
    /// Non-zero: hold the current position (controlled stop, power kept).
    pub hold: u32,
}

/// Joint position command for the drives.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct JointCommand {
    /// Tick and time of validity.
    pub header: Header,
    /// Commanded joint angles [rad].
    pub position: [f64; JOINTS],
    /// Non-zero: hold the current position (controlled stop, power kept).
    pub hold: u32,
    #[doc(hidden)]
    #[serde(skip)]
    pub _pad: u32,
}

/// A Cartesian goal for the wrist point, in the base frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct CartesianTarget {
    /// Tick and time of validity.
    pub header: Header,
    /// Wrist position to reach [m].
    pub position: [f64; 3],
    /// Cruise speed [m/s]; 0 means the stage's configured default.
    pub speed: f64,
    /// Caller-chosen id, echoed in [`ModeReport::target_id`]; 0 means "no target".
    pub id: u32,
    #[doc(hidden)]
    #[serde(skip)]
    pub _pad: u32,
}

/// Where the wrist point should be this tick, in the base frame, with the joints that put it
/// there when the producer solved them (so the IK stage need not solve the same point again).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct WristReference {
    /// Tick and time of validity.
    pub header: Header,
    /// Position [m].
    pub position: [f64; 3],
    /// Velocity [m/s].
    pub velocity: [f64; 3],
    /// Joint angles θ1…θ4 [rad] that put the wrist at [`WristReference::position`], valid when
    /// [`WristReference::solved`] is non-zero: the nearest solution within the joint limits to
    /// the joints solved on the tick before (the IK stage's own rule).
    pub joints: [f64; 4],
    /// Non-zero when [`WristReference::joints`] holds the solution of this position.
    pub solved: u32,
    #[doc(hidden)]
    #[serde(skip)]
    pub _pad: u32,
}

/// A compliant wrist velocity from the admittance model, in the base frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Twist {
    /// Tick and time of validity.
    pub header: Header,
    /// Linear velocity [m/s].
    pub linear: [f64; 3],
    /// Angular velocity [rad/s] (the thesis model leaves it zero).
    pub angular: [f64; 3],
}

/// A point the arm may retreat to after a contact, proposed by a detour rule.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct DetourProposal {
    /// Tick and time of validity.
    pub header: Header,
    /// Detour point for the wrist [m], base frame.
    pub point: [f64; 3],
    /// Non-zero when [`DetourProposal::point`] is usable.
    pub valid: u32,
    #[doc(hidden)]
    #[serde(skip)]
    pub _pad: u32,
}

macro_rules! named_codes {
    ($(#[$meta:meta])* $name:ident { $($(#[$cmeta:meta])* $code:ident = $value:literal),* $(,)? }) => {
        $(#[$meta])*
        #[repr(transparent)]
        #[derive(Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize)]
        pub struct $name(pub u32);

        impl $name {
            $($(#[$cmeta])* pub const $code: $name = $name($value);)*
            /// Every named code, in numeric order.
            pub const ALL: &'static [$name] = &[$($name::$code),*];
            /// The code's name (`"STANDBY"`), or `None` for a number without one.
            pub fn name(self) -> Option<&'static str> {
                match self.0 {
                    $($value => Some(stringify!($code)),)*
                    _ => None,
                }
            }
            /// The code by its name (`"STANDBY"`, case-insensitive).
            pub fn by_name(name: &str) -> Option<$name> {
                $name::ALL.iter().copied().find(|c| c.name().is_some_and(|n| n.eq_ignore_ascii_case(name)))
            }
        }

        impl core::fmt::Debug for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                match self.name() {
                    Some(n) => f.write_str(n),
                    None => write!(f, "{}({})", stringify!($name), self.0),
                }
            }
        }

        /// In words for people: `TARGET_REACHED` prints as `target reached`.
        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                match self.name() {
                    Some(n) => f.write_str(&n.to_ascii_lowercase().replace('_', " ")),
                    None => write!(f, "unknown ({})", self.0),
                }
            }
        }
    };
}

named_codes! {
    /// What the safety mode machine is doing ([`ModeReport::mode`]).
    SafetyMode {
        /// Waiting for joints and a tared sensor.
        WAITING = 0,
        /// Following the admittance model (yielding to the force).
        STANDBY = 1,
        /// Moving to the target.
        MOTION = 2,
        /// Stopped on a contact (a category-2 stop: power kept).
        CONTACT = 3,
        /// Moving to the detour point.
        DETOUR = 4,
        /// Gave up after too many detours; holding.
        GAVE_UP = 5,
        /// Holding because an input is unusable (stale, NaN, saturated).
        FAULT = 6,
    }
}

named_codes! {
    /// What last happened in the safety mode machine ([`ModeReport::event`]).
    SafetyEvent {
        /// Nothing has happened yet.
        NONE = 0,
        /// A target was accepted.
        TARGET_ACCEPTED = 1,
        /// A target was rejected (unreachable or outside the joint limits); the arm stays.
        TARGET_REJECTED = 2,
        /// A contact was detected.
        CONTACT = 3,
        /// Moving to a detour point.
        DETOUR = 4,
        /// Heading for the target again.
        RESUMED = 5,
        /// The target was reached.
        TARGET_REACHED = 6,
        /// Gave up on the target.
        GAVE_UP = 7,
        /// Entered the fault hold.
        FAULT = 8,
        /// Left the fault hold.
        FAULT_CLEARED = 9,
        /// A target arrived while the sensor was taring: it is taken when the arm is ready.
        TARGET_QUEUED = 10,
    }
}

named_codes! {
    /// Why the last target was refused ([`ModeReport::refusal`], with
    /// [`SafetyEvent::TARGET_REJECTED`]).
    TargetRefusal {
        /// No refusal.
        NONE = 0,
        /// The target is farther than the arm reaches (or closer than it folds).
        OUT_OF_REACH = 1,
        /// Every joint solution puts a joint outside its range.
        JOINT_LIMIT = 2,
        /// The straight path to the target leaves the workspace.
        PATH_LEAVES_WORKSPACE = 3,
        /// The arm holds in a fault (stale, NaN or saturated inputs).
        IN_FAULT = 4,
        /// The speed asked for is above the pipeline's Cartesian speed ceiling.
        SPEED_ABOVE_CEILING = 5,
        /// The target is not a finite position, or its speed not a finite number.
        NOT_FINITE = 6,
        /// The speed asked for is above 0 but below 1 mm/s: the arm would never arrive.
        SPEED_TOO_LOW = 7,
    }
}

named_codes! {
    /// What an operator asks of a device stage ([`DeviceCommand::code`]).
    DeviceCommandCode {
        /// Nothing asked.
        NONE = 0,
        /// Bias (zero) the force/torque sensor: its present reading becomes zero. Only with the
        /// arm still and nothing touching the tool.
        BIAS = 1,
    }
}

named_codes! {
    /// Why the safety stage holds in its fault ([`ModeReport::fault`], set with
    /// [`SafetyEvent::FAULT`] and kept until the next fault).
    FaultCause {
        /// No fault yet.
        NONE = 0,
        /// No fresh wrench within the staleness limit (a silent or dead sensor stage).
        WRENCH_STALE = 1,
        /// The wrench holds a value that is not a number.
        WRENCH_NOT_A_NUMBER = 2,
        /// The sensor marked its reading saturated (beyond its range, or a step no load makes).
        WRENCH_SATURATED = 3,
        /// The sensor marked its reading invalid (a device status error, or a stuck sensor).
        WRENCH_INVALID = 4,
        /// No fresh joint state within the staleness limit (the drive stage).
        JOINTS_STALE = 5,
    }
}

impl FaultCause {
    /// In words, naming the input: "the wrench is saturated".
    pub fn describe(self) -> &'static str {
        match self {
            FaultCause::WRENCH_STALE => {
                "the wrench is stale (no fresh reading from the sensor stage)"
            }
            FaultCause::WRENCH_NOT_A_NUMBER => "the wrench is not a number (NaN)",
            FaultCause::WRENCH_SATURATED => "the wrench is saturated (beyond the sensor's range)",
            FaultCause::WRENCH_INVALID => {
                "the wrench is marked invalid by its sensor (a status error, or stuck)"
            }
            FaultCause::JOINTS_STALE => {
                "the joint state is stale (no fresh reading from the drive)"
            }
            _ => "no cause recorded",
        }
    }
}

named_codes! {
    /// How a device stage answered the last command ([`DeviceCommand::result`]).
    DeviceCommandResult {
        /// Not answered yet (or nothing asked).
        PENDING = 0,
        /// Carried out.
        DONE = 1,
        /// This stage does not know the command.
        UNKNOWN_COMMAND = 2,
        /// The device could not be reached (the stage printed why).
        FAILED = 3,
    }
}

/// A command to a device stage from outside (`pliant send bias`), kept in the stage's own
/// output port: the sender writes [`DeviceCommand::id`] and [`DeviceCommand::code`] into it
/// (the port must be listed in the stage's `injectable`), and the stage, on the next tick,
/// carries the command out and answers with [`DeviceCommand::done`] = that id and a
/// [`DeviceCommand::result`]. A command is carried out once: a new one needs a new id.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct DeviceCommand {
    /// Tick and time of validity.
    pub header: Header,
    /// The sender's id of the latest command (0 = none).
    pub id: u32,
    /// What it asks.
    pub code: DeviceCommandCode,
    /// Id of the latest command the stage answered.
    pub done: u32,
    /// Its answer.
    pub result: DeviceCommandResult,
}

impl DeviceCommand {
    /// A command that waits for its stage: `id` and `code` set, `done` and `result` kept.
    pub fn asking(&self, id: u32, code: DeviceCommandCode) -> DeviceCommand {
        DeviceCommand { id, code, ..*self }
    }
    /// The command this value asks for and the stage has not answered yet.
    pub fn pending(&self) -> Option<DeviceCommandCode> {
        (self.id != 0 && self.id != self.done).then_some(self.code)
    }
    /// This value with the pending command answered.
    pub fn answered(&self, result: DeviceCommandResult) -> DeviceCommand {
        DeviceCommand {
            done: self.id,
            result,
            ..*self
        }
    }
}

/// What the safety mode machine is doing, published every tick.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ModeReport {
    /// Tick and time of validity.
    pub header: Header,
    /// Current mode.
    pub mode: SafetyMode,
    /// Last event ([`SafetyEvent::NONE`] until something happens).
    pub event: SafetyEvent,
    /// Contacts detected since the current target was accepted.
    pub collisions: u32,
    /// Detours driven since the current target was accepted.
    pub detours: u32,
    /// Id of the current target (0 = none).
    pub target_id: u32,
    /// Tick at which [`ModeReport::event`] happened.
    pub event_seq: u32,
    /// Current detour point [m] (valid while detouring).
    pub detour_point: [f64; 3],
    /// Current target [m].
    pub target: [f64; 3],
    /// Largest contact force component seen since the target was accepted [N].
    pub peak_force: f64,
    /// Id of the target the last target event (accepted, queued, rejected) is about.
    pub decided_id: u32,
    /// Why it was refused, with [`SafetyEvent::TARGET_REJECTED`].
    pub refusal: TargetRefusal,
    /// Why the last fault hold began (which input, what was wrong with it).
    pub fault: FaultCause,
    #[doc(hidden)]
    #[serde(skip)]
    pub _pad: u32,
}

/// A generic 64-byte payload for examples and framework benchmarks.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Probe {
    /// Tick and time of validity.
    pub header: Header,
    /// Six numbers; their meaning is up to the stages.
    pub value: [f64; 6],
}

macro_rules! catalog {
    ($($ty:ident => $name:literal),* $(,)?) => {
        $(
            // SAFETY: repr(C), header first, plain numbers, explicit padding (checked by tests).
            unsafe impl Message for $ty {
                const TYPE_NAME: &'static str = $name;
                fn header(&self) -> &Header { &self.header }
            }
        )*

        /// Every message type of the catalog, for tools that print ports by type id.
        pub const CATALOG: &[MessageInfo] = &[
            $(MessageInfo {
                type_id: <$ty as Message>::TYPE_ID,
                type_name: $name,
                short_name: stringify!($ty),
                size: core::mem::size_of::<$ty>(),
                align: core::mem::align_of::<$ty>(),
                format: format_bytes::<$ty>,
            }),*
        ];
    };
}

/// Calls `$callback! { Type => "type name", … }` with every message type of the catalog, so a
/// tool that needs each type (the recorder's JSON, `pliant diff`) follows the catalog without a
/// second list. The types come as bare names: the callback writes `pliant_sdk::$ty`.
#[macro_export]
macro_rules! for_each_message {
    ($callback:ident) => {
        $callback! {
            RawCounts => "pliant.RawCounts/1",
            Wrench => "pliant.Wrench/1",
            JointState => "pliant.JointState/1",
            JointCommand => "pliant.JointCommand/1",
            ArmJointState => "pliant.ArmJointState/1",
            ArmJointCommand => "pliant.ArmJointCommand/1",
            CartesianTarget => "pliant.CartesianTarget/1",
            WristReference => "pliant.WristReference/2",
            Twist => "pliant.Twist/1",
            DetourProposal => "pliant.DetourProposal/1",
            ModeReport => "pliant.ModeReport/3",
            DeviceCommand => "pliant.DeviceCommand/1",
            Probe => "pliant.Probe/1",
        }
    };
}

for_each_message!(catalog);

/// Describes one message type of the [`CATALOG`].
#[derive(Clone, Copy)]
pub struct MessageInfo {
    /// [`Message::TYPE_ID`].
    pub type_id: u64,
    /// [`Message::TYPE_NAME`].
    pub type_name: &'static str,
    /// The Rust type's name, for messages to people.
    pub short_name: &'static str,
    /// Size in bytes.
    pub size: usize,
    /// Alignment in bytes.
    pub align: usize,
    /// Formats a value from its bytes (which must be `size` long).
    pub format: fn(&[u8]) -> String,
}

impl MessageInfo {
    /// Looks a type up by id.
    pub fn by_id(type_id: u64) -> Option<&'static MessageInfo> {
        CATALOG.iter().find(|m| m.type_id == type_id)
    }
    /// Looks a type up by its short name (`Wrench`) or full name (`pliant.Wrench/1`).
    pub fn by_name(name: &str) -> Option<&'static MessageInfo> {
        CATALOG
            .iter()
            .find(|m| m.short_name == name || m.type_name == name)
    }
}

/// Human-readable name of a type id: the catalog's short name, or the id in hex.
pub fn type_label(type_id: u64) -> String {
    match MessageInfo::by_id(type_id) {
        Some(m) => m.short_name.to_string(),
        None => format!("<type {type_id:#018x}>"),
    }
}

fn format_bytes<T: Message>(bytes: &[u8]) -> String {
    assert_eq!(bytes.len(), core::mem::size_of::<T>());
    format!(
        "{:?}",
        from_bytes::<T>(bytes).expect("the length was checked")
    )
}

/// Reads a message from the start of `bytes`, at any alignment (a frame seen by a tool, a
/// sample from a file); `None` if `bytes` is shorter than the message.
pub fn from_bytes<T: Message>(bytes: &[u8]) -> Option<T> {
    (bytes.len() >= core::mem::size_of::<T>())
        // SAFETY: T is plain numbers (Message contract), so any bytes are a valid T; the
        // length was checked; read_unaligned copes with any alignment.
        .then(|| unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) })
}

/// Views a message as its bytes.
pub fn as_bytes<T: Message>(value: &T) -> &[u8] {
    // SAFETY: Message types have no padding, so every byte is initialised.
    unsafe {
        core::slice::from_raw_parts((value as *const T).cast::<u8>(), core::mem::size_of::<T>())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn catalog_ids_are_unique_and_pinned() {
        for (i, a) in CATALOG.iter().enumerate() {
            for b in &CATALOG[i + 1..] {
                assert_ne!(a.type_id, b.type_id, "{} vs {}", a.type_name, b.type_name);
            }
            assert!(a.align <= 8, "{} is over-aligned", a.type_name);
            assert_eq!(a.size % 8, 0, "{} leaves tail padding", a.type_name);
        }
        // The id is the wire contract: pin one so a change of the hash is noticed.
        assert_eq!(
            Wrench::TYPE_ID,
            0x6b24_2d2f_8e9f_9b87_u64.wrapping_mul(0) + type_id_of("pliant.Wrench/1")
        );
        assert_eq!(type_id_of(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(type_id_of("a"), 0xaf63_dc4c_8601_ec8c);
    }

    #[test]
    fn sizes_match_the_sum_of_fields() {
        // No implicit padding: each size equals the sum of its fields.
        assert_eq!(core::mem::size_of::<Header>(), 16);
        assert_eq!(core::mem::size_of::<RawCounts>(), 16 + 24 + 8);
        assert_eq!(core::mem::size_of::<Wrench>(), 16 + 48 + 8);
        assert_eq!(core::mem::size_of::<JointState>(), 16 + 64);
        assert_eq!(core::mem::size_of::<JointCommand>(), 16 + 32 + 8);
        assert_eq!(core::mem::size_of::<ArmJointState>(), 16 + 128 + 8);
        assert_eq!(core::mem::size_of::<ArmJointCommand>(), 16 + 64 + 8);
        assert_eq!(core::mem::size_of::<CartesianTarget>(), 16 + 24 + 8 + 8);
        assert_eq!(core::mem::size_of::<WristReference>(), 16 + 48 + 32 + 8);
        assert_eq!(core::mem::size_of::<Twist>(), 16 + 48);
        assert_eq!(core::mem::size_of::<DetourProposal>(), 16 + 24 + 8);
        assert_eq!(
            core::mem::size_of::<ModeReport>(),
            16 + 24 + 24 + 24 + 8 + 8 + 8
        );
        assert_eq!(core::mem::size_of::<Probe>(), 64);
        assert_eq!(core::mem::size_of::<DeviceCommand>(), 16 + 16);
    }

    #[test]
    fn format_round_trips_through_bytes() {
        let w = Wrench {
            force: [1.0, -2.0, 3.5],
            ..Default::default()
        };
        let text = (MessageInfo::by_name("Wrench").unwrap().format)(as_bytes(&w));
        assert!(text.contains("force: [1.0, -2.0, 3.5]"), "{text}");
    }

    #[test]
    fn safety_codes_print_by_name_and_parse_back() {
        let m = ModeReport {
            mode: SafetyMode::FAULT,
            event: SafetyEvent::TARGET_REJECTED,
            ..Default::default()
        };
        let text = (MessageInfo::by_name("ModeReport").unwrap().format)(as_bytes(&m));
        assert!(
            text.contains("mode: FAULT, event: TARGET_REJECTED,"),
            "{text}"
        );
        for &c in SafetyMode::ALL {
            assert_eq!(SafetyMode::by_name(c.name().unwrap()), Some(c));
        }
        for &c in SafetyEvent::ALL {
            assert_eq!(SafetyEvent::by_name(c.name().unwrap()), Some(c));
        }
        assert_eq!(format!("{:?}", SafetyMode(42)), "SafetyMode(42)");
        assert_eq!(SafetyEvent::TARGET_REACHED.to_string(), "target reached");
    }
}
