//! `pliant diff A.mcap B.mcap`: per port, the first tick where two recordings differ, how many
//! ticks differ and the largest difference of each field. The headers (tick, time of
//! validity) are not compared: two runs are the same when every port carries the same values
//! at the same tick. Exit 0 when identical.

use std::collections::{BTreeMap, BTreeSet};

use crate::encoding::numbers;
use crate::recording::Recording;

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

/// Every port of either recording that differs, by topic.
pub fn compare(a: &Recording, b: &Recording) -> BTreeMap<String, PortDiff> {
    let topics: BTreeSet<&String> = a.ports.keys().chain(b.ports.keys()).collect();
    let empty = BTreeMap::new();
    let mut out = BTreeMap::new();
    for topic in topics {
        let (ma, mb) = (
            a.ports.get(topic).unwrap_or(&empty),
            b.ports.get(topic).unwrap_or(&empty),
        );
        let ticks: BTreeSet<&u64> = ma.keys().chain(mb.keys()).collect();
        let mut d = PortDiff::default();
        for &seq in ticks {
            let differs = match (ma.get(&seq), mb.get(&seq)) {
                (Some(va), Some(vb)) => {
                    let (mut na, mut nb) = (Vec::new(), Vec::new());
                    numbers(va, "", &mut na);
                    numbers(vb, "", &mut nb);
                    let nb: BTreeMap<String, f64> = nb.into_iter().collect();
                    let mut any = false;
                    let mut common = 0;
                    for (field, x) in na.iter().filter(|(f, _)| !f.starts_with("header.")) {
                        // A field one message type has and the other not (another version
                        // of the message) is not a difference of values.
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
                            let e = d.largest.entry(field.clone()).or_insert((0.0, seq));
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
                d.first.get_or_insert(seq);
                d.ticks += 1;
            }
        }
        if d.ticks > 0 {
            out.insert(topic.clone(), d);
        }
    }
    out
}

/// `pliant diff`: the report, and whether the recordings are the same.
pub fn diff(a: &str, b: &str) -> Result<(String, bool), String> {
    let (ra, rb) = (Recording::read(a)?, Recording::read(b)?);
    let diffs = compare(&ra, &rb);
    let ports = ra.ports.len().max(rb.ports.len());
    let ticks = |r: &Recording| r.groups.values().map(|(_, f)| f.len()).max().unwrap_or(0);
    if diffs.is_empty() {
        return Ok((
            format!(
                "identical: {ports} ports over {} ticks carry the same values in {a} and {b}\n{}",
                ticks(&ra),
                frames(&ra, &rb)
            ),
            true,
        ));
    }
    let mut order: Vec<(&String, &PortDiff)> = diffs.iter().collect();
    order.sort_by_key(|(t, d)| (d.first, (*t).clone()));
    let mut text = format!(
        "{} of {ports} ports differ between {a} and {b} (first to differ first):\n{:<24} {:>12} {:>10}  largest difference (field: value at tick)\n",
        diffs.len(),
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
            "{topic:<24} {:>12} {:>10}  {}{}\n",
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
fn frames(a: &Recording, b: &Recording) -> String {
    a.groups
        .iter()
        .map(|(group, (la, fa))| match b.groups.get(group) {
            Some((lb, fb)) if la.hash == lb.hash => {
                match fa.iter().zip(fb.iter()).find(|((_, x), (_, y))| x != y) {
                    None if fa.len() == fb.len() => {
                        format!("frames of group `{group}`: byte-identical ({} frames)", fa.len())
                    }
                    None => format!(
                        "frames of group `{group}`: the same bytes, {} against {} frames",
                        fa.len(),
                        fb.len()
                    ),
                    Some(((t, _), _)) => {
                        format!("frames of group `{group}`: bytes differ from tick {t} (headers or unused bytes)")
                    }
                }
            }
            Some(_) => format!("frames of group `{group}`: other layouts"),
            None => format!("frames of group `{group}`: in {} only", "the first recording"),
        })
        .collect::<Vec<_>>()
        .join("\n")
}
