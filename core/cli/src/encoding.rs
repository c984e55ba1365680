//! Messages as JSON, and their JSON schemas, generated from the SDK's message catalog (one
//! arm per catalog type, by `pliant_sdk::for_each_message!`): what the recorder writes on the
//! per-port MCAP channels (`jsonschema` + `json`, read by Foxglove and Lichtblick without an
//! extension) and what `pliant diff` compares field by field.

use serde_json::{Map, Value};

macro_rules! json_arms {
    ($($ty:ident => $name:literal),* $(,)?) => {
        /// The message of type `type_id` in `bytes` as JSON (NaN and infinities become
        /// `null`, as JSON has no such numbers); `None` for a type outside the catalog or too
        /// few bytes.
        pub fn json_of(type_id: u64, bytes: &[u8]) -> Option<Value> {
            use pliant_sdk::Message as _;
            $(
                if type_id == pliant_sdk::$ty::TYPE_ID {
                    let v: pliant_sdk::$ty = pliant_sdk::from_bytes(bytes)?;
                    return serde_json::to_value(v).ok();
                }
            )*
            None
        }

        /// A JSON value of each catalog type with every field at its default: the shape its
        /// schema is made from.
        fn default_of(type_id: u64) -> Option<Value> {
            use pliant_sdk::Message as _;
            $(
                if type_id == pliant_sdk::$ty::TYPE_ID {
                    return serde_json::to_value(pliant_sdk::$ty::default()).ok();
                }
            )*
            None
        }
    };
}

pliant_sdk::for_each_message!(json_arms);

/// A frame slot's message as JSON: a catalog message, or a stage's named values as an
/// object `{header: {seq, stamp_ns}, NAME: value, …}` (NaN as `null`). `at` is the slot's
/// bytes.
pub fn slot_json(slot: &pliant_runtime::frame::PortSlot, at: &[u8]) -> Option<Value> {
    if slot.type_id != pliant_runtime::frame::STAGE_VALUES_TYPE_ID {
        return json_of(slot.type_id, at);
    }
    let word = |o: usize| {
        at.get(o..o + 8)
            .map(|b| u64::from_ne_bytes(b.try_into().expect("8")))
    };
    let mut obj = Map::new();
    obj.insert(
        "header".into(),
        serde_json::json!({"seq": word(0)?, "stamp_ns": word(8)?}),
    );
    for (k, name) in slot.value_names.iter().enumerate() {
        let v = f64::from_bits(word(16 + 8 * k)?);
        obj.insert(
            name.clone(),
            serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number),
        );
    }
    Some(Value::Object(obj))
}

/// The JSON schema of a frame slot: its catalog type's, or that of a stage's named values.
pub fn slot_schema(slot: &pliant_runtime::frame::PortSlot) -> Option<Value> {
    if slot.type_id != pliant_runtime::frame::STAGE_VALUES_TYPE_ID {
        return schema_of(slot.type_id);
    }
    let mut props = Map::new();
    props.insert(
        "header".into(),
        serde_json::json!({"type": "object", "properties": {"seq": {"type": "integer"}, "stamp_ns": {"type": "integer"}}}),
    );
    for name in &slot.value_names {
        props.insert(
            name.clone(),
            serde_json::json!({"type": ["number", "null"]}),
        );
    }
    Some(serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": format!("{} of stage {}", pliant_runtime::frame::STAGE_VALUES_TYPE, slot.stage),
        "type": "object",
        "properties": props,
    }))
}

/// The JSON schema (draft 2020-12) of catalog type `type_id`, titled with its type name.
pub fn schema_of(type_id: u64) -> Option<Value> {
    let info = pliant_sdk::MessageInfo::by_id(type_id)?;
    let mut schema = shape(&default_of(type_id)?);
    let obj = schema.as_object_mut().expect("a message is an object");
    obj.insert(
        "$schema".into(),
        "https://json-schema.org/draft/2020-12/schema".into(),
    );
    obj.insert("title".into(), info.type_name.into());
    Some(schema)
}

/// The schema of a value's shape: objects by their fields, fixed-length arrays by their first
/// item, numbers as numbers that may be `null` (a NaN).
fn shape(v: &Value) -> Value {
    match v {
        Value::Object(fields) => {
            let props: Map<String, Value> =
                fields.iter().map(|(k, f)| (k.clone(), shape(f))).collect();
            serde_json::json!({"type": "object", "properties": props})
        }
        Value::Array(items) => serde_json::json!({
            "type": "array",
            "items": items.first().map(shape).unwrap_or(Value::Null),
            "minItems": items.len(),
            "maxItems": items.len(),
        }),
        Value::Number(n) if n.is_f64() => serde_json::json!({"type": ["number", "null"]}),
        Value::Number(_) => serde_json::json!({"type": "integer"}),
        Value::Bool(_) => serde_json::json!({"type": "boolean"}),
        _ => serde_json::json!({}),
    }
}

/// Every number of a JSON value with its path (`force[2]`, `header.seq`); `null` (a NaN) is
/// NaN.
pub fn numbers(v: &Value, path: &str, out: &mut Vec<(String, f64)>) {
    match v {
        Value::Object(fields) => {
            for (k, f) in fields {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                numbers(f, &p, out);
            }
        }
        Value::Array(items) => {
            for (i, f) in items.iter().enumerate() {
                numbers(f, &format!("{path}[{i}]"), out);
            }
        }
        Value::Number(n) => out.push((path.to_string(), n.as_f64().unwrap_or(f64::NAN))),
        Value::Null => out.push((path.to_string(), f64::NAN)),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::Message as _;

    #[test]
    fn every_catalog_type_has_a_schema_that_names_its_fields() {
        for m in pliant_sdk::CATALOG {
            let s = schema_of(m.type_id).unwrap_or_else(|| panic!("{}", m.type_name));
            assert_eq!(s["title"], m.type_name);
            assert_eq!(
                s["properties"]["header"]["properties"]["seq"]["type"],
                "integer"
            );
        }
        let w = schema_of(pliant_sdk::Wrench::TYPE_ID).unwrap();
        assert_eq!(w["properties"]["force"]["maxItems"], 3);
        assert!(w["properties"].get("_pad").is_none());
    }

    #[test]
    fn a_wrench_round_trips_to_json_with_nan_as_null() {
        let w = pliant_sdk::Wrench {
            force: [1.5, f64::NAN, -3.0],
            ..Default::default()
        };
        let v = json_of(pliant_sdk::Wrench::TYPE_ID, pliant_sdk::as_bytes(&w)).unwrap();
        assert_eq!(v["force"], serde_json::json!([1.5, null, -3.0]));
        let mut n = Vec::new();
        numbers(&v, "", &mut n);
        assert!(n.iter().any(|(p, x)| p == "force[0]" && *x == 1.5));
        assert!(n.iter().any(|(p, x)| p == "force[1]" && x.is_nan()));
    }
}
