//! Type descriptions as ROS 2 states them (`type_description_interfaces/msg/FieldType` and
//! `IndividualTypeDescription`), for the message types pliant speaks.

/// A field's type: its base type id and, for arrays and sequences, how it repeats
/// (`type_description_interfaces/msg/FieldType`: a sequence adds 144 to the id, a fixed array
/// 48, a bounded sequence 96).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldType {
    /// The id (`FIELD_TYPE_*`).
    pub type_id: u8,
    /// Array length or sequence bound (0: unbounded).
    pub capacity: u64,
    /// Bound of a bounded string (0: none).
    pub string_capacity: u64,
    /// The nested type's name for a nested field (`geometry_msgs/msg/Vector3`), else empty.
    pub nested_type_name: &'static str,
}

/// `FIELD_TYPE_NESTED_TYPE`.
pub const NESTED: u8 = 1;
/// `FIELD_TYPE_INT32`.
pub const INT32: u8 = 6;
/// `FIELD_TYPE_UINT32`.
pub const UINT32: u8 = 7;
/// `FIELD_TYPE_DOUBLE`.
pub const DOUBLE: u8 = 11;
/// `FIELD_TYPE_STRING`.
pub const STRING: u8 = 17;
/// Added to a base id for an unbounded sequence (`…_UNBOUNDED_SEQUENCE`).
pub const UNBOUNDED_SEQUENCE: u8 = 144;

impl FieldType {
    /// A plain field of base type `type_id`.
    pub const fn plain(type_id: u8) -> FieldType {
        FieldType {
            type_id,
            capacity: 0,
            string_capacity: 0,
            nested_type_name: "",
        }
    }
    /// A field of message type `name`.
    pub const fn nested(name: &'static str) -> FieldType {
        FieldType {
            type_id: NESTED,
            capacity: 0,
            string_capacity: 0,
            nested_type_name: name,
        }
    }
    /// An unbounded sequence of this type.
    pub const fn sequence(self) -> FieldType {
        FieldType {
            type_id: self.type_id + UNBOUNDED_SEQUENCE,
            ..self
        }
    }
}

/// One field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// Its name.
    pub name: &'static str,
    /// Its type.
    pub field_type: FieldType,
}

/// One message type: its full name (`geometry_msgs/msg/WrenchStamped`) and fields in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TypeDescription {
    /// `package/msg/Name`.
    pub type_name: &'static str,
    /// The fields, in declaration order.
    pub fields: &'static [Field],
}

const fn f(name: &'static str, field_type: FieldType) -> Field {
    Field { name, field_type }
}

const DOUBLE_FIELD: FieldType = FieldType::plain(DOUBLE);

/// Every message type pliant speaks and every type they nest.
pub const TYPES: &[TypeDescription] = &[
    TypeDescription {
        type_name: "builtin_interfaces/msg/Time",
        fields: &[
            f("sec", FieldType::plain(INT32)),
            f("nanosec", FieldType::plain(UINT32)),
        ],
    },
    TypeDescription {
        type_name: "std_msgs/msg/Header",
        fields: &[
            f("stamp", FieldType::nested("builtin_interfaces/msg/Time")),
            f("frame_id", FieldType::plain(STRING)),
        ],
    },
    TypeDescription {
        type_name: "std_msgs/msg/String",
        fields: &[f("data", FieldType::plain(STRING))],
    },
    TypeDescription {
        type_name: "geometry_msgs/msg/Vector3",
        fields: &[
            f("x", DOUBLE_FIELD),
            f("y", DOUBLE_FIELD),
            f("z", DOUBLE_FIELD),
        ],
    },
    TypeDescription {
        type_name: "geometry_msgs/msg/Point",
        fields: &[
            f("x", DOUBLE_FIELD),
            f("y", DOUBLE_FIELD),
            f("z", DOUBLE_FIELD),
        ],
    },
    TypeDescription {
        type_name: "geometry_msgs/msg/Quaternion",
        fields: &[
            f("x", DOUBLE_FIELD),
            f("y", DOUBLE_FIELD),
            f("z", DOUBLE_FIELD),
            f("w", DOUBLE_FIELD),
        ],
    },
    TypeDescription {
        type_name: "geometry_msgs/msg/Wrench",
        fields: &[
            f("force", FieldType::nested("geometry_msgs/msg/Vector3")),
            f("torque", FieldType::nested("geometry_msgs/msg/Vector3")),
        ],
    },
    TypeDescription {
        type_name: "geometry_msgs/msg/WrenchStamped",
        fields: &[
            f("header", FieldType::nested("std_msgs/msg/Header")),
            f("wrench", FieldType::nested("geometry_msgs/msg/Wrench")),
        ],
    },
    TypeDescription {
        type_name: "geometry_msgs/msg/Pose",
        fields: &[
            f("position", FieldType::nested("geometry_msgs/msg/Point")),
            f(
                "orientation",
                FieldType::nested("geometry_msgs/msg/Quaternion"),
            ),
        ],
    },
    TypeDescription {
        type_name: "geometry_msgs/msg/PoseStamped",
        fields: &[
            f("header", FieldType::nested("std_msgs/msg/Header")),
            f("pose", FieldType::nested("geometry_msgs/msg/Pose")),
        ],
    },
    TypeDescription {
        type_name: "geometry_msgs/msg/Transform",
        fields: &[
            f(
                "translation",
                FieldType::nested("geometry_msgs/msg/Vector3"),
            ),
            f(
                "rotation",
                FieldType::nested("geometry_msgs/msg/Quaternion"),
            ),
        ],
    },
    TypeDescription {
        type_name: "geometry_msgs/msg/TransformStamped",
        fields: &[
            f("header", FieldType::nested("std_msgs/msg/Header")),
            f("child_frame_id", FieldType::plain(STRING)),
            f(
                "transform",
                FieldType::nested("geometry_msgs/msg/Transform"),
            ),
        ],
    },
    TypeDescription {
        type_name: "tf2_msgs/msg/TFMessage",
        fields: &[f(
            "transforms",
            FieldType::nested("geometry_msgs/msg/TransformStamped").sequence(),
        )],
    },
    TypeDescription {
        type_name: "sensor_msgs/msg/JointState",
        fields: &[
            f("header", FieldType::nested("std_msgs/msg/Header")),
            f("name", FieldType::plain(STRING).sequence()),
            f("position", DOUBLE_FIELD.sequence()),
            f("velocity", DOUBLE_FIELD.sequence()),
            f("effort", DOUBLE_FIELD.sequence()),
        ],
    },
];

/// The description of `type_name`, if pliant speaks it.
pub fn description(type_name: &str) -> Option<&'static TypeDescription> {
    TYPES.iter().find(|t| t.type_name == type_name)
}

/// Every type `type_name` nests, at any depth, sorted by name (without itself).
pub fn referenced(type_name: &str) -> Vec<&'static TypeDescription> {
    let mut found: Vec<&'static TypeDescription> = Vec::new();
    let mut todo = vec![type_name];
    while let Some(name) = todo.pop() {
        let Some(t) = description(name) else { continue };
        for field in t.fields {
            let nested = field.field_type.nested_type_name;
            if !nested.is_empty() && !found.iter().any(|d| d.type_name == nested) {
                if let Some(d) = description(nested) {
                    found.push(d);
                    todo.push(nested);
                }
            }
        }
    }
    found.sort_by_key(|d| d.type_name);
    found
}

/// A field's type as a `.msg` file writes it (`float64`, `string[]`, `geometry_msgs/Vector3`).
fn msg_type(t: &FieldType) -> String {
    let (base, sequence) = if t.type_id > UNBOUNDED_SEQUENCE {
        (t.type_id - UNBOUNDED_SEQUENCE, true)
    } else {
        (t.type_id, false)
    };
    let name = match base {
        NESTED => t.nested_type_name.replace("/msg/", "/"),
        INT32 => "int32".into(),
        UINT32 => "uint32".into(),
        DOUBLE => "float64".into(),
        STRING => "string".into(),
        other => format!("<field type {other}>"),
    };
    if sequence { format!("{name}[]") } else { name }
}

/// The `.msg` text of one type: a line `type name` per field.
pub fn msg_text(t: &TypeDescription) -> String {
    t.fields
        .iter()
        .map(|f| format!("{} {}\n", msg_type(&f.field_type), f.name))
        .collect()
}

/// The `ros2msg` schema of `type_name` as MCAP's ROS 2 profile and `ros2 bag` write it: its
/// `.msg` text, then each type it nests after a line of 80 `=` and `MSG: package/Name`.
pub fn ros2msg_schema(type_name: &str) -> Option<String> {
    let main = description(type_name)?;
    let mut s = msg_text(main);
    for d in referenced(type_name) {
        s.push_str(&"=".repeat(80));
        s.push('\n');
        s.push_str(&format!("MSG: {}\n", d.type_name.replace("/msg/", "/")));
        s.push_str(&msg_text(d));
    }
    Some(s)
}
