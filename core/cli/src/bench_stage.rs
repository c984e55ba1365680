//! `pliant bench-stage STAGE IN.mcap [FILE]`: one stage fed the inputs a recording holds, in a
//! tight loop on this thread, no pipeline around it — its step time per tick (p50, p99, max,
//! mean; ns, the clock's own cost taken off) and the allocations a step makes (counted by the
//! allocator this binary puts in front of the C library's, which plugins' allocations go
//! through too). For in-tree and out-of-tree plugins alike: the stage is the one the pipeline
//! file (default: the recorded one) names, with its config.

use std::time::Instant;

use hdrhistogram::Histogram;
use pliant_runtime::frame::FrameLayout;
use pliant_sdk::abi::{InputSlot, OutputSlot, TickInfo};

use crate::recording::{Item, Overview, Reader};

/// What to measure.
pub struct StageBench {
    /// The stage (its name in the pipeline file).
    pub stage: String,
    /// The recording.
    pub input: String,
    /// The pipeline file (default: the one the recording names).
    pub file: Option<String>,
    /// Passes over the recorded ticks.
    pub rounds: u32,
    /// At most this many recorded ticks.
    pub ticks: Option<u64>,
}

/// Where one input of the stage is in the recording.
struct Source {
    group: String,
    offset: usize,
    size: usize,
    feedback: bool,
}

/// The clock's own cost [ns]: the median of back-to-back reads.
fn clock_floor_ns() -> u64 {
    let mut h = Histogram::<u64>::new_with_bounds(1, 1_000_000, 3).expect("bounds");
    for _ in 0..20_000 {
        let a = pliant_runtime::os::monotonic_ns();
        let b = pliant_runtime::os::monotonic_ns();
        let _ = h.record((b - a).max(1));
    }
    h.value_at_quantile(0.5)
}

/// Runs the measurement; the report.
pub fn run(b: &StageBench) -> Result<String, String> {
    if b.rounds == 0 || b.rounds > 1000 {
        return Err(format!("--rounds {}: write 1 to 1000", b.rounds));
    }
    let overview = Overview::of(&b.input).map_err(|e| e.to_string())?;
    let file = match &b.file {
        Some(f) => f.clone(),
        None => overview
            .metadata
            .get("pipeline_file")
            .cloned()
            .ok_or_else(|| format!("{} names no pipeline file: give one after it", b.input))?,
    };
    let mut f = pliant_runtime::config::PipelineFile::load(&file).map_err(|d| d.to_string())?;
    for line in overview
        .metadata
        .get("vars")
        .map(String::as_str)
        .unwrap_or("")
        .lines()
    {
        if let Some((k, v)) = line.split_once('=') {
            f.set_var(k, v);
        }
    }
    let plan =
        pliant_runtime::graph::Plan::build(f, &pliant_runtime::plugin::PluginSearch::from_env())
            .map_err(|d| d.to_string())?;
    let Some(planned) = plan.stages.iter().find(|s| s.name == b.stage) else {
        return Err(format!(
            "{file} has no stage `{}` (its stages: {})",
            b.stage,
            plan.stages
                .iter()
                .map(|s| s.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ));
    };
    // Each input's producer, in the recording's layouts.
    let layouts: Vec<(&String, &FrameLayout)> = overview
        .groups
        .iter()
        .map(|(g, o)| (g, &o.layout))
        .collect();
    let mut sources = Vec::new();
    for (w, port) in planned.inputs.iter().zip(&planned.plugin.inputs) {
        let qualified = format!("{}.{}", w.source_stage, w.source_port);
        let (group, slot) = layouts
            .iter()
            .find_map(|(g, l)| l.find(&qualified).map(|s| ((*g).clone(), s.clone())))
            .ok_or_else(|| {
                format!(
                    "{} holds no port `{qualified}` for the input `{}`",
                    b.input, w.port
                )
            })?;
        if slot.type_id != port.type_id || slot.size != port.size {
            return Err(format!(
                "`{qualified}` carries {} in the recording, and `{}` takes {}",
                slot.type_name,
                w.port,
                port.type_label()
            ));
        }
        sources.push(Source {
            group,
            offset: slot.offset,
            size: slot.size,
            feedback: w.feedback,
        });
    }
    // The inputs of every recorded tick, in one block each (what the loop reads).
    let stride: usize = sources
        .iter()
        .map(|s| s.size.div_ceil(8) * 8)
        .sum::<usize>()
        .max(8);
    let mut blocks: Vec<u64> = Vec::new();
    let mut seqs: Vec<u64> = Vec::new();
    let mut reader = Reader::open(&b.input).map_err(|e| e.to_string())?;
    let mut current: std::collections::BTreeMap<String, (u64, Vec<u8>)> = Default::default();
    let mut previous: std::collections::BTreeMap<String, Vec<u8>> = Default::default();
    let groups: Vec<String> = {
        let mut g: Vec<String> = sources.iter().map(|s| s.group.clone()).collect();
        g.sort();
        g.dedup();
        g
    };
    let limit = b.ticks.unwrap_or(u64::MAX);
    let mut emitted = 0u64;
    let mut emit = |current: &std::collections::BTreeMap<String, (u64, Vec<u8>)>,
                    previous: &std::collections::BTreeMap<String, Vec<u8>>,
                    seq: u64| {
        let mut block = vec![0u8; stride];
        let mut at = 0;
        for s in &sources {
            let frame = if s.feedback {
                previous.get(&s.group)
            } else {
                current.get(&s.group).map(|(_, f)| f)
            };
            if let Some(bytes) = frame.and_then(|f| f.get(s.offset..s.offset + s.size)) {
                block[at..at + s.size].copy_from_slice(bytes);
            }
            at += s.size.div_ceil(8) * 8;
        }
        blocks.extend(
            block
                .chunks(8)
                .map(|c| u64::from_ne_bytes(c.try_into().expect("8"))),
        );
        seqs.push(seq);
    };
    while let Some(item) = reader.next_item().map_err(|e| e.to_string())? {
        let Item::Frame { group, seq, data } = item else {
            continue;
        };
        if !groups.iter().any(|g| **g == *group) {
            continue;
        }
        if let Some((_, old)) = current.insert(group.to_string(), (seq, data)) {
            previous.insert(group.to_string(), old);
        }
        // A tick is complete when every needed group has reached it.
        if groups
            .iter()
            .all(|g| current.get(g).is_some_and(|(s, _)| *s >= seq))
        {
            emitted += 1;
            emit(&current, &previous, seq);
            if emitted >= limit {
                break;
            }
        }
    }
    drop(emit);
    let n = seqs.len();
    if n == 0 {
        return Err(format!(
            "{} holds no ticks with the inputs of `{}`",
            b.input, b.stage
        ));
    }
    let mut instance = plan.create_stage(planned).map_err(|d| d.to_string())?;
    let period_ns = (1e9 / plan.file.config.rate_hz).round() as u64;
    instance
        .start(&TickInfo::new(0, 0, period_ns, true))
        .map_err(|e| format!("stage `{}` did not start: {e:?}", b.stage))?;
    let mut outputs: Vec<Vec<u64>> = planned
        .plugin
        .outputs
        .iter()
        .map(|o| vec![0u64; o.size.div_ceil(8)])
        .collect();
    let mut out_slots: Vec<OutputSlot> = outputs
        .iter_mut()
        .map(|o| OutputSlot {
            data: o.as_mut_ptr().cast(),
            produced: 0,
            _pad: 0,
        })
        .collect();
    let mut in_slots: Vec<InputSlot> = sources
        .iter()
        .map(|_| InputSlot {
            data: core::ptr::null(),
            staleness: pliant_sdk::abi::NEVER_WRITTEN,
            _pad: 0,
        })
        .collect();
    let floor = clock_floor_ns();
    let mut steps = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).expect("bounds");
    let (mut errors, mut allocations, mut total_ns) = (0u64, 0u64, 0u64);
    let words = stride / 8;
    for round in 0..b.rounds {
        let pass0 = Instant::now();
        for (k, &recorded) in seqs.iter().enumerate() {
            let seq = recorded + u64::from(round) * (seqs.last().copied().unwrap_or(0) + 1);
            let block = &blocks[k * words..(k + 1) * words];
            let base = block.as_ptr().cast::<u8>();
            let mut at = 0;
            for (slot, s) in in_slots.iter_mut().zip(&sources) {
                // SAFETY: `at` lies within the block of `stride` bytes.
                let data = unsafe { base.add(at) };
                // SAFETY: every message starts with its header's u64 seq.
                let written = unsafe { core::ptr::read_unaligned(data.cast::<u64>()) };
                let written = written
                    + if written == 0 {
                        0
                    } else {
                        u64::from(round) * (seqs.last().copied().unwrap_or(0) + 1)
                    };
                slot.data = data.cast();
                slot.staleness = if written == 0 {
                    pliant_sdk::abi::NEVER_WRITTEN
                } else {
                    seq.saturating_sub(written).min(u64::from(u32::MAX - 1)) as u32
                };
                at += s.size.div_ceil(8) * 8;
            }
            for o in out_slots.iter_mut() {
                o.produced = 0;
            }
            let mut tick = TickInfo::new(seq, seq * period_ns, period_ns, true);
            crate::alloc_count::start();
            let t0 = pliant_runtime::os::monotonic_ns();
            // SAFETY: the slots point at messages of the ports' types and sizes (checked
            // against the recording's layout above) and at output buffers of their sizes.
            let r = unsafe { instance.step(&mut tick, &in_slots, &mut out_slots) };
            let t1 = pliant_runtime::os::monotonic_ns();
            allocations += crate::alloc_count::stop();
            let _ = steps.record((t1 - t0).saturating_sub(floor).max(1));
            if r.is_err() {
                errors += 1;
            }
        }
        total_ns += pass0.elapsed().as_nanos() as u64;
    }
    let _ = instance.stop(&TickInfo::new(0, 0, period_ns, true));
    let steps_run = n as u64 * u64::from(b.rounds);
    Ok(format!(
        "stage `{}` (plugin {} {}, {}) fed {n} recorded ticks of {} × {} rounds: {steps_run} steps, {errors} returned an error\nstep time [ns, the clock's own {floor} ns taken off]: p50 {}  p99 {}  p99.9 {}  max {}  mean {:.0}\nwhole passes: {:.0} ns a tick (inputs bound, step, timers)\nallocations: {} in {steps_run} steps ({:.3} a step)",
        b.stage,
        planned.plugin.name,
        planned.plugin.version,
        planned.plugin.library.display(),
        b.input,
        b.rounds,
        steps.value_at_quantile(0.5),
        steps.value_at_quantile(0.99),
        steps.value_at_quantile(0.999),
        steps.max(),
        steps.mean(),
        total_ns as f64 / steps_run as f64,
        allocations,
        allocations as f64 / steps_run as f64,
    ))
}
