//! What travels on a pipeline's control services for a swap: `pliant swap`'s request, the
//! server's reply, and the record of a swap that happened (RON text).

use serde::{Deserialize, Serialize};

/// What `pliant swap` sends: replace `stage` by `plugin` (a name or an absolute path),
/// created with `config` (RON; default: the stage's config if the plugin stays the same,
/// else `()`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SwapRequest {
    /// Chosen by the sender; the reply carries it back.
    pub id: u64,
    /// The stage to replace.
    pub stage: String,
    /// The plugin to put in its place.
    pub plugin: String,
    /// Its config text.
    pub config: Option<String>,
}

impl SwapRequest {
    /// The request as sent on the control service (RON text).
    pub fn encode(&self) -> String {
        ron::ser::to_string(self).expect("a request serializes")
    }
    /// A request from its text; `None` for anything else.
    pub fn decode(text: &str) -> Option<SwapRequest> {
        ron::from_str(text).ok()
    }
}

impl SwapReply {
    /// The reply as sent on the control service (RON text).
    pub fn encode(&self) -> String {
        ron::ser::to_string(self).expect("a reply serializes")
    }
    /// A reply from its text; `None` for anything else.
    pub fn decode(text: &str) -> Option<SwapReply> {
        ron::from_str(text).ok()
    }
}

/// The answer to a [`SwapRequest`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SwapReply {
    /// The request's id.
    pub id: u64,
    /// What happened, or why nothing did (the old stage keeps running then).
    pub result: Result<SwapRecord, String>,
}

/// One swap that happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SwapRecord {
    /// The first tick the new stage stepped.
    pub tick: u64,
    /// The stage.
    pub stage: String,
    /// Plugin before.
    pub old_plugin: String,
    /// Plugin after.
    pub new_plugin: String,
    /// Who asked: `pliant swap` or `--watch`.
    pub by: String,
    /// The library file whose code now runs (a private copy for a rebuilt plugin).
    #[serde(default)]
    pub library: String,
    /// XXH3-128 of its bytes.
    #[serde(default)]
    pub hash: String,
    /// The new code is the same bytes as the old (only the config changed, or a rebuild
    /// that changed nothing).
    #[serde(default)]
    pub same_bytes: bool,
}

impl SwapRecord {
    /// Which file was loaded, its hash, and whether it is the code that ran before.
    pub fn code(&self) -> String {
        if self.hash.is_empty() {
            return "a stage linked into the binary".into();
        }
        format!(
            "{} (xxh3 {}){}",
            self.library,
            &self.hash[..16.min(self.hash.len())],
            if self.same_bytes {
                ": the same bytes as the code it replaced"
            } else {
                ""
            }
        )
    }
}

impl core::fmt::Display for SwapRecord {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "tick {}: stage `{}` swapped: plugin {} → {} ({})",
            self.tick, self.stage, self.old_plugin, self.new_plugin, self.by
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_and_a_reply_round_trip_and_anything_else_is_none() {
        let r = SwapRequest {
            id: 7,
            stage: "detour".into(),
            plugin: "/abs/libdetour_slide.so".into(),
            config: Some("(gain: 300.0)".into()),
        };
        let back = SwapRequest::decode(&r.encode()).expect("a request");
        assert_eq!(
            (back.id, back.stage, back.plugin, back.config),
            (r.id, r.stage, r.plugin, r.config)
        );
        let record = SwapRecord {
            tick: 42,
            stage: "detour".into(),
            old_plugin: "detour_thesis".into(),
            new_plugin: "detour_slide".into(),
            by: "pliant swap".into(),
            library: String::new(),
            hash: String::new(),
            same_bytes: false,
        };
        for result in [Ok(record.clone()), Err("its ports differ".to_string())] {
            let reply = SwapReply { id: 9, result };
            let back = SwapReply::decode(&reply.encode()).expect("a reply");
            assert_eq!(back.id, 9);
            assert_eq!(back.result, reply.result);
        }
        assert!(SwapRequest::decode("(id: 1)").is_none());
        assert!(SwapReply::decode("not ron at all").is_none());
        assert_eq!(
            record.to_string(),
            "tick 42: stage `detour` swapped: plugin detour_thesis → detour_slide (pliant swap)"
        );
        assert_eq!(record.code(), "a stage linked into the binary");
    }
}
