//! The names rmw_zenoh gives topics and nodes in zenoh (its design document, Jazzy and later):
//! a topic's data key expression, the liveliness tokens that make a node and its publishers
//! show in `ros2 node list` / `ros2 topic list`, and the attachment every sample carries.

use crate::hash::{Distro, type_hash};

/// `/` inside one field of a key or token is written `%`.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The DDS-style type name rmw_zenoh keys carry: `geometry_msgs/msg/WrenchStamped` →
/// `geometry_msgs::msg::dds_::WrenchStamped_`.
pub fn dds_type_name(type_name: &str) -> Option<String> {
    let mut parts = type_name.split('/');
    let (Some(pkg), Some(kind), Some(name), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return None;
    };
    Some(format!("{pkg}::{kind}::dds_::{name}_"))
}

/// The data key expression of `topic` (absolute, `/pliant/wrench`) of `type_name` in domain
/// `domain`: `<domain>/<topic without its leading slash>/<dds type>/<type hash>`.
pub fn topic_key(domain: u32, topic: &str, type_name: &str, distro: Distro) -> Option<String> {
    Some(format!(
        "{domain}/{}/{}/{}",
        topic.trim_start_matches('/'),
        dds_type_name(type_name)?,
        type_hash(type_name, distro)?
    ))
}

/// Who a liveliness token speaks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entity<'a> {
    /// The zenoh session's id (hex).
    pub zid: &'a str,
    /// The node's id within the session.
    pub node_id: u32,
    /// The entity's id within the session.
    pub entity_id: u32,
    /// The ROS enclave (`/` for none).
    pub enclave: &'a str,
    /// The node's namespace (`/pliant`).
    pub namespace: &'a str,
    /// The node's name.
    pub node: &'a str,
}

/// The liveliness token of a node (`NN`).
pub fn node_token(domain: u32, e: &Entity<'_>) -> String {
    format!(
        "@ros2_lv/{domain}/{}/{}/{}/NN/{}/{}/{}",
        e.zid,
        e.node_id,
        e.node_id,
        mangle(e.enclave),
        mangle(e.namespace),
        e.node
    )
}

/// The liveliness token of a publisher (`MP`) or subscription (`MS`) of `topic` with QoS text
/// `qos` (rmw_zenoh's `reliability:durability:history,depth:…` form).
pub fn endpoint_token(
    domain: u32,
    e: &Entity<'_>,
    publisher: bool,
    topic: &str,
    type_name: &str,
    distro: Distro,
    qos: &str,
) -> Option<String> {
    Some(format!(
        "@ros2_lv/{domain}/{}/{}/{}/{}/{}/{}/{}/{}/{}/{}/{qos}",
        e.zid,
        e.node_id,
        e.entity_id,
        if publisher { "MP" } else { "MS" },
        mangle(e.enclave),
        mangle(e.namespace),
        e.node,
        mangle(topic),
        dds_type_name(type_name)?,
        type_hash(type_name, distro)?,
    ))
}

/// The attachment of one sample: the sequence number, the source timestamp [ns] (both `i64`,
/// little-endian) and the publisher's 16-byte GID after its length (16, one LEB128 byte): 33
/// bytes.
pub fn attachment(sequence: i64, source_timestamp_ns: i64, gid: &[u8; 16]) -> [u8; 33] {
    let mut a = [0u8; 33];
    a[..8].copy_from_slice(&sequence.to_le_bytes());
    a[8..16].copy_from_slice(&source_timestamp_ns.to_le_bytes());
    a[16] = 16;
    a[17..].copy_from_slice(gid);
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_and_tokens_have_rmw_zenohs_form() {
        assert_eq!(
            topic_key(0, "/chatter", "std_msgs/msg/String", Distro::Jazzy).unwrap(),
            "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        assert_eq!(
            topic_key(
                3,
                "/pliant/wrench",
                "geometry_msgs/msg/WrenchStamped",
                Distro::Humble
            )
            .unwrap(),
            "3/pliant/wrench/geometry_msgs::msg::dds_::WrenchStamped_/TypeHashNotSupported"
        );
        let e = Entity {
            zid: "aac3178e146ba6f1fc6e6a4085e77f21",
            node_id: 0,
            entity_id: 10,
            enclave: "/",
            namespace: "/pliant",
            node: "pliant",
        };
        assert_eq!(
            node_token(0, &e),
            "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%pliant/pliant"
        );
        let t = endpoint_token(
            0,
            &e,
            true,
            "/pliant/wrench",
            "geometry_msgs/msg/WrenchStamped",
            Distro::Humble,
            "::,10:,:,:,,",
        )
        .unwrap();
        assert_eq!(
            t,
            "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MP/%/%pliant/pliant/%pliant%wrench/geometry_msgs::msg::dds_::WrenchStamped_/TypeHashNotSupported/::,10:,:,:,,"
        );
        assert!(dds_type_name("not a type").is_none());
        let a = attachment(7, 1_000, &[9; 16]);
        assert_eq!((a[0], a[8], a[16], a[32]), (7, 0xe8, 16, 9));
    }
}
