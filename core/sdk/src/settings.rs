//! Range checks of a parsed configuration, each error located at its field.
//!
//! RON accepts `NaN` and `inf` for any number, and serde checks types, not ranges; so every
//! numeric setting a stage reads is checked in `create` with [`Fields`], which points the
//! error at the field in `pipeline.ron` (`pliant check` reports it with line and column):
//!
//! ```
//! # use pliant_sdk::{Fields, MotionLimits, StageError};
//! fn check(text: &str, speed_m_s: f64, gains: &[f64; 3]) -> Result<(), StageError> {
//!     let fields = Fields::of(text);
//!     fields.at_most("speed_m_s", speed_m_s, MotionLimits::DEFAULT.cartesian_speed())?;
//!     fields.each_within("gains", gains, 0.0, 1e3, "")?;
//!     Ok(())
//! }
//! assert!(check("(speed_m_s: 0.1)", 0.1, &[1.0; 3]).is_ok());
//! let e = check("(\n  speed_m_s: NaN)", f64::NAN, &[1.0; 3]).unwrap_err();
//! assert_eq!(e.location, Some((2, 3)));
//! ```

use crate::limits::Ceiling;
use crate::stage::{Origin, StageError};

/// A configuration text, to locate the fields whose values are checked.
#[derive(Clone, Copy, Debug)]
pub struct Fields<'t> {
    text: &'t str,
    origin: Origin,
}

impl<'t> Fields<'t> {
    /// The fields of a stage's configuration text.
    pub fn of(text: &'t str) -> Self {
        Fields {
            text,
            origin: Origin::Config,
        }
    }

    /// The fields of the robot description's text (errors point into the robot file).
    pub fn of_robot(text: &'t str) -> Self {
        Fields {
            text,
            origin: Origin::Robot,
        }
    }

    /// 1-based (line, column) of `path` (`a.b.c`: field `c` after `b` after `a`), if written.
    pub fn locate(&self, path: &str) -> Option<(u32, u32)> {
        let mut from = 0;
        let mut at = None;
        for name in path.split('.') {
            let found = find_field(&self.text[from..], name)? + from;
            at = Some(found);
            from = found + name.len();
        }
        at.map(|offset| line_col(self.text, offset))
    }

    /// An error about `path`, located where the text sets it.
    pub fn error(&self, path: &str, message: impl Into<String>) -> StageError {
        StageError {
            message: message.into(),
            location: self.locate(path.split('[').next().unwrap_or(path)),
            origin: self.origin,
        }
    }

    /// `value` must be finite and in `min..=max` (`unit` for the message).
    pub fn within(
        &self,
        path: &str,
        value: f64,
        min: f64,
        max: f64,
        unit: &str,
    ) -> Result<(), StageError> {
        if value.is_finite() && (min..=max).contains(&value) {
            Ok(())
        } else {
            Err(self.error(
                path,
                format!(
                    "`{path}` = {}: write a number in {min}…{max}{}",
                    show(value, unit),
                    space(unit)
                ),
            ))
        }
    }

    /// `value` must be finite, above 0 and at most `max`.
    pub fn positive(&self, path: &str, value: f64, max: f64, unit: &str) -> Result<(), StageError> {
        if value.is_finite() && value > 0.0 && value <= max {
            Ok(())
        } else {
            Err(self.error(
                path,
                format!(
                    "`{path}` = {}: write a number above 0 and at most {max}{}",
                    show(value, unit),
                    space(unit)
                ),
            ))
        }
    }

    /// `value` must be finite, above 0 and at most the `ceiling` in force.
    pub fn at_most(&self, path: &str, value: f64, ceiling: Ceiling) -> Result<(), StageError> {
        if value.is_finite() && value > 0.0 && value <= ceiling.value {
            Ok(())
        } else if value.is_finite() && value > ceiling.value {
            let outer = crate::limits::MotionLimits::OUTER
                .each()
                .into_iter()
                .find(|(c, _, _)| c.field == ceiling.field)
                .map_or(ceiling.value, |(_, _, outer)| outer);
            let raise = if value <= outer {
                format!(
                    "or raise the ceiling in the pipeline's `limits:` block, e.g. `limits: ({}: {})`",
                    ceiling.field,
                    number(value)
                )
            } else if ceiling.value < outer {
                format!(
                    "or raise the ceiling in the pipeline's `limits:` block up to its outer bound, e.g. `limits: ({}: {})` (no arm goes beyond it)",
                    ceiling.field,
                    number(outer)
                )
            } else {
                "the ceiling is at its outer bound already (no arm goes beyond it)".to_string()
            };
            Err(self.error(path, format!(
                "`{path}` = {} {unit} is above its ceiling {c} {unit}; write at most {c}, {raise}",
                number(value), unit = ceiling.unit, c = number(ceiling.value))))
        } else {
            Err(self.error(
                path,
                format!(
                    "`{path}` = {}: write a number above 0 and at most {} {}",
                    show(value, ceiling.unit),
                    ceiling.value,
                    ceiling.unit
                ),
            ))
        }
    }

    /// A count (`max_detours`, `max_stale_ticks`): at most `max` (`unit` for the message).
    pub fn count(&self, path: &str, value: u32, max: u32, unit: &str) -> Result<(), StageError> {
        self.within(path, value as f64, 0.0, max as f64, unit)
    }

    /// [`Fields::within`] for every element, named `path[k]` in the message.
    pub fn each_within(
        &self,
        path: &str,
        values: &[f64],
        min: f64,
        max: f64,
        unit: &str,
    ) -> Result<(), StageError> {
        each(path, values, |p, v| self.within(p, v, min, max, unit))
    }

    /// [`Fields::positive`] for every element, named `path[k]` in the message.
    pub fn each_positive(
        &self,
        path: &str,
        values: &[f64],
        max: f64,
        unit: &str,
    ) -> Result<(), StageError> {
        each(path, values, |p, v| self.positive(p, v, max, unit))
    }

    /// [`Fields::at_most`] for every element, named `path[k]` in the message.
    pub fn each_at_most(
        &self,
        path: &str,
        values: &[f64],
        ceiling: Ceiling,
    ) -> Result<(), StageError> {
        each(path, values, |p, v| self.at_most(p, v, ceiling))
    }
}

/// `check` on every element of `values`, each named `path[k]`.
fn each(
    path: &str,
    values: &[f64],
    check: impl Fn(&str, f64) -> Result<(), StageError>,
) -> Result<(), StageError> {
    values
        .iter()
        .enumerate()
        .try_for_each(|(k, v)| check(&format!("{path}[{k}]"), *v))
}

/// `#[serde(deserialize_with = "pliant_sdk::number_or_text")]`: a number written as a number
/// or as text. Pipeline variables are text (`${speed}` stands inside quotes, so the file stays
/// valid RON), so a setting a variable may give is written `speed_m_s: "${speed}"`.
pub fn number_or_text<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum Either {
        Number(f64),
        Text(String),
    }
    match <Either as serde::Deserialize>::deserialize(d)? {
        Either::Number(v) => Ok(v),
        Either::Text(t) => t.trim().parse().map_err(|_| {
            serde::de::Error::custom(format!(
                "`{t}` is not a number; write one, for example 0.24"
            ))
        }),
    }
}

/// A value with its unit, for messages (`NaN`, `17 m/s`).
fn show(v: f64, unit: &str) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        v.to_string()
    } else {
        format!("{}{}", number(v), space(unit))
    }
}

/// A number for people: as written where that is short, with an exponent where it is huge or
/// tiny (1e308, not 309 digits).
pub fn number(v: f64) -> String {
    let a = v.abs();
    if v.is_finite() && a != 0.0 && !(1e-6..1e15).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

fn space(unit: &str) -> String {
    if unit.is_empty() {
        String::new()
    } else {
        format!(" {unit}")
    }
}

#[cfg(test)]
mod number_tests {
    use super::*;
    use crate::MotionLimits;

    #[test]
    fn huge_numbers_are_short_and_a_suggested_ceiling_is_one_check_accepts() {
        assert_eq!(number(1e308), "1e308");
        assert_eq!(number(0.25), "0.25");
        assert_eq!(number(1e-320), "1e-320");
        let f = Fields::of("(speed_m_s: 1e308)");
        let e = f
            .at_most("speed_m_s", 1e308, MotionLimits::DEFAULT.cartesian_speed())
            .unwrap_err()
            .message;
        assert!(e.contains("1e308") && e.len() < 400, "{e}");
        // 17 m/s is beyond the outer bound: the suggestion is the bound, not 17.
        let e = f
            .at_most("speed_m_s", 17.0, MotionLimits::DEFAULT.cartesian_speed())
            .unwrap_err()
            .message;
        assert!(e.contains("`limits: (cartesian_speed_m_s: 1)`"), "{e}");
        let e = f
            .at_most("speed_m_s", 0.5, MotionLimits::DEFAULT.cartesian_speed())
            .unwrap_err()
            .message;
        assert!(e.contains("`limits: (cartesian_speed_m_s: 0.5)`"), "{e}");
    }
}

/// Byte offset of the field `name` (an identifier followed by `:`) in `text`.
fn find_field(text: &str, name: &str) -> Option<usize> {
    let is_ident = |c: char| c.is_alphanumeric() || c == '_';
    let mut from = 0;
    while let Some(k) = text[from..].find(name) {
        let at = from + k;
        let end = at + name.len();
        let before_ok = !text[..at].chars().next_back().is_some_and(is_ident);
        let after = text[end..].trim_start();
        if before_ok && after.starts_with(':') && !text[end..].starts_with(is_ident) {
            return Some(at);
        }
        from = end;
    }
    None
}

fn line_col(text: &str, offset: usize) -> (u32, u32) {
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line as u32, col as u32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::limits::MotionLimits;

    #[test]
    fn a_number_given_as_text_by_a_variable_is_read_and_bad_text_is_located() {
        #[derive(serde::Deserialize)]
        struct C {
            #[serde(deserialize_with = "number_or_text")]
            speed: f64,
        }
        let c: C = crate::parse_config("(speed: \"0.24\")").unwrap();
        assert_eq!(c.speed, 0.24);
        let c: C = crate::parse_config("(speed: 0.5)").unwrap();
        assert_eq!(c.speed, 0.5);
        let e = crate::parse_config::<C>("(\n speed: \"fast\")")
            .err()
            .unwrap();
        assert!(e.message.contains("`fast` is not a number"), "{e:?}");
        assert_eq!(e.location.map(|l| l.0), Some(2));
    }

    #[test]
    fn fields_are_found_by_name_not_inside_other_names() {
        let f = Fields::of("(max_speed_m_s: 1.0,\n speed_m_s: 2.0, limits: (max: [1.0]))");
        assert_eq!(f.locate("speed_m_s"), Some((2, 2)));
        assert_eq!(f.locate("limits.max"), Some((2, 27)));
        assert_eq!(f.locate("absent"), None);
    }

    #[test]
    fn nan_infinity_and_out_of_range_values_are_refused_with_the_field_named() {
        let f = Fields::of("(gain: NaN)");
        let e = f.within("gain", f64::NAN, 0.0, 10.0, "").unwrap_err();
        assert_eq!(e.location, Some((1, 2)));
        assert!(e.message.contains("`gain` = NaN"), "{}", e.message);
        assert!(f.positive("gain", f64::INFINITY, 5.0, "m").is_err());
        assert!(f.positive("gain", 0.0, 5.0, "m").is_err());
        assert!(
            f.each_within("gain", &[1.0, 11.0], 0.0, 10.0, "")
                .unwrap_err()
                .message
                .contains("gain[1]")
        );
        let e = f
            .at_most("gain", 17.0, MotionLimits::DEFAULT.cartesian_speed())
            .unwrap_err();
        assert!(
            e.message.contains("above its ceiling 0.25 m/s"),
            "{}",
            e.message
        );
        assert!(e.message.contains("limits:"), "{}", e.message);
    }
}
