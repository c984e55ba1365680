//! Architecture invariant: no allocation on the tick path — not in a plain tick, not in a
//! tick that takes an injected value (`pliant send`), not in a tick that swaps a stage in
//! (`pliant swap`), and with events reported as `pliant run` reports them while a stage fails
//! every tick and another says an event every tick (`Tick::event`; each one an event, said by
//! the reporter thread). A counting global
//! allocator counts what the tick thread allocates inside `Runner::tick`; other threads (the
//! swap server, the event reporter) are free to allocate. (A plugin's own allocations go to
//! its library's allocator and are not seen here; `pliant bench-stage` counts those.)
//!
//! The one allocation a tick makes is iceoryx2's, not pliant's: iceoryx2 0.10 allocates a
//! small shared-state block for every loaned sample (`Publisher::loan_slice_uninit` →
//! `SampleMutUninit::new` → `ChunkMutSharedState::new`): a tick loans a sample for its frame
//! while someone subscribes (none while nobody does), and every 100 ms one more sample
//! announces the layout. The test pins exactly that: allocations equal the samples loaned,
//! whatever the tick does.

use std::time::{Duration, Instant};

use pliant_runtime::scheduler::Runner;
use pliant_runtime::swap::{SwapReply, SwapRequest};
use pliant_runtime::transport::IpcNode;
use pliant_sdk::{Message, Probe};
use pliant_tests::IpcPrefix;

#[global_allocator]
static ALLOCATOR: pliant_sdk::testing::CountingAllocator = pliant_sdk::testing::CountingAllocator;

use pliant_sdk::testing::counted;

#[test]
fn a_tick_allocates_nothing_also_when_it_takes_an_injection_or_swaps_a_stage() {
    let prefix = IpcPrefix::new();
    let dir = std::env::temp_dir().join(format!("pliant-alloc-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("pipeline.ron");
    let pipeline = format!("alloc_{}", std::process::id());
    std::fs::write(
        &file,
        format!(
            r#"Pipeline(
    name: "{pipeline}",
    clock: Simulated,
    stages: [
        Stage(name: "source", plugin: "probe_source", config: (signal: Counter), injectable: ["sample"]),
        Stage(name: "scale", plugin: "probe_relay", config: (gain: 2.0), swappable: true,
              inputs: {{"input": "source.sample"}}),
        Stage(name: "sink", plugin: "probe_relay", inputs: {{"input": "scale.output"}}),
        Stage(name: "flaky", plugin: "fault_stage", config: (fault: ErrorFromTick(1)),
              inputs: {{"input": "sink.output"}}),
        Stage(name: "talker", plugin: "fault_stage", config: (fault: SayEveryStep),
              inputs: {{"input": "sink.output"}}),
    ],
)"#
        ),
    )
    .unwrap();
    let (plan, instances) =
        pliant_runtime::check(file.to_str().unwrap()).unwrap_or_else(|d| panic!("{d}"));
    let mut options = prefix.run_options();
    options.report_events = true;
    let mut runner = Runner::new(&plan, instances, options).unwrap();
    for _ in 0..50 {
        runner.tick().unwrap(); // warm-up: first loans, lazily built state
    }
    // Nobody subscribed: the frame stays in the process's own memory — no loan, nothing
    // allocated (but a layout announcement's sample, if 100 ms passed).
    let loans = runner.samples_loaned();
    let (_, unobserved) = counted(|| {
        for _ in 0..500 {
            runner.tick().unwrap();
        }
    });
    let loaned = runner.samples_loaned() - loans;
    assert!(
        loaned < 50,
        "{loaned} samples loaned in 500 ticks nobody read"
    );
    assert_eq!(
        unobserved, loaned,
        "500 ticks nobody subscribed to allocated {unobserved} times for {loaned} loaned samples"
    );
    // With a subscriber (what `pliant echo` or the recorder is), every frame is loaned and sent.
    let ipc = IpcNode::new(&prefix.0, "alloc-test-tools").unwrap();
    let layout = plan.layout().clone();
    let reader = ipc.frame_subscriber(&layout).unwrap();
    // The first sends to a new subscriber connect the ports (iceoryx2 maps its memory once).
    for _ in 0..50 {
        runner.tick().unwrap();
        while let Ok(Some(_)) = reader.receive() {}
    }
    let (loans, mut plain, mut received) = (runner.samples_loaned(), 0, 0);
    for _ in 0..500 {
        plain += counted(|| runner.tick().unwrap()).1;
        while let Ok(Some(_)) = reader.receive() {
            received += 1;
        }
    }
    let loaned = runner.samples_loaned() - loans;
    assert!(
        loaned >= 500 && received >= 490,
        "{loaned} loaned, {received} received"
    );
    assert_eq!(
        plain, loaned,
        "500 plain ticks allocated {plain} times for {loaned} loaned samples"
    );
    drop(reader);

    // An injected value into `source.sample`, taken by the next tick.
    let slot = layout.find("source.sample").unwrap().clone();
    let injector = ipc.injector(&layout).unwrap();
    let value = Probe {
        value: [1000.5; 6], // (doubled: odd, which the counter's doubled values never are)
        ..Default::default()
    };
    let scaled = layout.find("scale.output").unwrap().clone();
    // Ticks until the relay shows `want` (the injected value, doubled); the allocations of
    // those ticks beyond their frame loans.
    let until_taken = |runner: &mut Runner, want: f64| -> i64 {
        let (t0, loans) = (Instant::now(), runner.samples_loaned());
        let mut allocations = 0;
        loop {
            let (_, n) = counted(|| runner.tick().unwrap());
            allocations += n as i64;
            let out: Probe = scaled.read(runner.last_frame()).expect("a Probe port");
            if out.value[0] == want {
                return allocations - (runner.samples_loaned() - loans) as i64;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the value never arrived"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    };
    injector.send(&slot, pliant_sdk::as_bytes(&value)).unwrap();
    // The first value from a new sender maps its memory once (iceoryx2 connects the ports).
    until_taken(&mut runner, 2001.0);
    let value = Probe {
        value: [2000.5; 6],
        ..Default::default()
    };
    injector.send(&slot, pliant_sdk::as_bytes(&value)).unwrap();
    assert_eq!(
        until_taken(&mut runner, 4001.0),
        0,
        "the ticks up to the one that took an injection allocated beyond their frame loans"
    );
    let _ = Probe::TYPE_ID;

    // A swap: the server prepares the stage on its own thread; the tick only exchanges it.
    // (The server's thread creates its services when it starts: wait for them.)
    let t0 = Instant::now();
    let (requests, replies) = loop {
        match ipc.swap_client(&pipeline) {
            Ok(client) => break client,
            Err(e) => assert!(
                t0.elapsed() < Duration::from_secs(10),
                "no swap server: {e}"
            ),
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let request = SwapRequest {
        id: 7,
        stage: "scale".into(),
        plugin: "probe_relay".into(),
        config: Some("(gain: 3.0)".into()),
    };
    let t0 = Instant::now();
    let mut allocations = 0;
    let loans = runner.samples_loaned();
    let mut last_send = None::<Instant>;
    let record = loop {
        if last_send.is_none_or(|t| t.elapsed() > Duration::from_millis(200)) {
            requests.send(&request.encode()).unwrap();
            last_send = Some(Instant::now());
        }
        let (_, n) = counted(|| runner.tick().unwrap());
        allocations += n;
        if let Some(reply) = replies.receive().and_then(|t| SwapReply::decode(&t))
            && reply.id == 7
        {
            break reply.result.unwrap();
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no swap reply");
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(record.stage, "scale");
    let loaned = runner.samples_loaned() - loans;
    assert_eq!(
        allocations, loaned,
        "the ticks around and at the swap (tick {}) allocated beyond their {loaned} loans",
        record.tick
    );
    let summary = runner.finish("test".into());
    assert_eq!(summary.swaps, vec![record]);
    // Every tick's failure became an event, kept for the summary up to its bound.
    let failures = summary
        .events
        .iter()
        .filter(|e| {
            e.contains("stage `flaky` (plugin fault_stage) failed: told to fail from tick 1 on")
        })
        .count();
    assert!(
        failures >= 500,
        "{failures} failures kept: {:?}",
        &summary.events[..3]
    );
    std::fs::remove_dir_all(&dir).ok();
}
