//! `pliant-remote`: what a remote link costs, over loopback. Runs `remote.ron` — the thesis loop
//! in real time on a "robot" host and its target source (`targets`, group `planner`) on a second host —
//! two `pliant run` process trees under separate iceoryx2 prefixes, linked only by their zenoh
//! bridges over loopback TCP — and measures, in one run:
//!
//! * **robot → remote**: a robot frame from the start of its tick to its arrival in the
//!   remote host's shared memory (read there by a poller), beside the same frame's arrival at
//!   a reader on the robot's own host (the local hop, for comparison);
//! * **target → drive**: a target written into the planner's port on the remote host to the
//!   start of the robot tick in which the safety stage takes it (and the IK and the drive act
//!   on it, in that same tick).
//!
//! Needs `cargo build --release --workspace` (pliant, pliant-bridge, the plugins). Writes
//! `report.md` and `report.json` (default `bench/results/remote/`).

use std::path::PathBuf;
use std::process::{Child, Command};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::Parser;
use hdrhistogram::Histogram;
use pliant_runtime::frame::{FrameHeader, FrameLayout, words_as_bytes};
use pliant_runtime::os::monotonic_ns;
use pliant_runtime::transport::IpcNode;
use pliant_sdk::{CartesianTarget, Header, ModeReport};

#[derive(Parser)]
#[command(
    name = "pliant-remote",
    about = "Latency of a remote group's link over loopback"
)]
struct Args {
    /// Targets to send from the remote host.
    #[arg(long, default_value_t = 300)]
    targets: u32,
    /// Time between targets [ms].
    #[arg(long, default_value_t = 25)]
    every_ms: u64,
    /// Where the pliant binaries are.
    #[arg(long, default_value = "target/release")]
    bin: String,
    /// Where the report goes.
    #[arg(long, default_value = "bench/results/remote")]
    out: String,
}

/// A child process tree, stopped (SIGTERM, then SIGKILL) when dropped.
struct Run(Child);
impl Drop for Run {
    fn drop(&mut self) {
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let t0 = Instant::now();
        while self.0.try_wait().ok().flatten().is_none() {
            if t0.elapsed() > Duration::from_secs(5) {
                let _ = self.0.kill();
                let _ = self.0.wait();
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// Percentiles of `h` [µs] as a table row.
fn row(name: &str, h: &Histogram<u64>) -> String {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    format!(
        "| {name} | {} | {:.0} | {:.0} | {:.0} | {:.0} |",
        h.len(),
        us(0.5),
        us(0.99),
        us(0.999),
        h.max() as f64 / 1e3
    )
}

fn json(h: &Histogram<u64>) -> serde_json::Value {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    serde_json::json!({"n": h.len(), "p50_us": us(0.5), "p99_us": us(0.99), "p999_us": us(0.999), "max_us": h.max() as f64 / 1e3})
}

fn layout_of(node: &IpcNode, group: &str) -> Result<FrameLayout, String> {
    node.find_layout(|l| l.group == group, Duration::from_secs(30))
        .map_err(|_| format!("no group `{group}` announced its layout within 30 s"))
}

fn main() -> Result<(), String> {
    let args = Args::parse();
    let root = PathBuf::from(pliant_bench::repo_path(""));
    let bin = root.join(&args.bin);
    for exe in ["pliant", "pliant-bridge"] {
        if !bin.join(exe).is_file() {
            return Err(format!(
                "{} is missing: cargo build --release --workspace",
                bin.join(exe).display()
            ));
        }
    }
    let out = root.join(&args.out);
    std::fs::create_dir_all(&out).map_err(|e| e.to_string())?;
    let port = free_port();
    // remote.ron, its bridge on a free port.
    let text = std::fs::read_to_string(root.join("remote.ron")).map_err(|e| e.to_string())?;
    let text = text.replace(
        "\"tcp/127.0.0.1:7447\"",
        &format!("\"tcp/127.0.0.1:{port}\""),
    );
    let file = out.join("remote.ron");
    std::fs::write(&file, &text).map_err(|e| e.to_string())?;
    let pid = std::process::id();
    let (robot_prefix, remote_prefix) = (
        format!("pliant_bench_robot_{pid}_"),
        format!("pliant_bench_remote_{pid}_"),
    );
    // What each host says goes to a log beside the report (kept when something fails).
    let log = |host: &str| {
        std::fs::File::create(out.join(format!("{host}.log"))).map_err(|e| e.to_string())
    };
    let start = |prefix: &str, group: Option<&str>| -> Result<Run, String> {
        let host = if group.is_some() { "remote" } else { "robot" };
        let mut c = Command::new(bin.join("pliant"));
        c.args(["run", file.to_str().expect("utf-8 path")])
            .args(["--var", "scenario=tests/scenarios/idle.ron"])
            .args(["--var", &format!("run_name=bench_remote_{pid}")])
            .arg("--quiet")
            .current_dir(&root)
            .env("PLIANT_IPC_PREFIX", prefix)
            .stdout(std::process::Stdio::null())
            .stderr(log(host)?);
        if let Some(g) = group {
            c.args(["--group", g]);
        }
        c.spawn().map(Run).map_err(|e| e.to_string())
    };
    let robot = start(&robot_prefix, None)?;
    std::thread::sleep(Duration::from_secs(2));
    let remote = start(&remote_prefix, Some("planner"))?;
    let robot_node = IpcNode::new(&robot_prefix, &format!("pliant-remote-bench-a-{pid}"))
        .map_err(|e| e.to_string())?;
    let remote_node = IpcNode::new(&remote_prefix, &format!("pliant-remote-bench-b-{pid}"))
        .map_err(|e| e.to_string())?;
    let main_layout = layout_of(&robot_node, "main")?;
    let planner_layout = layout_of(&remote_node, "planner")?;
    // The remote host holds the robot's frames once its bridge is through.
    layout_of(&remote_node, "main")?;
    std::thread::sleep(Duration::from_secs(2)); // the sensor tares, the arm stands in standby

    // Robot → remote, and the same frames on the robot's own host.
    let stop = Arc::new(AtomicBool::new(false));
    let poll = |prefix: String, name: &'static str, layout: FrameLayout, stop: Arc<AtomicBool>| {
        std::thread::spawn(move || -> Result<Histogram<u64>, String> {
            let node = IpcNode::new(
                &prefix,
                &format!("pliant-remote-bench-{name}-{}", std::process::id()),
            )
            .map_err(|e| e.to_string())?;
            let sub = node
                .frame_subscriber_buffered(&layout, 64)
                .map_err(|e| e.to_string())?;
            let mut h = Histogram::<u64>::new(3).expect("a histogram");
            while !stop.load(Ordering::Relaxed) {
                while let Ok(Some(s)) = sub.receive() {
                    let now = monotonic_ns();
                    let origin = FrameHeader::of_words(s.payload()).origin_ns;
                    let _ = h.record(now.saturating_sub(origin));
                }
                std::thread::sleep(Duration::from_micros(20));
            }
            Ok(h)
        })
    };
    let at_remote = poll(
        remote_prefix.clone(),
        "b",
        main_layout.clone(),
        stop.clone(),
    );
    let at_robot = poll(robot_prefix.clone(), "a", main_layout.clone(), stop.clone());

    // Target → drive: written on the remote host, taken by the robot's safety stage.
    let injector = remote_node
        .injector(&planner_layout)
        .map_err(|e| e.to_string())?;
    let slot = planner_layout
        .find("targets.target")
        .ok_or("no targets.target")?
        .clone();
    let mode_slot = main_layout
        .find("safety.mode")
        .ok_or("no safety.mode")?
        .clone();
    let frames = robot_node
        .frame_subscriber_buffered(&main_layout, 256)
        .map_err(|e| e.to_string())?;
    let mut to_drive = Histogram::<u64>::new(3).expect("a histogram");
    let mut lost = 0;
    let points = [[0.30, -0.20, -0.20], [0.35, 0.05, -0.15]];
    for k in 0..args.targets {
        while let Ok(Some(_)) = frames.receive() {} // only frames after the send count
        let id = 0x5EED_0000 + k + 1;
        let target = CartesianTarget {
            header: Header::default(),
            position: points[k as usize % 2],
            speed: 0.0,
            id,
            _pad: 0,
        };
        let t0 = monotonic_ns();
        injector
            .send(&slot, pliant_sdk::as_bytes(&target))
            .map_err(|e| e.to_string())?;
        let deadline = Instant::now() + Duration::from_secs(1);
        let mut taken = None;
        while taken.is_none() && Instant::now() < deadline {
            while let Ok(Some(s)) = frames.receive() {
                let bytes = words_as_bytes(s.payload());
                if mode_slot
                    .read::<ModeReport>(bytes)
                    .is_some_and(|m| m.decided_id == id)
                {
                    taken = Some(FrameHeader::of_words(s.payload()).origin_ns);
                    break;
                }
            }
            std::thread::sleep(Duration::from_micros(50));
        }
        match taken {
            Some(origin) => {
                let _ = to_drive.record(origin.saturating_sub(t0));
            }
            None => lost += 1,
        }
        // Spaced so the sends fall at every phase of the 1 ms tick, not at one.
        std::thread::sleep(Duration::from_micros(
            args.every_ms * 1000 + u64::from(k) * 137 % 1000,
        ));
    }
    stop.store(true, Ordering::Relaxed);
    let at_remote = at_remote.join().map_err(|_| "poller panicked")??;
    let at_robot = at_robot.join().map_err(|_| "poller panicked")??;
    drop(remote);
    drop(robot);
    drop((robot_node, remote_node, frames, injector));
    pliant_runtime::transport::remove_files_with_prefix(&robot_prefix);
    pliant_runtime::transport::remove_files_with_prefix(&remote_prefix);
    std::fs::remove_dir_all(root.join(format!("runs/bench_remote_{pid}"))).ok();

    let md = format!(
        "# A remote group's link over loopback\n\n{}\n{}\n\n`cargo build --release --workspace && target/release/pliant-remote` — the thesis loop at 1 kHz in real time on the \"robot\" host, its target source (group `planner`, `remote: Some(Zenoh(…))`) on a second host: two `pliant run` process trees under separate iceoryx2 prefixes, linked only by their zenoh bridges over loopback TCP (user/password on loopback). Times are CLOCK_MONOTONIC on the one machine; readers poll every ~20–50 µs.\n\n| path | n | p50 µs | p99 µs | p99.9 µs | max µs |\n|---|---|---|---|---|---|\n{}\n{}\n{}\n\n- **robot → remote**: a robot frame from the start of its tick to its arrival in the remote host's shared memory (robot group → its bridge → zenoh → the remote bridge → iceoryx2). The local row is the same frames read on the robot's host: the tick's own compute and the poll.\n- **target → drive**: a target written into the planner's port on the remote host to the start of the robot tick in which `safety` takes it (IK and drive act on it in that tick). It holds up to two tick periods by design: the planner takes the value at its next tick (paced by the robot's frames), and the robot reads the planner's newest frame at its next tick, never waiting for it. Targets lost (not taken within 1 s): {lost} of {}.\n",
        pliant_runtime::latency::machine(),
        pliant_runtime::latency::commit(),
        row("robot → remote (frame)", &at_remote),
        row("robot → reader on the robot (local)", &at_robot),
        row("target (remote) → drive", &to_drive),
        args.targets
    );
    std::fs::write(out.join("report.md"), &md).map_err(|e| e.to_string())?;
    let report = serde_json::json!({
        "machine": pliant_runtime::latency::machine(),
        "commit": pliant_runtime::latency::commit(),
        "robot_to_remote": json(&at_remote),
        "robot_local": json(&at_robot),
        "target_to_drive": json(&to_drive),
        "targets_lost": lost,
    });
    std::fs::write(
        out.join("report.json"),
        serde_json::to_string_pretty(&report).expect("json"),
    )
    .map_err(|e| e.to_string())?;
    std::fs::remove_file(&file).ok();
    for host in ["robot", "remote"] {
        std::fs::remove_file(out.join(format!("{host}.log"))).ok();
    }
    print!("{md}");
    Ok(())
}
