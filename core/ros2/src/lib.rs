//! # pliant-ros2: the ROS 2 side of pliant's topics, without linking ROS
//!
//! What a ROS 2 node needs to read pliant's topics over rmw_zenoh, computed here rather than
//! copied: the type description of each message type pliant publishes or reads ([`types`]),
//! its RIHS01 type hash (REP-2011: SHA-256 over the description's JSON in the form rosidl
//! writes it; [`hash`]), and the message's CDR bytes, little-endian, after the encapsulation
//! header `00 01 00 00` ([`cdr`]); the zenoh names rmw_zenoh gives topics, nodes and samples
//! ([`keys`]); pliant's ports as those messages ([`ports`], the one mapping the recorder and the
//! bridge share). Nothing here touches a network.
//!
//! Checked against what nobody here wrote (`tests/ros2.rs`): the `rosbags` package's Jazzy
//! type store computes the same hashes and its CDR deserializer reads the bytes back to the
//! same values.

#![warn(missing_docs)]

pub mod cdr;
pub mod hash;
pub mod keys;
pub mod messages;
pub mod ports;
pub mod types;

pub use hash::{Distro, type_hash};
pub use types::{Field, FieldType, TypeDescription};
