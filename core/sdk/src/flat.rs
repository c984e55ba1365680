//! Flat settings: a stage's RON configuration (and the robot description) as one
//! `key = value` line per scalar, for stages in languages without a RON parser (C, C++).
//!
//! A plugin asks for them with [`crate::abi::USES_FLAT_SETTINGS`] in its descriptor; the
//! runtime then hands `create` this text instead of RON. The form:
//!
//! ```text
//! gain = 400
//! geometry.upper_arm = 0.27
//! joints.min.0 = -3.141592653589793
//! name = "thesis_arm"
//! bias_at_start = true
//! tool = none
//! ```
//!
//! - a key is the path of field names from the top, `.`-separated; an element of a list or
//!   tuple is its 0-based index (`joints.min.0`);
//! - a value is a number (as Rust prints an `f64` or an integer: shortest text that reads back
//!   exactly), `true`/`false`, a string in JSON's escaping, or `none` (`None`, `()`);
//!   `Some(x)` is `x` under the same key; a struct's or enum's name (`Robot(…)`) is dropped;
//! - the fields of a struct in the order of their names, a list's in its order. An empty
//!   list writes nothing.
//!
//! An error of the stage about line N of this text is about its key: [`key_of_line`] gives it
//! back, and the runtime locates it in the RON text ([`crate::Fields::locate`]).

use ron::Value;

/// `text` (RON) as flat settings; `Err` with RON's own message where the text is not RON.
pub fn flatten(text: &str) -> Result<String, crate::StageError> {
    if text.trim().is_empty() {
        return Ok(String::new());
    }
    let value: Value = crate::parse_config(text)?;
    let mut out = String::new();
    // `()` (no settings) and `None` write nothing.
    if !matches!(value, Value::Unit | Value::Option(None)) {
        write_value(&mut out, "", &value);
    }
    Ok(out)
}

/// The key of 1-based line `line` of flat settings `flat`.
pub fn key_of_line(flat: &str, line: u32) -> Option<&str> {
    let l = flat.lines().nth(line.checked_sub(1)? as usize)?;
    Some(l.split_once(" = ")?.0)
}

fn write_value(out: &mut String, key: &str, value: &Value) {
    let scalar = |out: &mut String, text: &str| {
        out.push_str(if key.is_empty() { "value" } else { key });
        out.push_str(" = ");
        out.push_str(text);
        out.push('\n');
    };
    let child = |name: &str| {
        if key.is_empty() {
            name.to_string()
        } else {
            format!("{key}.{name}")
        }
    };
    match value {
        Value::Map(map) => {
            for (k, v) in map.iter() {
                let name = match k {
                    Value::String(s) => s.clone(),
                    other => scalar_text(other).unwrap_or_default(),
                };
                write_value(out, &child(&name), v);
            }
        }
        Value::Seq(items) => {
            for (k, v) in items.iter().enumerate() {
                write_value(out, &child(&k.to_string()), v);
            }
        }
        Value::Option(Some(v)) => write_value(out, key, v),
        other => scalar(out, &scalar_text(other).unwrap_or_else(|| "none".into())),
    }
}

/// A scalar's text; `None` for `None` and `()`.
fn scalar_text(value: &Value) -> Option<String> {
    use ron::value::Number as N;
    Some(match value {
        Value::Bool(b) => b.to_string(),
        Value::Number(n) => match *n {
            N::I8(v) => v.to_string(),
            N::I16(v) => v.to_string(),
            N::I32(v) => v.to_string(),
            N::I64(v) => v.to_string(),
            N::U8(v) => v.to_string(),
            N::U16(v) => v.to_string(),
            N::U32(v) => v.to_string(),
            N::U64(v) => v.to_string(),
            N::F32(v) => format!("{:?}", f64::from(v.get())),
            N::F64(v) => format!("{:?}", v.get()),
            #[allow(unreachable_patterns)]
            _ => return None,
        },
        Value::String(s) => json_string(s),
        Value::Char(c) => json_string(&c.to_string()),
        Value::Bytes(b) => json_string(&String::from_utf8_lossy(b)),
        _ => return None,
    })
}

/// `s` in double quotes with JSON's escaping.
fn json_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_becomes_one_line_per_scalar_fields_by_name() {
        let flat = flatten(
            "(gain: 400.0, max_retreat_m: 0.08, name: \"a \\\"b\\\"\", on: true, tool: None,\n \
             geometry: (upper_arm: 0.27, side: -1), limits: [1.5, 2e-7], opt: Some(3))",
        )
        .unwrap();
        assert_eq!(
            flat,
            "gain = 400.0\ngeometry.side = -1\ngeometry.upper_arm = 0.27\nlimits.0 = 1.5\n\
             limits.1 = 2e-7\nmax_retreat_m = 0.08\nname = \"a \\\"b\\\"\"\non = true\nopt = 3\ntool = none\n"
        );
        assert_eq!(key_of_line(&flat, 3), Some("geometry.upper_arm"));
        assert_eq!(key_of_line(&flat, 99), None);
    }

    #[test]
    fn the_robot_description_flattens_with_its_name_dropped() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../robots/thesis_arm.ron"
        ))
        .unwrap();
        let flat = flatten(&text).unwrap();
        assert!(flat.contains("\ngeometry.upper_arm = 0.27\n"), "{flat}");
        assert!(
            flat.contains("\njoints.max.1 = 2.007128639793479\n"),
            "{flat}"
        );
        assert!(flat.contains("\ntool = none\n"), "{flat}");
        // Every number reads back to the same f64.
        for line in flat.lines() {
            let (_, v) = line.split_once(" = ").unwrap();
            if let Ok(x) = v.parse::<f64>() {
                assert_eq!(format!("{x:?}").parse::<f64>().unwrap(), x);
            }
        }
    }

    #[test]
    fn no_settings_are_no_lines() {
        for empty in ["", "  \n", "()", "None"] {
            assert_eq!(flatten(empty).unwrap(), "", "{empty:?}");
        }
    }

    #[test]
    fn text_that_is_not_ron_is_refused_where_it_breaks() {
        let e = flatten("(gain: 4,\n  oops").err().expect("not RON");
        assert_eq!(e.location.map(|l| l.0), Some(2), "{e:?}");
    }
}
