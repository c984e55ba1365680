//! `pliant-bridge`: carries a pipeline's frames between machines over zenoh, as a process of
//! its own (never in the loop's). `pliant run` starts it; it is not meant to be run by hand.
//!
//! * `pliant-bridge robot FILE`: on the robot's computer. Listens on the pipeline's
//!   `bridge.endpoint`, answers who it is (the pipeline's name and every group's layout), puts
//!   every local group's frames on the network, and publishes here the frames of the groups
//!   marked `remote` and the values tools elsewhere send into `injectable` ports.
//! * `pliant-bridge remote FILE --group NAME`: beside a remote group's process. Connects,
//!   refuses another pipeline or layout (naming both), then publishes here the frames the
//!   group reads and sends its frames back.
//! * `pliant-bridge mirror --connect ENDPOINT`: behind a tool's `--remote`. Mirrors every group
//!   of the pipeline at ENDPOINT under this process's iceoryx2 prefix (frames and layouts in,
//!   values sent into ports out), so `pliant echo`, `send`, `record` and `top` work unchanged.
//!
//! Each prints `ready` on standard output once it can carry frames; errors go to standard
//! error and end it with code 2.

mod hello;
mod relay;
mod ros2;
mod say;
mod session;

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};
use hello::{Hello, REMOTE_HELLO, ROBOT_HELLO};
use pliant_runtime::config::{BridgeConfig, PipelineFile};
use pliant_runtime::graph::Plan;
use pliant_runtime::plugin::PluginSearch;
use pliant_runtime::transport;
use relay::{Arrival, Inbound, Outbound};
use session::Side;
use zenoh::Wait;

#[derive(Parser)]
#[command(
    name = "pliant-bridge",
    about = "Carries a pliant pipeline's frames between machines over zenoh (started by `pliant run` and `--remote` tools)"
)]
struct Cli {
    #[command(subcommand)]
    role: Role,
}

#[derive(Subcommand)]
enum Role {
    /// The robot's side: listen on the pipeline's bridge endpoint.
    Robot {
        /// The pipeline file.
        file: String,
    },
    /// A remote group's side: connect to the robot's bridge.
    Remote {
        /// The pipeline file.
        file: String,
        /// The remote group this machine runs.
        #[arg(long)]
        group: String,
    },
    /// A tool's side: mirror the pipeline at ENDPOINT under this process's prefix.
    Mirror {
        /// The robot's bridge endpoint, e.g. `tcp/127.0.0.1:7447`.
        #[arg(long)]
        connect: String,
        /// A pipeline file whose `bridge.tls` holds this machine's certificates (for a `tls/…`
        /// endpoint).
        #[arg(long)]
        tls_from: Option<String>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let stop = Arc::new(AtomicBool::new(false));
    if let Err(e) = pliant_runtime::os::stop_on_signals(&stop, pliant_runtime::os::stop_grace()) {
        eprintln!("bridge: warning: cannot handle SIGINT/SIGTERM: {e}");
    }
    let result = match cli.role {
        Role::Robot { file } => robot(&file, stop),
        Role::Remote { file, group } => remote(&file, &group, stop),
        Role::Mirror { connect, tls_from } => mirror(&connect, tls_from.as_deref(), stop),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("bridge: {e}");
            ExitCode::from(2)
        }
    }
}

/// The pipeline's plan (layouts and groups) and its bridge.
fn load(file: &str) -> Result<(Plan, BridgeConfig), String> {
    let f = PipelineFile::load(file).map_err(|d| d.to_string())?;
    let plan = Plan::build(f, &PluginSearch::from_env()).map_err(|d| d.to_string())?;
    let bridge = plan
        .file
        .config
        .bridge
        .clone()
        .ok_or_else(|| format!("{file} has no `bridge`: nothing to carry"))?;
    Ok((plan, bridge))
}

fn ready() {
    use std::io::Write as _;
    let mut out = std::io::stdout();
    let _ = writeln!(out, "ready");
    let _ = out.flush();
}

/// Runs the two directions until `stop`; an error of either ends the bridge.
fn run_relays(
    session: zenoh::Session,
    inbound: Inbound,
    rx: std::sync::mpsc::Receiver<Arrival>,
    outbound: Outbound,
    stop: Arc<AtomicBool>,
) -> Result<(), String> {
    let prefix = transport::prefix_from_env();
    let (p, s) = (prefix.clone(), stop.clone());
    let out = std::thread::Builder::new()
        .name("bridge-out".into())
        .spawn(move || relay::outbound(&p, outbound, session, s))
        .map_err(|e| e.to_string())?;
    let result = relay::inbound(&prefix, inbound, rx, stop.clone());
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let out = out
        .join()
        .unwrap_or_else(|_| Err("the outbound relay panicked".into()));
    result.and(out)
}

fn robot(file: &str, stop: Arc<AtomicBool>) -> Result<(), String> {
    let (plan, bridge) = load(file)?;
    let pipeline = plan.file.config.name.clone();
    let session = session::open(&bridge, Side::Listen)?;
    let ours = Hello::of(&plan, "robot");
    let text = ours.to_text();
    session
        .declare_queryable(ROBOT_HELLO)
        .callback(move |q| {
            let _ = q.reply(ROBOT_HELLO, text.clone()).wait();
        })
        .background()
        .wait()
        .map_err(|e| format!("cannot answer on {ROBOT_HELLO}: {e}"))?;
    let judge = ours.clone();
    let said = say::Say::default();
    session
        .declare_subscriber(REMOTE_HELLO)
        .callback(move |s| {
            match Hello::from_text(&s.payload().to_bytes())
                .and_then(|h| judge.agrees_with(&h).map(|()| h))
            {
                Ok(h) => said.say("connected", &format!("{} connected", h.side)),
                Err(e) => said.say("hello refused", &e),
            }
        })
        .background()
        .wait()
        .map_err(|e| format!("cannot listen on {REMOTE_HELLO}: {e}"))?;
    let (tx, rx) = relay::queue();
    let remote: Vec<usize> = (0..plan.groups.len())
        .filter(|&g| plan.is_remote(g))
        .collect();
    let local: Vec<usize> = (0..plan.groups.len())
        .filter(|&g| !plan.is_remote(g) && !plan.groups[g].stages.is_empty())
        .collect();
    for (k, &g) in remote.iter().enumerate() {
        let key = hello::frame_key(&pipeline, &plan.groups[g].name);
        relay::subscribe(&session, key, tx.clone(), move |b| Arrival::Frame(k, b))?;
    }
    for (k, &g) in local.iter().enumerate() {
        let key = hello::inject_key(&pipeline, &plan.groups[g].name);
        relay::subscribe(&session, key, tx.clone(), move |b| Arrival::Inject(k, b))?;
    }
    let layouts = |gs: &[usize]| gs.iter().map(|&g| plan.groups[g].layout.clone()).collect();
    let inbound = Inbound {
        frames: layouts(&remote),
        injections: layouts(&local),
        wake: Vec::new(),
        statuses: Vec::new(),
        from: "a remote group's bridge".into(),
    };
    // The supervisor's word on the groups, and each local group's own.
    let statuses = local
        .iter()
        .map(|&g| plan.groups[g].name.clone())
        .chain([transport::SUPERVISOR_STATUS.to_string()])
        .map(|g| (pipeline.clone(), g))
        .collect();
    let outbound = Outbound {
        frames: layouts(&local),
        injections: Vec::new(),
        woken_as: remote.first().map(|&g| plan.groups[g].name.clone()),
        statuses,
    };
    eprintln!(
        "bridge: pipeline `{pipeline}` listening on {} ({}); remote groups: {}",
        bridge.endpoint,
        if bridge.tls.is_some() {
            "TLS, certificates required"
        } else {
            "loopback, this user only"
        },
        if remote.is_empty() {
            "none".to_string()
        } else {
            remote
                .iter()
                .map(|&g| format!("`{}`", plan.groups[g].name))
                .collect::<Vec<_>>()
                .join(", ")
        }
    );
    // The pipeline as a ROS 2 node, on this session: declared before `ready`, so its errors
    // end the start.
    let face = ros2::Ros2Face::declare(&plan, &session)?;
    let face = match (face, plan.file.config.ros2.clone()) {
        (Some(face), Some(cfg)) => {
            let (p, s) = (transport::prefix_from_env(), stop.clone());
            Some(
                std::thread::Builder::new()
                    .name("bridge-ros2".into())
                    .spawn(move || face.run(&cfg, &p, s))
                    .map_err(|e| e.to_string())?,
            )
        }
        _ => None,
    };
    ready();
    let relays = run_relays(session, inbound, rx, outbound, stop.clone());
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let face = match face {
        Some(f) => f
            .join()
            .unwrap_or_else(|_| Err("the ROS 2 side panicked".into())),
        None => Ok(()),
    };
    relays.and(face)
}

/// Asks the robot's bridge who it is, for up to `wait`.
fn robot_hello(session: &zenoh::Session, endpoint: &str, wait: Duration) -> Result<Hello, String> {
    let t0 = Instant::now();
    loop {
        let replies = session
            .get(ROBOT_HELLO)
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(|e| format!("cannot ask {endpoint}: {e}"))?;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                return Hello::from_text(&sample.payload().to_bytes());
            }
        }
        if t0.elapsed() > wait {
            return Err(format!(
                "no robot bridge answers at {endpoint} (is `pliant run` running there, with this `bridge`?)"
            ));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn remote(file: &str, group: &str, stop: Arc<AtomicBool>) -> Result<(), String> {
    let (plan, bridge) = load(file)?;
    let pipeline = plan.file.config.name.clone();
    let g = plan
        .group_index(group)
        .ok_or_else(|| format!("no group `{group}` in {file}"))?;
    if !plan.is_remote(g) {
        return Err(format!(
            "group `{group}` is not marked `remote` in {file}: it runs on the robot's computer"
        ));
    }
    let session = session::open(&bridge, Side::Connect)?;
    let ours = Hello::of(&plan, &format!("remote group `{group}`"));
    let theirs = robot_hello(&session, &bridge.endpoint, Duration::from_secs(10))?;
    ours.agrees_with(&theirs)?;
    // One copy of the group at a time: a second would send the robot two streams of frames.
    let alive = hello::alive_key(&pipeline, group);
    let running = session
        .liveliness()
        .get(&alive)
        .timeout(Duration::from_millis(500))
        .wait()
        .map_err(|e| format!("cannot ask who runs group `{group}`: {e}"))?;
    if running.recv().is_ok_and(|r| r.result().is_ok()) {
        return Err(format!(
            "refused: group `{group}` of pipeline `{pipeline}` already runs on another machine (or its link is still up: zenoh drops a silent peer after 10 s); stop it first"
        ));
    }
    let _alive = session
        .liveliness()
        .declare_token(&alive)
        .wait()
        .map_err(|e| format!("cannot announce group `{group}`: {e}"))?;
    session
        .put(REMOTE_HELLO, ours.to_text())
        .wait()
        .map_err(|e| format!("cannot greet the robot: {e}"))?;
    let gp = &plan.groups[g];
    let mut reads: Vec<usize> = gp.upstream.clone();
    reads.extend(gp.feedback_upstream.iter().copied());
    reads.dedup();
    let (tx, rx) = relay::queue();
    for (k, &u) in reads.iter().enumerate() {
        let key = hello::frame_key(&pipeline, &plan.groups[u].name);
        relay::subscribe(&session, key, tx.clone(), move |b| Arrival::Frame(k, b))?;
    }
    // Values tools elsewhere send into this group's `injectable` ports (`pliant send
    // --remote` to the robot's endpoint reaches here through it).
    let key = hello::inject_key(&pipeline, group);
    relay::subscribe(&session, key, tx.clone(), |b| Arrival::Inject(0, b))?;
    let inbound = Inbound {
        frames: reads
            .iter()
            .map(|&u| plan.groups[u].layout.clone())
            .collect(),
        injections: vec![gp.layout.clone()],
        wake: vec![group.to_string()],
        statuses: Vec::new(),
        from: "the robot".into(),
    };
    let outbound = Outbound {
        frames: vec![gp.layout.clone()],
        injections: Vec::new(),
        woken_as: gp.consumers.first().map(|&c| plan.groups[c].name.clone()),
        statuses: vec![(pipeline.clone(), group.to_string())],
    };
    eprintln!(
        "bridge: remote group `{group}` connected to pipeline `{pipeline}` at {}",
        bridge.endpoint
    );
    ready();
    run_relays(session, inbound, rx, outbound, stop)
}

fn mirror(endpoint: &str, tls_from: Option<&str>, stop: Arc<AtomicBool>) -> Result<(), String> {
    let tls = match tls_from {
        Some(file) => {
            let f = PipelineFile::load(file).map_err(|d| d.to_string())?;
            f.config.bridge.and_then(|b| b.tls)
        }
        None => None,
    };
    let bridge = BridgeConfig {
        endpoint: endpoint.to_string(),
        tls,
    };
    let session = session::open(&bridge, Side::Connect)?;
    let theirs = robot_hello(&session, endpoint, Duration::from_secs(5))?;
    let (tx, rx) = relay::queue();
    for (k, l) in theirs.layouts.iter().enumerate() {
        let key = hello::frame_key(&l.pipeline, &l.group);
        relay::subscribe(&session, key, tx.clone(), move |b| Arrival::Frame(k, b))?;
    }
    let statuses: Vec<(String, String)> = theirs
        .layouts
        .iter()
        .map(|l| l.group.clone())
        .chain([transport::SUPERVISOR_STATUS.to_string()])
        .map(|g| (theirs.pipeline.clone(), g))
        .collect();
    for (k, (p, g)) in statuses.iter().enumerate() {
        let key = hello::status_key(p, g);
        relay::subscribe(&session, key, tx.clone(), move |b| Arrival::Status(k, b))?;
    }
    let inbound = Inbound {
        frames: theirs.layouts.clone(),
        injections: Vec::new(),
        wake: Vec::new(),
        statuses,
        from: "the robot".into(),
    };
    let outbound = Outbound {
        frames: Vec::new(),
        injections: theirs.layouts.clone(),
        woken_as: None,
        statuses: Vec::new(),
    };
    eprintln!(
        "bridge: mirroring pipeline `{}` at {endpoint} ({} groups)",
        theirs.pipeline,
        theirs.layouts.len()
    );
    // Ready once the layouts are announced here (the inbound side creates the services).
    let (p, s) = (transport::prefix_from_env(), stop.clone());
    std::thread::spawn(move || {
        let node =
            transport::IpcNode::new(&p, &format!("pliant-bridge-probe-{}", std::process::id()));
        if let Ok(node) = node {
            let t0 = Instant::now();
            while !s.load(std::sync::atomic::Ordering::Relaxed)
                && t0.elapsed() < Duration::from_secs(5)
            {
                if node
                    .find_layout(|_| true, Duration::from_millis(100))
                    .is_ok()
                {
                    break;
                }
            }
        }
        ready();
    });
    run_relays(session, inbound, rx, outbound, stop)
}
