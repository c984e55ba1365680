//! The runtime with real plugins: misbehaving stages, staleness, feedback, determinism.

use std::cell::RefCell;
use std::rc::Rc;

use pliant_runtime::frame::FrameLayout;
use pliant_runtime::scheduler::{self, Summary, TickObserver};
use pliant_sdk::Probe;
use pliant_tests::IpcPrefix;

/// Records, per tick, the header seq and values of every port.
#[derive(Default)]
struct Recorder {
    /// ticks[k][port] = (seq of the writer, value[0])
    ticks: Vec<Vec<(u64, f64)>>,
    names: Vec<String>,
    raw: Vec<Vec<u8>>,
}

struct Shared(Rc<RefCell<Recorder>>);

impl TickObserver for Shared {
    fn observe(&mut self, layout: &FrameLayout, frame: &[u8]) {
        let mut r = self.0.borrow_mut();
        if r.names.is_empty() {
            r.names = layout.slots.iter().map(|s| s.qualified()).collect();
        }
        let row = layout
            .slots
            .iter()
            .map(|s| {
                let p: Probe = s.read(frame).expect("a Probe port");
                (p.header.seq, p.value[0])
            })
            .collect();
        r.ticks.push(row);
        r.raw.push(frame.to_vec());
    }
}

impl Recorder {
    fn port(&self, name: &str) -> usize {
        self.names
            .iter()
            .position(|n| n == name)
            .unwrap_or_else(|| panic!("no port {name} in {:?}", self.names))
    }
    /// (seq, value) of `port` after tick `t` (1-based).
    fn at(&self, t: usize, port: &str) -> (u64, f64) {
        self.ticks[t - 1][self.port(port)]
    }
}

fn run_text(text: &str, ticks: u64) -> (Summary, Rc<RefCell<Recorder>>) {
    let prefix = IpcPrefix::new();
    let dir = std::env::temp_dir().join(format!("pliant-rt-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("pipeline.ron");
    std::fs::write(&path, text).unwrap();
    let (plan, stages) =
        pliant_runtime::check(path.to_str().unwrap()).unwrap_or_else(|d| panic!("{d}"));
    let rec = Rc::new(RefCell::new(Recorder::default()));
    let mut options = prefix.run_options();
    options.max_ticks = Some(ticks);
    options.observers.push(Box::new(Shared(rec.clone())));
    let summary = scheduler::run(&plan, stages, options).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    drop(prefix);
    (summary, rec)
}

fn pipeline(name: &str, fault: &str) -> String {
    format!(
        r#"Pipeline(
    name: "{name}",
    clock: Simulated,
    stages: [
        Stage(name: "source", plugin: "probe_source", config: (amplitude: 1.0, frequency_hz: 3.0)),
        Stage(name: "flaky", plugin: "fault_stage", config: (fault: {fault}), inputs: {{"input": "source.sample"}}),
        Stage(name: "after", plugin: "probe_relay", inputs: {{"input": "flaky.output"}}),
        Stage(name: "healthy", plugin: "probe_relay", config: (gain: 2.0), inputs: {{"input": "source.sample"}}),
    ],
)"#
    )
}

#[test]
fn a_panic_in_step_is_reported_by_name_and_the_rest_keeps_running() {
    let (summary, rec) = run_text(&pipeline("panic_step", "PanicAtTick(10)"), 50);
    let rec = rec.borrow();
    assert_eq!(summary.ticks, 50);
    let flaky = summary.stages.iter().find(|s| s.name == "flaky").unwrap();
    assert_eq!(flaky.panicked_at, Some(10));
    assert!(
        summary.events.iter().any(
            |e| e.contains("stage `flaky` (plugin fault_stage) panicked at")
                && e.contains("told to panic at tick 10")
        ),
        "{:?}",
        summary.events
    );
    // Its output froze at tick 9 and is stale from then on; so is what depends on it.
    assert_eq!(rec.at(9, "flaky.output").0, 9);
    assert_eq!(rec.at(50, "flaky.output").0, 9);
    assert_eq!(rec.at(50, "after.output").0, 9);
    // Independent stages keep running.
    assert_eq!(rec.at(50, "healthy.output").0, 50);
    assert_eq!(
        summary
            .stages
            .iter()
            .find(|s| s.name == "healthy")
            .unwrap()
            .steps,
        50
    );
}

#[test]
fn an_error_in_step_makes_that_ticks_outputs_stale() {
    let (summary, rec) = run_text(&pipeline("error_step", "ErrorAtTick(5)"), 8);
    let rec = rec.borrow();
    assert_eq!(rec.at(4, "flaky.output").0, 4);
    assert_eq!(
        rec.at(5, "flaky.output").0,
        4,
        "a failed stage's output must stay at the last good tick"
    );
    assert_eq!(
        rec.at(5, "after.output").0,
        4,
        "a stale input gives a stale output downstream"
    );
    assert_eq!(
        rec.at(6, "flaky.output").0,
        6,
        "the stage recovers on the next tick"
    );
    let flaky = summary.stages.iter().find(|s| s.name == "flaky").unwrap();
    assert_eq!((flaky.errors, flaky.panicked_at), (1, None));
    assert!(
        summary.events[0].starts_with(
            "tick 5: stage `flaky` (plugin fault_stage) failed: told to fail at tick 5"
        ),
        "{:?}",
        summary.events
    );
}

#[test]
fn a_failing_stage_cannot_leave_garbage_in_its_outputs() {
    let (_, rec) = run_text(&pipeline("scribble", "ScribbleThenError(5)"), 6);
    let rec = rec.borrow();
    let (seq, value) = rec.at(5, "flaky.output");
    assert_eq!(seq, 4);
    assert!(
        value.is_finite(),
        "the NaN the stage wrote before failing must be withdrawn"
    );
    assert_eq!(value, rec.at(4, "flaky.output").1);
}

#[test]
fn a_feedback_edge_reads_the_previous_tick() {
    let text = r#"Pipeline(
    name: "feedback",
    clock: Simulated,
    stages: [
        Stage(name: "late", plugin: "probe_relay", feedback: {"input": "source.sample"}),
        Stage(name: "source", plugin: "probe_source", config: (frequency_hz: 7.0)),
    ],
)"#;
    let (_, rec) = run_text(text, 20);
    let rec = rec.borrow();
    assert_eq!(
        rec.at(1, "late.output").0,
        0,
        "nothing to read on the first tick"
    );
    for t in 2..=20 {
        assert_eq!(rec.at(t, "late.output").1, rec.at(t - 1, "source.sample").1);
        assert_eq!(rec.at(t, "late.output").0, t as u64);
    }
}

#[test]
fn the_simulated_clock_is_bit_for_bit_deterministic() {
    let (_, a) = run_text(&pipeline("det_a", "ErrorAtTick(7)"), 200);
    let (_, b) = run_text(&pipeline("det_a", "ErrorAtTick(7)"), 200);
    assert_eq!(a.borrow().raw, b.borrow().raw);
    // Simulated time: tick k is valid at k / rate.
    let frame = &a.borrow().raw[99];
    assert_eq!(pliant_runtime::frame::message_seq(frame, 16), 100);
    assert_eq!(
        pliant_runtime::frame::message_seq(frame, 24),
        100 * 1_000_000
    );
}

#[test]
fn stages_run_in_wiring_order_whatever_the_file_order() {
    let text = r#"Pipeline(
    name: "order",
    clock: Simulated,
    stages: [
        Stage(name: "c", plugin: "probe_relay", inputs: {"input": "b.output"}),
        Stage(name: "b", plugin: "probe_relay", inputs: {"input": "a.sample"}),
        Stage(name: "a", plugin: "probe_source"),
    ],
)"#;
    let (summary, rec) = run_text(text, 3);
    let order: Vec<&str> = summary.stages.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(order, ["a", "b", "c"]);
    assert_eq!(
        rec.borrow().at(1, "c.output").0,
        1,
        "the whole chain is fresh within one tick"
    );
}

/// Builds the plan of `text` (written to a temporary file).
fn plan_of(text: &str) -> pliant_runtime::graph::Plan {
    let dir = std::env::temp_dir().join(format!("pliant-plan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("{:x}.ron", text.len()));
    std::fs::write(&path, text).unwrap();
    let (plan, _) = pliant_runtime::check(path.to_str().unwrap()).unwrap_or_else(|d| panic!("{d}"));
    std::fs::remove_file(&path).ok();
    plan
}

fn chain_in_processes(placement: &str) -> String {
    format!(
        r#"Pipeline(
    name: "placed",
    {placement}
    stages: [
        Stage(name: "a", plugin: "probe_source"),
        Stage(name: "b", plugin: "probe_relay", inputs: {{"input": "a.sample"}}),
        Stage(name: "c", plugin: "probe_relay", inputs: {{"input": "b.output"}}),
        Stage(name: "d", plugin: "probe_relay", inputs: {{"input": "c.output"}}),
    ],
    groups: [
        Group(name: "pb", stages: ["b"]),
        Group(name: "pc", stages: ["c"], cpu: Some(0)),
        Group(name: "pd", stages: ["d"], wait: Some(Spin)),
    ],
)"#
    )
}

#[test]
fn blocking_groups_share_one_cpu_unless_told_otherwise() {
    use pliant_runtime::config::WaitStrategy::{Sleep, Spin};
    use pliant_runtime::graph::Pinning;
    let plan = plan_of(&chain_in_processes(""));
    assert_eq!(
        plan.group_pinning(0, Sleep),
        Pinning::LastAllowedCpu,
        "the clock group is pinned by default"
    );
    assert_eq!(
        plan.group_pinning(1, Sleep),
        Pinning::LastAllowedCpu,
        "a chain shares one CPU"
    );
    assert_eq!(
        plan.group_pinning(2, Sleep),
        Pinning::Cpu(0),
        "a group's own cpu wins"
    );
    assert_eq!(
        plan.group_pinning(3, Spin),
        Pinning::Unpinned,
        "a spinning group is left to the OS"
    );

    let plan = plan_of(&chain_in_processes("placement: Os,"));
    assert_eq!(plan.group_pinning(0, Sleep), Pinning::Unpinned);
    assert_eq!(plan.group_pinning(1, Sleep), Pinning::Unpinned);
    assert_eq!(plan.group_pinning(2, Sleep), Pinning::Cpu(0));

    let plan = plan_of(&chain_in_processes("cpu: Some(1),"));
    assert_eq!(
        plan.group_pinning(1, Sleep),
        Pinning::Cpu(1),
        "the pipeline's cpu is the shared one"
    );

    // One process: nothing to place.
    let plan =
        plan_of(r#"Pipeline(name: "single", stages: [Stage(name: "a", plugin: "probe_source")])"#);
    assert_eq!(plan.group_pinning(0, Sleep), Pinning::Unpinned);
}

#[test]
fn the_pacer_counts_an_overrun_and_skips_the_missed_periods() {
    use pliant_runtime::config::{OverrunPolicy, WaitStrategy};
    use pliant_runtime::scheduler::Pacer;
    use std::time::{Duration, Instant};
    let period = Duration::from_millis(2);
    let start = Instant::now();
    let mut pacer = Pacer::new(period, start);
    // A tick that takes 3.5 periods: one overrun, and the schedule moves past the missed
    // periods instead of running them back to back.
    std::thread::sleep(period * 7 / 2);
    assert!(pacer.pace(OverrunPolicy::Skip, WaitStrategy::Sleep));
    assert_eq!(pacer.overruns, 1);
    let resumed = Instant::now();
    assert!(
        resumed >= start + period * 4,
        "waited for the next period on the grid"
    );
    // With Stop, the same overrun ends the run.
    let mut pacer = Pacer::new(period, Instant::now());
    std::thread::sleep(period * 2);
    assert!(!pacer.pace(OverrunPolicy::Stop, WaitStrategy::Spin));
    assert_eq!(pacer.overruns, 1);
    // The bare loop keeps the schedule for as many periods as asked.
    let (pacer, warnings) = pliant_runtime::scheduler::bare_loop(
        Duration::from_micros(500),
        20,
        WaitStrategy::Sleep,
        None,
    );
    assert!(warnings.is_empty());
    assert_eq!(pacer.wake_late_ns.len(), 20);
}

#[test]
fn only_ports_declared_injectable_take_values_from_other_processes_and_each_is_an_event() {
    let prefix = IpcPrefix::new();
    let dir = std::env::temp_dir().join(format!("pliant-inject-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("pipeline.ron");
    std::fs::write(
        &file,
        r#"Pipeline(
    name: "inject_rules",
    clock: Simulated,
    stages: [
        Stage(name: "source", plugin: "probe_source", config: (signal: Counter), injectable: ["sample"]),
        Stage(name: "relay", plugin: "probe_relay", inputs: {"input": "source.sample"}),
        Stage(name: "sink", plugin: "probe_relay", inputs: {"input": "relay.output"}),
    ],
)"#,
    )
    .unwrap();
    let (plan, instances) =
        pliant_runtime::check(file.to_str().unwrap()).unwrap_or_else(|d| panic!("{d}"));
    let mut options = prefix.run_options();
    options.live_swap = false;
    let mut runner = pliant_runtime::scheduler::Runner::new(&plan, instances, options).unwrap();
    runner.tick().unwrap();
    let ipc = pliant_runtime::transport::IpcNode::new(&prefix.0, "inject-test").unwrap();
    let layout = plan.layout().clone();
    let injector = ipc.injector(&layout).unwrap();
    let value = |v: f64| Probe {
        value: [v; 6],
        ..Default::default()
    };
    let read = |runner: &pliant_runtime::scheduler::Runner, port: &str| -> Probe {
        let slot = layout.find(port).unwrap();
        slot.read(runner.last_frame()).expect("a Probe port")
    };
    // Into a port downstream of the declared one: refused, the relay's own value stands.
    let relay = layout.find("relay.output").unwrap().clone();
    assert!(!relay.injectable);
    injector
        .send(&relay, pliant_sdk::as_bytes(&value(-99.0)))
        .unwrap();
    // iceoryx2 delivers within `send`: the sample is in the group's queue before the tick.
    runner.tick().unwrap();
    assert_eq!(
        read(&runner, "relay.output").value[0],
        2.0,
        "tick 2 of the counter, not -99"
    );
    // Into the declared port: taken, and the relay passes it on.
    let source = layout.find("source.sample").unwrap().clone();
    injector
        .send(&source, pliant_sdk::as_bytes(&value(500.0)))
        .unwrap();
    runner.tick().unwrap();
    assert_eq!(read(&runner, "relay.output").value[0], 500.0);
    let summary = runner.finish("test".into());
    let injected: Vec<&String> = summary
        .events
        .iter()
        .filter(|e| e.contains("sent from another process"))
        .collect();
    // The refused one is an event too, with its reason, before the one taken.
    assert_eq!(injected.len(), 2, "{:?}", summary.events);
    assert!(
        injected[0].contains(
            "ignored a value sent from another process: port `relay.output` is not injectable"
        ),
        "{injected:?}"
    );
    assert!(
        injected[1].contains("written into `source.sample`"),
        "{injected:?}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
