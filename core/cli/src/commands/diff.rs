//! `pliant diff A.mcap B.mcap`: per port, the first tick where two recordings differ, how many
//! ticks differ and the largest difference of each field. The headers (tick, time of
//! validity) are not compared: two runs are the same when every port carries the same values
//! at the same tick. Exit 0 when identical.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use crate::encoding::numbers;
use crate::error::{CliError, Done};
use crate::recording::{Item, Reader, RecordingError};

/// `pliant diff`.
#[derive(clap::Args)]
pub struct DiffArgs {
    /// A recording (`pliant record`, `pliant run --record`, `pliant replay`).
    pub a: String,
    /// The other.
    pub b: String,
}

/// `pliant diff`: the comparison on stdout; exit 0 when the same, 1 when they differ, 2 when
/// a recording cannot be read.
pub fn run(a: &DiffArgs) -> Result<Done, CliError> {
    let (text, same) = diff(&a.a, &a.b)?;
    Ok(if same {
        Done::Said(text)
    } else {
        Done::Differ(text)
    })
}

/// How one port differs.
#[derive(Debug, Default)]
pub struct PortDiff {
    /// First tick at which it differs.
    pub first: Option<u64>,
    /// Ticks at which it differs (or is in one recording only).
    pub ticks: u64,
    /// Per field: the largest difference and its tick (infinite: a value against NaN).
    pub largest: BTreeMap<String, (f64, u64)>,
}

impl PortDiff {
    /// Compares the two messages of one tick (`None`: in one recording only).
    fn add(&mut self, seq: u64, a: Option<&serde_json::Value>, b: Option<&serde_json::Value>) {
        let differs = match (a, b) {
            (Some(va), Some(vb)) => {
                let (mut na, mut nb) = (Vec::new(), Vec::new());
                numbers(va, "", &mut na);
                numbers(vb, "", &mut nb);
                let nb: HashMap<String, f64> = nb.into_iter().collect();
                let mut any = false;
                let mut common = 0;
                for (field, x) in na.iter().filter(|(f, _)| !f.starts_with("header.")) {
                    // A field one message type has and the other not (another version of the
                    // message) is not a difference of values.
                    let Some(y) = nb.get(field) else { continue };
                    common += 1;
                    let delta = if x.is_nan() && y.is_nan() {
                        0.0
                    } else if x.is_nan() || y.is_nan() {
                        f64::INFINITY
                    } else {
                        (x - y).abs()
                    };
                    if delta > 0.0 {
                        any = true;
                        let e = self.largest.entry(field.clone()).or_insert((0.0, seq));
                        if delta > e.0 {
                            *e = (delta, seq);
                        }
                    }
                }
                any || common == 0
            }
            _ => true,
        };
        if differs {
            self.first.get_or_insert(seq);
            self.ticks += 1;
        }
    }
}

/// Values of one key (a port's topic, a group's frames) from both recordings, waiting for
/// their counterpart at the same tick. Each recording numbers a key's ticks in increasing
/// order, so a tick older than the other side's newest never gets one.
struct Pairing<T> {
    waiting: [std::collections::VecDeque<(u64, T)>; 2],
}

impl<T> Default for Pairing<T> {
    fn default() -> Self {
        Pairing {
            waiting: Default::default(),
        }
    }
}

impl<T> Pairing<T> {
    /// Adds `value` at `seq` from side `side` (0: A, 1: B); `pair` gets every tick decided:
    /// both values, or one side's alone.
    fn add(
        &mut self,
        side: usize,
        seq: u64,
        value: T,
        mut pair: impl FnMut(u64, Option<&T>, Option<&T>),
    ) {
        let other = 1 - side;
        while let Some((s, _)) = self.waiting[other].front() {
            if *s >= seq {
                break;
            }
            let (s, v) = self.waiting[other].pop_front().expect("there");
            if other == 0 {
                pair(s, Some(&v), None)
            } else {
                pair(s, None, Some(&v))
            }
        }
        if self.waiting[other].front().is_some_and(|(s, _)| *s == seq) {
            let (_, v) = self.waiting[other].pop_front().expect("there");
            if side == 0 {
                pair(seq, Some(&value), Some(&v))
            } else {
                pair(seq, Some(&v), Some(&value))
            }
        } else {
            self.waiting[side].push_back((seq, value));
        }
    }

    /// What never found a counterpart.
    fn finish(&mut self, mut pair: impl FnMut(u64, Option<&T>, Option<&T>)) {
        for (s, v) in self.waiting[0].drain(..) {
            pair(s, Some(&v), None);
        }
        for (s, v) in self.waiting[1].drain(..) {
            pair(s, None, Some(&v));
        }
    }
}

/// How one group's frames compare.
#[derive(Default)]
struct FrameComparison {
    layouts: [Option<u64>; 2],
    frames: [u64; 2],
    first_differing: Option<u64>,
    pairing: Pairing<Vec<u8>>,
}

/// Both recordings, read side by side.
struct Comparison {
    metadata: [BTreeMap<String, String>; 2],
    ports: BTreeMap<Arc<str>, (Pairing<serde_json::Value>, PortDiff, [bool; 2])>,
    groups: BTreeMap<Arc<str>, FrameComparison>,
}

impl Comparison {
    fn take(&mut self, side: usize, item: Item) {
        match item {
            Item::Metadata(m) => self.metadata[side] = m,
            Item::Layout { group, layout } => {
                self.groups.entry(group).or_default().layouts[side] = Some(layout.hash);
            }
            Item::Frame { group, seq, data } => {
                let g = self.groups.entry(group).or_default();
                g.frames[side] += 1;
                let first = &mut g.first_differing;
                g.pairing.add(side, seq, data, |s, a, b| {
                    if let (Some(a), Some(b)) = (a, b)
                        && a != b
                    {
                        first.get_or_insert(s);
                    }
                });
            }
            Item::Port { topic, seq, value } => {
                let (pairing, diff, seen) = self.ports.entry(topic).or_default();
                seen[side] = true;
                pairing.add(side, seq, value, |s, a, b| diff.add(s, a, b));
            }
        }
    }
}

/// The tick an item belongs to (metadata and layouts: before every tick).
fn tick_of(item: &Item) -> u64 {
    match item {
        Item::Frame { seq, .. } | Item::Port { seq, .. } => *seq,
        Item::Metadata(_) | Item::Layout { .. } => 0,
    }
}

/// Reads both recordings side by side (the one behind in ticks first), so what waits for its
/// counterpart stays a few ticks' worth whatever the length.
fn compare(a: &str, b: &str) -> Result<Comparison, RecordingError> {
    let mut readers = [Reader::open(a)?, Reader::open(b)?];
    let mut c = Comparison {
        metadata: Default::default(),
        ports: BTreeMap::new(),
        groups: BTreeMap::new(),
    };
    let mut at = [0u64; 2];
    let mut open = [true, true];
    while open[0] || open[1] {
        let side = match (open[0], open[1]) {
            (true, true) => usize::from(at[1] < at[0]),
            (true, false) => 0,
            _ => 1,
        };
        match readers[side].next_item()? {
            Some(item) => {
                at[side] = at[side].max(tick_of(&item));
                c.take(side, item);
            }
            None => open[side] = false,
        }
    }
    for (pairing, diff, _) in c.ports.values_mut() {
        pairing.finish(|s, x, y| diff.add(s, x, y));
    }
    for g in c.groups.values_mut() {
        g.pairing.finish(|_, _, _| {});
    }
    for (side, r) in readers.iter().enumerate() {
        if c.groups.values().all(|g| g.frames[side] == 0) {
            return Err(RecordingError::NotPliant(format!(
                "{} holds no pliant frames: record it with `pliant record` or `pliant run --record`",
                r.path()
            )));
        }
        if r.cut_short {
            eprintln!(
                "note: {} ends early (a recorder stopped outright): compared up to its last whole chunk",
                r.path()
            );
        }
    }
    Ok(c)
}

/// `pliant diff`: the report, and whether the recordings are the same.
pub fn diff(a: &str, b: &str) -> Result<(String, bool), RecordingError> {
    let c = compare(a, b)?;
    let ports = c.ports.len();
    let ticks = c
        .groups
        .values()
        .map(|g| g.frames[0].max(g.frames[1]))
        .max()
        .unwrap_or(0);
    let mut notes = String::new();
    let name = |side: usize| {
        c.metadata[side]
            .get("pipeline")
            .cloned()
            .unwrap_or_default()
    };
    if name(0) != name(1) {
        notes.push_str(&format!(
            "the recordings are of different pipelines: `{}` in {a}, `{}` in {b}; their ports are compared by name\n",
            name(0),
            name(1)
        ));
    } else if c.groups.values().any(|g| g.layouts[0] != g.layouts[1]) {
        notes.push_str(&format!(
            "the pipeline `{}` has other ports or types in {a} than in {b} (its layouts differ); ports are compared by name\n",
            name(0)
        ));
    }
    let only = |side: usize| {
        c.ports
            .values()
            .filter(|(_, _, seen)| seen[side] && !seen[1 - side])
            .count()
    };
    if only(0) + only(1) > 0 {
        notes.push_str(&format!(
            "{} port{} only in {a}, {} only in {b}\n",
            only(0),
            if only(0) == 1 { "" } else { "s" },
            only(1)
        ));
    }
    let diffs: Vec<(&Arc<str>, &PortDiff)> = c
        .ports
        .iter()
        .filter(|(_, (_, d, _))| d.ticks > 0)
        .map(|(t, (_, d, _))| (t, d))
        .collect();
    if diffs.is_empty() {
        return Ok((
            format!(
                "{notes}identical: {ports} ports over {ticks} ticks carry the same values in {a} and {b}\n{}",
                frames(&c)
            ),
            true,
        ));
    }
    let mut order = diffs;
    order.sort_by_key(|(t, d)| (d.first, (*t).clone()));
    let mut text = format!(
        "{notes}{} of {ports} ports differ between {a} and {b} (first to differ first):\n{:<24} {:>12} {:>10}  largest difference (field: value at tick)\n",
        order.len(),
        "port",
        "first tick",
        "ticks"
    );
    for (topic, d) in order {
        let mut fields: Vec<(&String, &(f64, u64))> = d.largest.iter().collect();
        fields.sort_by(|x, y| y.1.0.total_cmp(&x.1.0));
        let shown: Vec<String> = fields
            .iter()
            .take(4)
            .map(|(f, (v, t))| format!("{f}: {} at {t}", amount(*v)))
            .collect();
        let more = fields.len().saturating_sub(4);
        text.push_str(&format!(
            "{:<24} {:>12} {:>10}  {}{}\n",
            &**topic,
            d.first.map_or("-".into(), |t| t.to_string()),
            d.ticks,
            if shown.is_empty() {
                "present in one recording only".to_string()
            } else {
                shown.join(", ")
            },
            if more > 0 {
                format!(" (+{more} fields)")
            } else {
                String::new()
            }
        ));
    }
    Ok((text, false))
}

/// A difference for people: plain where that reads well, else with an exponent.
fn amount(v: f64) -> String {
    if v.is_infinite() {
        "a number against NaN".into()
    } else if v.fract() == 0.0 && v < 1e15 {
        format!("{v:.0}")
    } else if (1e-3..1e4).contains(&v) {
        format!("{v:.4}")
    } else {
        format!("{v:.3e}")
    }
}

/// Whether each group's frames are the same bytes (headers and all) in both recordings.
fn frames(c: &Comparison) -> String {
    c.groups
        .iter()
        .map(|(group, g)| {
            let [fa, fb] = g.frames;
            match g.layouts {
                _ if fb == 0 => format!("frames of group `{group}`: in the first recording only"),
                _ if fa == 0 => format!("frames of group `{group}`: in the second recording only"),
                [Some(x), Some(y)] if x == y => match g.first_differing {
                    None if fa == fb => {
                        format!("frames of group `{group}`: byte-identical ({fa} frames)")
                    }
                    None => format!(
                        "frames of group `{group}`: the same bytes, {fa} against {fb} frames"
                    ),
                    Some(t) => format!(
                        "frames of group `{group}`: bytes differ from tick {t} (headers or unused bytes)"
                    ),
                },
                _ => format!("frames of group `{group}`: other layouts"),
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}
