//! What the bridge says on stderr about what strangers send it: each message cut to
//! [`MAX_CHARS`] (a garbage hello of a megabyte is one short line) and at most one message of
//! a kind per [`EVERY`], with how many were left unsaid.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The longest message said [characters].
pub const MAX_CHARS: usize = 300;
/// One message of a kind at most this often.
pub const EVERY: Duration = Duration::from_secs(1);

/// `text` cut to [`MAX_CHARS`] characters, saying how much was cut.
pub fn cut(text: &str) -> String {
    match text.char_indices().nth(MAX_CHARS) {
        None => text.to_string(),
        Some((at, _)) => format!(
            "{}… ({} more bytes not shown)",
            &text[..at],
            text.len() - at
        ),
    }
}

/// Messages of each kind, rate-limited.
#[derive(Default)]
pub struct Say {
    kinds: Mutex<HashMap<&'static str, (Instant, u64)>>,
}

impl Say {
    /// The line to print for a message of `kind` now, if one may be said (`None`: counted
    /// and left unsaid).
    pub fn line(&self, kind: &'static str, text: &str, now: Instant) -> Option<String> {
        let mut kinds = self.kinds.lock().unwrap_or_else(|p| p.into_inner());
        match kinds.get_mut(kind) {
            Some((last, unsaid)) if now.duration_since(*last) < EVERY => {
                *unsaid += 1;
                None
            }
            Some((last, unsaid)) => {
                let more = std::mem::take(unsaid);
                *last = now;
                Some(if more > 0 {
                    format!(
                        "bridge: {} ({more} more like it in the last seconds)",
                        cut(text)
                    )
                } else {
                    format!("bridge: {}", cut(text))
                })
            }
            None => {
                kinds.insert(kind, (now, 0));
                Some(format!("bridge: {}", cut(text)))
            }
        }
    }

    /// Says a message of `kind` on stderr, if one may be said now.
    pub fn say(&self, kind: &'static str, text: &str) {
        if let Some(line) = self.line(kind, text, Instant::now()) {
            eprintln!("{line}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_megabyte_of_garbage_is_one_short_line() {
        let garbage = "x".repeat(1 << 20);
        let said = cut(&format!("not a bridge hello: {garbage}"));
        assert!(said.chars().count() < MAX_CHARS + 60, "{}", said.len());
        assert!(said.ends_with("more bytes not shown)"));
        assert_eq!(cut("short"), "short");
        // Cut on a character boundary.
        assert!(cut(&"é".repeat(1000)).starts_with('é'));
    }

    #[test]
    fn one_message_of_a_kind_per_second_with_the_count_of_the_rest() {
        let say = Say::default();
        let t0 = Instant::now();
        assert!(say.line("hello", "a", t0).is_some());
        for k in 1..=1000 {
            assert!(
                say.line("hello", "a", t0 + Duration::from_micros(k))
                    .is_none()
            );
        }
        assert!(
            say.line("frame", "b", t0).is_some(),
            "another kind has its own limit"
        );
        let next = say.line("hello", "a", t0 + EVERY).unwrap();
        assert!(next.contains("1000 more like it"), "{next}");
    }
}
