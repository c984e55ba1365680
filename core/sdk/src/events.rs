//! A stage's events in words: its template ([`crate::Stage::EVENTS`]) with the numbers it gave
//! [`crate::Tick::event`]. The runtime renders them off the tick; tests render them the same
//! way ([`crate::testing::TestStage::said`]).

/// `template` with its placeholders replaced by `values`, in order:
///
/// - `{}`: the number ([`crate::number`]: an integer without a fraction, else shortest);
/// - `{x}`: an integer in hexadecimal (`0x2310`);
/// - `{n}`: an index given 0-based, said 1-based (joint θ{n} of index 0 is θ1).
///
/// A placeholder without a number is said `?`; numbers beyond the placeholders are ignored;
/// `{{` and `}}` are braces.
///
/// ```
/// use pliant_sdk::events::render;
/// assert_eq!(
///     render("θ{n} (node {}) sent an emergency, error code {x}", &[1.0, 2.0, 8976.0]),
///     "θ2 (node 2) sent an emergency, error code 0x2310"
/// );
/// assert_eq!(render("{} of {}", &[3.0]), "3 of ?");
/// ```
pub fn render(template: &str, values: &[f64]) -> String {
    let mut out = String::with_capacity(template.len() + 16);
    let mut next = values.iter();
    let mut rest = template;
    while let Some(open) = rest.find(['{', '}']) {
        out.push_str(&rest[..open]);
        let tail = &rest[open..];
        let (said, used) = if let Some(r) = tail.strip_prefix("{{") {
            ("{".to_string(), tail.len() - r.len())
        } else if let Some(r) = tail.strip_prefix("}}") {
            ("}".to_string(), tail.len() - r.len())
        } else if let Some(end) = tail.find('}').filter(|_| tail.starts_with('{')) {
            let spec = &tail[1..end];
            let said = match (spec, next.next()) {
                (_, None) => "?".to_string(),
                ("", Some(v)) => crate::number(*v),
                ("x", Some(v)) if v.is_finite() && v.fract() == 0.0 => {
                    format!("{:#06x}", *v as i64)
                }
                ("n", Some(v)) if v.is_finite() && v.fract() == 0.0 => crate::number(v + 1.0),
                (_, Some(v)) => crate::number(*v),
            };
            (said, end + 1)
        } else {
            (tail[..1].to_string(), 1)
        };
        out.push_str(&said);
        rest = &tail[used..];
    }
    out.push_str(rest);
    out
}

/// How many numbers `template` takes (its placeholders).
pub fn placeholders(template: &str) -> usize {
    let t = template.replace("{{", "").replace("}}", "");
    t.matches('{').count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placeholders_take_the_numbers_in_order() {
        assert_eq!(render("no numbers", &[1.0]), "no numbers");
        assert_eq!(render("{} then {}", &[1.5, -2.0]), "1.5 then -2");
        assert_eq!(render("code {x}", &[34.0]), "code 0x0022");
        assert_eq!(
            render("code {x}", &[0.5]),
            "code 0.5",
            "not an integer: as a number"
        );
        assert_eq!(render("θ{n}", &[3.0]), "θ4");
        assert_eq!(render("{{literal}} {}", &[7.0]), "{literal} 7");
        assert_eq!(render("a lone } and {", &[]), "a lone } and {");
        assert_eq!(render("{} {}", &[f64::NAN]), "NaN ?");
        assert_eq!(placeholders("θ{n} {x} {} {{no}}"), 3);
    }
}
