//! `pliant view`: a running pipeline, live, for Foxglove (or Lichtblick): every port as a JSON
//! channel and, with the pipeline file, the 3-D scene (`/tf`, `/scene`, `/robot_description`;
//! see scene.rs), served over the Foxglove WebSocket protocol (foxglove_ws.rs) from a process
//! of its own that reads the frames as `echo` does. Nothing is sent back: the view cannot move
//! the arm, and the loop does not wait for it.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pliant_runtime::frame::{FrameHeader, FrameLayout, words_as_bytes};
use pliant_runtime::transport::{self, IpcNode};

use crate::args::Vars;
use crate::error::{CliError, Done};
use crate::foxglove_ws::{ChannelAd, Server};
use crate::scene::{self, Scene};

/// Frames taken from one group before the server is polled again.
const FRAMES_PER_PASS: usize = 32;

/// `pliant view`.
#[derive(clap::Args)]
pub struct ViewArgs {
    /// Reach a pipeline on another machine (`--remote ENDPOINT`).
    #[command(flatten)]
    pub remote: crate::bridge::RemoteArgs,
    /// The pipeline file: its robot description and scenario make the 3-D scene (without it,
    /// only the ports are served).
    #[arg(long)]
    pub file: Option<String>,
    #[command(flatten)]
    pub vars: Vars,
    /// The pipeline, when more than one runs.
    #[arg(long)]
    pub pipeline: Option<String>,
    /// Where to listen. Loopback by default; another address serves the pipeline's ports to
    /// whoever reaches it (read-only).
    #[arg(long, default_value = "127.0.0.1:8765")]
    pub listen: SocketAddr,
    /// The most messages per second per channel, in pipeline time [Hz]; 0 sends every tick.
    #[arg(long, default_value_t = 100.0, value_parser = crate::args::rate_limit)]
    pub max_rate: f64,
    /// Stop after this many seconds (default: when the pipeline ends, or Ctrl-C).
    #[arg(long, value_parser = crate::args::positive_seconds)]
    pub duration: Option<f64>,
    /// How long to wait for a running pipeline [s].
    #[arg(long, default_value = "10", value_parser = crate::args::wait)]
    pub timeout: Duration,
    /// Let the OS place the view on any CPU (by default it keeps off the last one, where the
    /// loop's sleeping groups run under the default `placement: OneCore`).
    #[arg(long)]
    pub anywhere: bool,
}

pub fn run(a: &ViewArgs) -> Result<Done, CliError> {
    view(a).map(Done::Told)
}

/// One group's frames and where its ports go.
struct Watched {
    layout: FrameLayout,
    frames: transport::FrameSubscriber,
    /// Channel id of each slot (`None`: a type outside the catalog).
    channels: Vec<Option<u32>>,
    /// Pipeline time [ns] each slot's channel last sent.
    last_sent: Vec<Option<u64>>,
    ended: bool,
}

fn view(a: &ViewArgs) -> Result<String, CliError> {
    // Off the CPU the loop's sleeping groups share by default (`placement: OneCore`, the last
    // one allowed): encoding JSON for viewers must not take the loop's time.
    if !a.anywhere
        && let Some(cpu) = pliant_runtime::os::last_allowed_cpu()
        && let Err(e) = pliant_runtime::os::keep_off_cpu(cpu)
    {
        eprintln!("pliant view: cannot keep off CPU {cpu}, the loop's: {e}");
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).map_err(|e| e.to_string())?;
    }
    let ipc = IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-view-{}", std::process::id()),
    )
    .map_err(|e| e.to_string())?;
    let (world, want) = match &a.file {
        Some(path) => {
            let mut f = pliant_runtime::config::PipelineFile::load(path)?;
            for (k, v) in a.vars.pairs() {
                f.set_var(&k, &v);
            }
            let plan = pliant_runtime::graph::Plan::build(
                f,
                &pliant_runtime::plugin::PluginSearch::from_env(),
            )?;
            let groups = plan.groups.iter().map(|g| g.name.clone()).collect();
            let world = scene::World::of_plan(&plan);
            if let Err(why) = &world {
                eprintln!("pliant view: {why}");
            }
            (world.ok(), Some((plan.file.config.name.clone(), groups)))
        }
        None => (None, None),
    };
    let layouts = crate::commands::record::find_layouts(
        &ipc,
        a.timeout,
        a.pipeline.as_deref(),
        want.as_ref(),
    )?;
    let mut ads = Vec::new();
    let mut watched = Vec::new();
    for layout in layouts {
        let mut channels = Vec::new();
        for slot in &layout.slots {
            channels.push(crate::encoding::slot_schema(slot).map(|schema| {
                let id = ads.len() as u32 + 1;
                ads.push(ChannelAd {
                    id,
                    topic: format!("/{}/{}", slot.stage, slot.port),
                    encoding: "json".into(),
                    schema_name: slot.type_name.clone(),
                    schema: schema.to_string(),
                    schema_encoding: "jsonschema".into(),
                });
                id
            }));
        }
        let frames = ipc
            .frame_subscriber_buffered(&layout, 64)
            .map_err(|e| e.to_string())?;
        watched.push(Watched {
            last_sent: vec![None; layout.slots.len()],
            layout,
            frames,
            channels,
            ended: false,
        });
    }
    let scene_ids: Option<[u32; 3]> = world.as_ref().map(|_| {
        scene::CHANNELS.map(|(topic, name, schema)| {
            let id = ads.len() as u32 + 1;
            ads.push(ChannelAd {
                id,
                topic: topic.into(),
                encoding: "json".into(),
                schema_name: name.into(),
                schema: schema.into(),
                schema_encoding: "jsonschema".into(),
            });
            id
        })
    });
    let mut scene = world.map(|w| {
        let layouts: Vec<&FrameLayout> = watched.iter().map(|w| &w.layout).collect();
        Scene::new(w, &layouts)
    });
    let pipeline = watched[0].layout.pipeline.clone();
    let mut server = Server::bind(a.listen, &format!("pliant {pipeline}"), ads)
        .map_err(|e| format!("cannot listen on {}: {e}", a.listen))?;
    let at = server.local_addr().map_err(|e| e.to_string())?;
    if !at.ip().is_loopback() {
        eprintln!(
            "pliant view: listening on {at}, not loopback: whoever reaches it sees every port of `{pipeline}` (nothing can be sent through it)"
        );
    }
    eprintln!(
        "pliant view: serving pipeline `{pipeline}` on ws://{at} (Foxglove: open a connection, Foxglove WebSocket, ws://{at}); {} channels{}; Ctrl-C ends",
        server_channels(&watched, scene_ids.is_some()),
        if scene_ids.is_some() {
            ", the 3-D scene with them"
        } else {
            ""
        },
    );
    let min_gap_ns = if a.max_rate > 0.0 {
        (1e9 / a.max_rate) as u64
    } else {
        0
    };
    let urdf_message = scene
        .as_ref()
        .map(|s| {
            serde_json::json!({ "data": s.world().urdf })
                .to_string()
                .into_bytes()
        })
        .unwrap_or_default();
    let t0 = Instant::now();
    let mut last_frame = Instant::now();
    let mut frames = 0u64;
    let mut last_tf_ns: Option<u64> = None;
    let why = loop {
        let happened = server.poll();
        for h in happened.connected {
            eprintln!("pliant view: {h} connected");
        }
        for (h, why) in happened.left {
            eprintln!("pliant view: {h} left: {why}");
        }
        if let Some([_, _, description]) = scene_ids {
            // A client that just subscribed to the URDF gets it at once.
            server.welcome(description, &urdf_message);
        }
        let mut got = 0;
        for (g, w) in watched.iter_mut().enumerate() {
            // A bounded pass per group: the server is polled between passes whatever the rate.
            let mut pass = 0;
            while pass < FRAMES_PER_PASS
                && let Ok(Some(sample)) = w.frames.receive()
            {
                pass += 1;
                let words = sample.payload();
                if words.len() < 6 {
                    continue;
                }
                let h = FrameHeader::of_words(words);
                if h.layout_hash != w.layout.hash {
                    continue;
                }
                got += 1;
                let bytes = words_as_bytes(words);
                if h.flags & FrameHeader::LAST != 0 {
                    w.ended = true;
                }
                for (k, slot) in w.layout.slots.iter().enumerate() {
                    let Some(id) = w.channels[k].filter(|&id| server.wanted(id)) else {
                        continue;
                    };
                    if w.last_sent[k]
                        .is_some_and(|t| h.stamp_ns >= t && h.stamp_ns - t < min_gap_ns)
                    {
                        continue;
                    }
                    let Some(at) = bytes.get(slot.offset..slot.offset + slot.size) else {
                        continue;
                    };
                    if pliant_runtime::frame::message_seq(bytes, slot.offset) != h.seq {
                        continue;
                    }
                    if let Some(v) = crate::encoding::slot_json(slot, at) {
                        server.publish(id, h.stamp_ns, v.to_string().as_bytes());
                        w.last_sent[k] = Some(h.stamp_ns);
                    }
                }
                if let (Some(s), Some([tf, markers, _])) = (&mut scene, scene_ids) {
                    let tf_due =
                        last_tf_ns.is_none_or(|t| h.stamp_ns < t || h.stamp_ns - t >= min_gap_ns);
                    let wanted = scene::Wanted {
                        tf: tf_due && server.wanted(tf),
                        scene: server.wanted(markers),
                        robot_description: false, // sent on subscribing (`welcome`)
                    };
                    let made = s.on_frame(g, &w.layout, bytes, (h.seq, h.stamp_ns), wanted);
                    if let Some(v) = made.tf {
                        server.publish(tf, h.stamp_ns, v.to_string().as_bytes());
                        last_tf_ns = Some(h.stamp_ns);
                    }
                    if let Some(v) = made.scene {
                        server.publish(markers, h.stamp_ns, v.to_string().as_bytes());
                    }
                }
                frames += 1;
            }
        }
        let now = Instant::now();
        if got > 0 {
            last_frame = now;
        }
        if watched.iter().all(|w| w.ended) {
            break "the pipeline ended".to_string();
        }
        if stop.load(Ordering::Relaxed) {
            break "stopped by a signal".to_string();
        }
        if a.duration.is_some_and(|d| t0.elapsed().as_secs_f64() >= d) {
            break format!("served for {} s", a.duration.unwrap_or_default());
        }
        if now - last_frame > Duration::from_secs(5) {
            break "no frame for 5 s: the pipeline stopped sending".to_string();
        }
        if got == 0 {
            std::thread::sleep(Duration::from_micros(500));
        }
    };
    Ok(format!(
        "pliant view: {why}; read {frames} frames, sent {} messages, dropped {} (a client behind)",
        server.sent, server.dropped
    ))
}

fn server_channels(watched: &[Watched], scene: bool) -> usize {
    watched
        .iter()
        .map(|w| w.channels.iter().flatten().count())
        .sum::<usize>()
        + if scene { scene::CHANNELS.len() } else { 0 }
}
