//! RIHS01 type hashes (REP-2011): SHA-256 over the type description's JSON as rosidl writes
//! it — `{"type_description": …, "referenced_type_descriptions": [… sorted by name]}`, default
//! values left out, separators `", "` and `": "` — written out here as text, not copied.

use sha2::{Digest, Sha256};

use crate::types::{TypeDescription, description, referenced};

/// The ROS 2 release a peer runs: Jazzy and later hash their types; Humble does not.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Distro {
    /// Humble: keys carry `TypeHashNotSupported`.
    Humble,
    /// Jazzy and later: keys carry `RIHS01_<64 hex>`.
    Jazzy,
}

/// The JSON that is hashed for `type_name`, or `None` for a type pliant does not speak.
pub fn hashed_json(type_name: &str) -> Option<String> {
    let main = description(type_name)?;
    let refs: Vec<String> = referenced(type_name).into_iter().map(individual).collect();
    Some(format!(
        "{{\"type_description\": {}, \"referenced_type_descriptions\": [{}]}}",
        individual(main),
        refs.join(", ")
    ))
}

fn individual(t: &TypeDescription) -> String {
    let fields: Vec<String> = t
        .fields
        .iter()
        .map(|f| {
            let ft = &f.field_type;
            format!(
                "{{\"name\": \"{}\", \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": {}, \"nested_type_name\": \"{}\"}}}}",
                f.name, ft.type_id, ft.capacity, ft.string_capacity, ft.nested_type_name
            )
        })
        .collect();
    format!(
        "{{\"type_name\": \"{}\", \"fields\": [{}]}}",
        t.type_name,
        fields.join(", ")
    )
}

/// The type hash of `type_name` as `distro`'s keys carry it: `RIHS01_<sha256 hex>` for Jazzy,
/// `TypeHashNotSupported` for Humble; `None` for a type pliant does not speak.
pub fn type_hash(type_name: &str, distro: Distro) -> Option<String> {
    let json = hashed_json(type_name)?;
    Some(match distro {
        Distro::Humble => "TypeHashNotSupported".to_string(),
        Distro::Jazzy => {
            let digest = Sha256::digest(json.as_bytes());
            let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
            format!("RIHS01_{hex}")
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn std_msgs_string_hashes_to_the_value_rmw_zenoh_documents() {
        // rmw_zenoh's design document shows `0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66…`.
        assert_eq!(
            type_hash("std_msgs/msg/String", Distro::Jazzy).unwrap(),
            "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        assert_eq!(
            type_hash("std_msgs/msg/String", Distro::Humble).unwrap(),
            "TypeHashNotSupported"
        );
        assert!(type_hash("nav_msgs/msg/Odometry", Distro::Jazzy).is_none());
    }
}
