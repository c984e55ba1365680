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

/// `pliant bench-stage`.
#[derive(clap::Args)]
pub struct BenchStageArgs {
    /// The stage, by its name in the pipeline file (e.g. `admittance`).
    pub stage: String,
    /// The recording (`pliant run --record`, `pliant record`).
    pub input: String,
    /// The pipeline file whose stage (plugin and config) is measured (default: the one the
    /// recording names); a stage of your own in a copy of it is measured the same way.
    pub file: Option<String>,
    /// Passes over the recorded ticks (1…1000).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub rounds: u32,
    /// At most this many recorded ticks.
    #[arg(long)]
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

/// The inputs of every recorded tick: one block of the ports' messages each (what the loop
/// reads), and per tick and input its staleness, computed once from the messages' headers.
struct RecordedInputs {
    /// Bytes of a block (the inputs, each 8-aligned).
    stride: usize,
    blocks: Vec<u64>,
    seqs: Vec<u64>,
    staleness: Vec<u32>,
}

/// Runs the measurement; the report.
pub fn run(b: &BenchStageArgs) -> Result<crate::error::Done, crate::error::CliError> {
    bench(b).map(crate::error::Done::Said)
}

fn bench(b: &BenchStageArgs) -> Result<String, crate::error::CliError> {
    let overview = Overview::of(&b.input)?;
    let plan = recorded_plan(b, &overview)?;
    let Some(planned) = plan.stages.iter().find(|s| s.name == b.stage) else {
        return Err(crate::error::CliError::Failed(format!(
            "{} has no stage `{}` (its stages: {})",
            plan.file.path,
            b.stage,
            plan.stages
                .iter()
                .map(|s| s.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )));
    };
    let sources = sources_of(b, planned, &overview)?;
    let recorded = load_inputs(b, &sources)?;
    let n = recorded.seqs.len();
    let period_ns = (1e9 / plan.file.config.rate_hz).round() as u64;
    let mut instance = plan.create_stage(planned)?;
    instance
        .start(&TickInfo::new(0, 0, period_ns, true))
        .map_err(|e| format!("stage `{}` did not start: {e:?}", b.stage))?;
    let floor = clock_floor_ns();
    let m = measure(
        &mut instance,
        planned,
        &sources,
        &recorded,
        b.rounds,
        period_ns,
        floor,
    );
    let _ = instance.stop(&TickInfo::new(0, 0, period_ns, true));
    let steps_run = n as u64 * u64::from(b.rounds);
    Ok(format!(
        "stage `{}` (plugin {} {}, {}) fed {n} recorded ticks of {} × {} rounds: {steps_run} steps, {} returned an error\nstep time [ns, the clock's own {floor} ns taken off]: p50 {}  p99 {}  p99.9 {}  max {}  mean {:.0}\nwhole passes: {:.0} ns a tick (inputs bound, step, timers)\nallocations: {} in {steps_run} steps ({:.3} a step)",
        b.stage,
        planned.plugin.name,
        planned.plugin.version,
        planned.plugin.library.display(),
        b.input,
        b.rounds,
        m.errors,
        m.steps.value_at_quantile(0.5),
        m.steps.value_at_quantile(0.99),
        m.steps.value_at_quantile(0.999),
        m.steps.max(),
        m.steps.mean(),
        m.total_ns as f64 / steps_run as f64,
        m.allocations,
        m.allocations as f64 / steps_run as f64,
    ))
}

/// The pipeline the stage is measured in: the file given, or the recorded one, with the
/// recorded variables.
fn recorded_plan(
    b: &BenchStageArgs,
    overview: &Overview,
) -> Result<pliant_runtime::graph::Plan, crate::error::CliError> {
    let file = match &b.file {
        Some(f) => f.clone(),
        None => overview
            .metadata
            .get("pipeline_file")
            .cloned()
            .ok_or_else(|| format!("{} names no pipeline file: give one after it", b.input))?,
    };
    let mut f = pliant_runtime::config::PipelineFile::load(&file)?;
    let vars = overview
        .metadata
        .get("vars")
        .map(String::as_str)
        .unwrap_or("");
    for (k, v) in vars.lines().filter_map(|l| l.split_once('=')) {
        f.set_var(k, v);
    }
    Ok(pliant_runtime::graph::Plan::build(
        f,
        &pliant_runtime::plugin::PluginSearch::from_env(),
    )?)
}

/// Where each input of the stage is in the recording (its producer's slot), checked to carry
/// the port's type.
fn sources_of(
    b: &BenchStageArgs,
    planned: &pliant_runtime::graph::PlannedStage,
    overview: &Overview,
) -> Result<Vec<Source>, String> {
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
    Ok(sources)
}

/// Reads the recording once: per tick (every needed group at it), the inputs' messages —
/// this tick's, or the previous frame's for a feedback edge — and their staleness.
fn load_inputs(b: &BenchStageArgs, sources: &[Source]) -> Result<RecordedInputs, String> {
    use std::collections::BTreeMap;
    let stride = sources
        .iter()
        .map(|s| s.size.div_ceil(8) * 8)
        .sum::<usize>()
        .max(8);
    let mut r = RecordedInputs {
        stride,
        blocks: Vec::new(),
        seqs: Vec::new(),
        staleness: Vec::new(),
    };
    let mut groups: Vec<String> = sources.iter().map(|s| s.group.clone()).collect();
    groups.sort();
    groups.dedup();
    let mut current: BTreeMap<String, (u64, Vec<u8>)> = BTreeMap::new();
    let mut previous: BTreeMap<String, Vec<u8>> = BTreeMap::new();
    let limit = b.ticks.unwrap_or(u64::MAX);
    let mut reader = Reader::open(&b.input).map_err(|e| e.to_string())?;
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
        if !groups
            .iter()
            .all(|g| current.get(g).is_some_and(|(s, _)| *s >= seq))
        {
            continue;
        }
        let mut block = vec![0u8; stride];
        let mut at = 0;
        for s in sources {
            let frame = if s.feedback {
                previous.get(&s.group)
            } else {
                current.get(&s.group).map(|(_, f)| f)
            };
            let bytes = frame.and_then(|f| f.get(s.offset..s.offset + s.size));
            if let Some(bytes) = bytes {
                block[at..at + s.size].copy_from_slice(bytes);
            }
            // Every message starts with its header's seq; 0: never written.
            let written = u64::from_ne_bytes(block[at..at + 8].try_into().expect("8 bytes"));
            r.staleness.push(if written == 0 {
                pliant_sdk::abi::NEVER_WRITTEN
            } else {
                seq.saturating_sub(written).min(u64::from(u32::MAX - 1)) as u32
            });
            at += s.size.div_ceil(8) * 8;
        }
        r.blocks.extend(
            block
                .chunks(8)
                .map(|c| u64::from_ne_bytes(c.try_into().expect("8"))),
        );
        r.seqs.push(seq);
        if r.seqs.len() as u64 >= limit {
            break;
        }
    }
    if r.seqs.is_empty() {
        return Err(format!(
            "{} holds no ticks with the inputs of `{}`",
            b.input, b.stage
        ));
    }
    Ok(r)
}

/// What the loop measured.
struct Measured {
    steps: Histogram<u64>,
    errors: u64,
    allocations: u64,
    total_ns: u64,
}

/// Steps the stage on every recorded tick, `rounds` times, timing each step and counting
/// its allocations. Ticks go on numbering across rounds; each input keeps its recorded age.
fn measure(
    instance: &mut pliant_runtime::plugin::StageInstance,
    planned: &pliant_runtime::graph::PlannedStage,
    sources: &[Source],
    recorded: &RecordedInputs,
    rounds: u32,
    period_ns: u64,
    floor: u64,
) -> Measured {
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
    let mut m = Measured {
        steps: Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("bounds"),
        errors: 0,
        allocations: 0,
        total_ns: 0,
    };
    let words = recorded.stride / 8;
    let span = recorded.seqs.last().copied().unwrap_or(0) + 1;
    for round in 0..u64::from(rounds) {
        let pass0 = Instant::now();
        for (k, &recorded_seq) in recorded.seqs.iter().enumerate() {
            let base = recorded.blocks[k * words..(k + 1) * words]
                .as_ptr()
                .cast::<u8>();
            let mut at = 0;
            for (i, (slot, s)) in in_slots.iter_mut().zip(sources).enumerate() {
                // SAFETY: `at` lies within the block of `stride` bytes.
                slot.data = unsafe { base.add(at) }.cast();
                slot.staleness = recorded.staleness[k * sources.len() + i];
                at += s.size.div_ceil(8) * 8;
            }
            for o in out_slots.iter_mut() {
                o.produced = 0;
            }
            let seq = recorded_seq + round * span;
            let mut tick = TickInfo::new(seq, seq * period_ns, period_ns, true);
            crate::alloc_count::start();
            let t0 = pliant_runtime::os::monotonic_ns();
            // SAFETY: the slots point at messages of the ports' types and sizes (checked
            // against the recording's layout) and at output buffers of their sizes.
            let r = unsafe { instance.step(&mut tick, &in_slots, &mut out_slots) };
            let t1 = pliant_runtime::os::monotonic_ns();
            m.allocations += crate::alloc_count::stop();
            let _ = m.steps.record((t1 - t0).saturating_sub(floor).max(1));
            if r.is_err() {
                m.errors += 1;
            }
        }
        m.total_ns += pass0.elapsed().as_nanos() as u64;
    }
    m
}
