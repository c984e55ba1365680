//! Reading what `pliant record` wrote (record.rs): the metadata, the layouts and exact frames
//! of each group, and every port's messages as JSON. `pliant diff` and `pliant replay` read
//! recordings through it.

use std::collections::BTreeMap;

use pliant_runtime::frame::FrameLayout;

use crate::record::{FRAME_ENCODING, METADATA};

/// A recording, read whole.
pub struct Recording {
    /// The `pliant` metadata record (pipeline text, layouts, plugins, rate).
    pub metadata: BTreeMap<String, String>,
    /// Per group: its layout and its frames by tick.
    pub groups: BTreeMap<String, (FrameLayout, BTreeMap<u64, Vec<u8>>)>,
    /// Per port topic (`/stage/port`): its messages by tick, as JSON.
    pub ports: BTreeMap<String, BTreeMap<u64, serde_json::Value>>,
}

impl Recording {
    /// Reads `path`: an MCAP file of `pliant record`. A file cut short (a recorder killed
    /// outright) is read up to its last whole chunk.
    pub fn read(path: &str) -> Result<Recording, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("cannot read {path}: {e}"))?;
        let mut metadata = BTreeMap::new();
        let flat = mcap::read::ChunkFlattener::new_with_options(
            &bytes,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .map_err(|e| format!("{path} is not an MCAP file: {e}"))?;
        for record in flat {
            match record {
                Ok(mcap::records::Record::Metadata(m)) if m.name == METADATA => {
                    metadata = m.metadata
                }
                Ok(_) => {}
                Err(_) => break, // the end of a file cut short
            }
        }
        let mut groups: BTreeMap<String, (FrameLayout, BTreeMap<u64, Vec<u8>>)> = BTreeMap::new();
        let mut ports: BTreeMap<String, BTreeMap<u64, serde_json::Value>> = BTreeMap::new();
        let stream = mcap::MessageStream::new_with_options(
            &bytes,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .map_err(|e| format!("{path} is not an MCAP file: {e}"))?;
        for message in stream {
            let Ok(m) = message else { break };
            let ch = &m.channel;
            if ch.message_encoding == FRAME_ENCODING {
                let group = ch.metadata.get("group").cloned().unwrap_or_default();
                if !groups.contains_key(&group) {
                    let schema = ch.schema.as_ref().ok_or_else(|| {
                        format!("{path}: frame channel {} has no layout", ch.topic)
                    })?;
                    let text = std::str::from_utf8(&schema.data)
                        .map_err(|_| format!("{path}: the layout of {} is not text", ch.topic))?;
                    let layout: FrameLayout = ron::from_str(text)
                        .map_err(|e| format!("{path}: the layout of {}: {e}", ch.topic))?;
                    groups.insert(group.clone(), (layout, BTreeMap::new()));
                }
                let seq = pliant_runtime::frame::FrameHeader::read(&m.data).seq;
                groups
                    .get_mut(&group)
                    .expect("inserted")
                    .1
                    .insert(seq, m.data.into_owned());
            } else if ch.message_encoding == "json" {
                let Ok(v) = serde_json::from_slice::<serde_json::Value>(&m.data) else {
                    continue;
                };
                let seq = v["header"]["seq"].as_u64().unwrap_or(u64::from(m.sequence));
                ports.entry(ch.topic.clone()).or_default().insert(seq, v);
            }
        }
        if groups.is_empty() {
            return Err(format!(
                "{path} holds no pliant frames: record it with `pliant record` or `pliant run --record`"
            ));
        }
        Ok(Recording {
            metadata,
            groups,
            ports,
        })
    }
}
