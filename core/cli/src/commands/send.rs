//! `pliant send`: values into a running pipeline's injectable ports — a target for the
//! safety stage, a bias request for the sensor — and the stage's answer.

use std::time::Duration;

use pliant_runtime::transport;

use crate::error::{CliError, Done};

/// `pliant send`.
#[derive(clap::Args)]
pub struct SendArgs {
    #[command(subcommand)]
    pub what: SendWhat,
    /// Reach a pipeline on another machine (`--remote ENDPOINT`).
    #[command(flatten)]
    pub remote: crate::bridge::RemoteArgs,
}

/// What `pliant send` sends.
#[derive(clap::Subcommand)]
pub enum SendWhat {
    /// A Cartesian target for the safety stage: `pliant send target 0.3 -0.1 -0.2`.
    Target {
        /// x [m], base frame.
        #[arg(allow_hyphen_values = true)]
        x: f64,
        /// y [m].
        #[arg(allow_hyphen_values = true)]
        y: f64,
        /// z [m].
        #[arg(allow_hyphen_values = true)]
        z: f64,
        /// Cruise speed [m/s]; default: the safety stage's.
        #[arg(long)]
        speed: Option<f64>,
        /// The port to write (default: the pipeline's only CartesianTarget output).
        #[arg(long)]
        port: Option<String>,
        /// How long to wait for a running pipeline [s].
        #[arg(long, default_value = "5", value_parser = crate::args::wait)]
        timeout: Duration,
    },
    /// Bias (zero) the force/torque sensor: its present reading becomes zero. Only with the
    /// arm still and nothing touching the tool. Needs a sensor stage with a `DeviceCommand`
    /// port listed in its `injectable` (netft_sensor's `command`).
    Bias {
        /// The port to write (default: the pipeline's only DeviceCommand port).
        #[arg(long)]
        port: Option<String>,
        /// How long to wait for a running pipeline and for the sensor's answer [s].
        #[arg(long, default_value = "5", value_parser = crate::args::wait)]
        timeout: Duration,
    },
}

pub fn run(a: &SendArgs) -> Result<Done, CliError> {
    match &a.what {
        SendWhat::Target {
            x,
            y,
            z,
            speed,
            port,
            timeout,
        } => send_target([*x, *y, *z], *speed, port.clone(), *timeout),
        SendWhat::Bias { port, timeout } => send_bias(port.clone(), *timeout),
    }
    .map(Done::Said)
    .map_err(CliError::Failed)
}

fn send_target(
    position: [f64; 3],
    speed: Option<f64>,
    port: Option<String>,
    timeout: Duration,
) -> Result<String, String> {
    use pliant_sdk::CartesianTarget;
    // A speed so small the arm would never arrive (1e-300 m/s) is no speed: at least 1 mm/s.
    if position.iter().any(|v| !v.is_finite())
        || speed.is_some_and(|s| !(s.is_finite() && s >= 1e-3))
    {
        return Err(
            "the position must be three finite numbers [m] and the speed a number of at least 0.001 m/s (1 mm/s)"
                .into(),
        );
    }
    let ipc = transport::IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-send-{}", std::process::id()),
    )?;
    let (layout, slot) = injectable_port::<CartesianTarget>(&ipc, port.as_deref(), timeout)?;
    // A fresh id, so the safety stage sees a new target.
    let id = (pliant_runtime::scheduler::monotonic_ns() % 1_000_000_000) as u32 | 0x4000_0000;
    let target = CartesianTarget {
        position,
        speed: speed.unwrap_or(0.0),
        id,
        ..Default::default()
    };
    let frames = ipc.frame_subscriber(&layout)?;
    let injector = ipc.injector(&layout)?;
    for _attempt in 0..3 {
        injector.send(&slot, pliant_sdk::as_bytes(&target))?;
        let until = std::time::Instant::now() + Duration::from_millis(500);
        while std::time::Instant::now() < until {
            while let Ok(Some(sample)) = frames.receive() {
                let words = sample.payload();
                let bytes = pliant_runtime::frame::words_as_bytes(words);
                let Some(seen) = slot.read::<CartesianTarget>(bytes) else {
                    continue;
                };
                if seen.id == id {
                    let taken = format!(
                        "target #{id} ({:.3}, {:.3}, {:.3}) m sent to `{}` of pipeline `{}`, taken at tick {}",
                        position[0],
                        position[1],
                        position[2],
                        slot.qualified(),
                        layout.pipeline,
                        seen.header.seq
                    );
                    let first = bytes.to_vec();
                    drop(sample);
                    return await_decision(&ipc, &layout, &frames, &first, id, timeout)
                        .map(|verdict| format!("{taken}; {verdict}"))
                        .map_err(|why| format!("{taken}, and {why}"));
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    Err(format!(
        "pipeline `{}` did not take the target within 1.5 s; is it still running?",
        layout.pipeline
    ))
}

/// The port `port` names (`stage.port`), or the running pipeline's only port of type `T`,
/// checked to carry `T` and to take values from other processes.
fn injectable_port<T: pliant_sdk::Message>(
    ipc: &transport::IpcNode,
    port: Option<&str>,
    timeout: Duration,
) -> Result<
    (
        pliant_runtime::frame::FrameLayout,
        pliant_runtime::frame::PortSlot,
    ),
    String,
> {
    let name = pliant_sdk::type_label(T::TYPE_ID);
    let of_type = |l: &pliant_runtime::frame::FrameLayout| {
        l.slots.iter().filter(|s| s.type_id == T::TYPE_ID).count() == 1
    };
    let layout = match port {
        Some(p) => ipc.find_port(p, timeout)?,
        None => ipc.find_layout_among_running(of_type, timeout).map_err(|seen| {
            if seen.is_empty() {
                ipc.nothing_running().to_string()
            } else {
                format!(
                    "no running pipeline has exactly one {name} port; name one with --port stage.port"
                )
            }
        })?,
    };
    let slot = match port {
        Some(p) => layout.find(p),
        None => layout.slots.iter().find(|s| s.type_id == T::TYPE_ID),
    }
    .expect("found")
    .clone();
    if slot.type_id != T::TYPE_ID {
        return Err(format!(
            "type mismatch: `{}` carries {}, not {name}",
            slot.qualified(),
            pliant_sdk::type_label(slot.type_id)
        ));
    }
    if !slot.injectable {
        return Err(format!(
            "port `{}` does not take values from other processes; the pipeline file must list it, e.g. `injectable: [\"{}\"]` on stage `{}`",
            slot.qualified(),
            slot.port,
            slot.stage
        ));
    }
    Ok((layout, slot))
}

/// `pliant send bias`: asks the sensor stage to bias its sensor and waits for its answer.
fn send_bias(port: Option<String>, limit: Duration) -> Result<String, String> {
    use pliant_sdk::{DeviceCommand, DeviceCommandCode, DeviceCommandResult};
    let ipc = transport::IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-send-{}", std::process::id()),
    )?;
    let timeout = limit.as_secs_f64();
    let (layout, slot) = injectable_port::<DeviceCommand>(&ipc, port.as_deref(), limit)?;
    let frames = ipc.frame_subscriber(&layout)?;
    let injector = ipc.injector(&layout)?;
    // The port's present value: its `done` and `result` are kept, so only a new id is news.
    let t0 = std::time::Instant::now();
    let present = loop {
        if let Ok(Some(sample)) = frames.receive() {
            let bytes = pliant_runtime::frame::words_as_bytes(sample.payload());
            if let Some(v) = slot.read::<DeviceCommand>(bytes) {
                break v;
            }
        }
        if t0.elapsed() > limit {
            return Err(format!(
                "pipeline `{}` sent no frame within {timeout} s; is it still running?",
                layout.pipeline
            ));
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let id = (pliant_runtime::scheduler::monotonic_ns() % 1_000_000_000) as u32 | 0x4000_0000;
    let request = present.asking(id, DeviceCommandCode::BIAS);
    let mut last_send: Option<std::time::Instant> = None;
    loop {
        // Sent again until answered: a sample sent before the pipeline's subscriber saw this
        // new publisher can be lost; the stage answers an id once.
        if last_send.is_none_or(|t| t.elapsed() > Duration::from_millis(300)) {
            injector.send(&slot, pliant_sdk::as_bytes(&request))?;
            last_send = Some(std::time::Instant::now());
        }
        while let Ok(Some(sample)) = frames.receive() {
            let bytes = pliant_runtime::frame::words_as_bytes(sample.payload());
            let Some(seen) = slot.read::<DeviceCommand>(bytes) else {
                continue;
            };
            if seen.done != id {
                continue;
            }
            let at = format!(
                "`{}` of pipeline `{}` at tick {}",
                slot.stage, layout.pipeline, seen.header.seq
            );
            return match seen.result {
                DeviceCommandResult::DONE => Ok(format!(
                    "sensor biased by {at}: its present reading is now zero"
                )),
                DeviceCommandResult::UNKNOWN_COMMAND => Err(format!(
                    "{at} does not know the bias command (is it a force/torque sensor stage?)"
                )),
                other => Err(format!(
                    "the bias failed in {at} ({other}); the pipeline's log says why"
                )),
            };
        }
        if t0.elapsed() > limit {
            return Err(format!(
                "stage `{}` of pipeline `{}` did not answer the bias request within {timeout} s; is it running?",
                slot.stage, layout.pipeline
            ));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// What the pipeline's safety stage (the one `ModeReport` port) decided about target `id`:
/// Ok with "accepted" or "queued", Err with the reason it was rejected. Without a mode report
/// in the pipeline there is nobody to decide, and the target counts as taken.
fn await_decision(
    ipc: &transport::IpcNode,
    target_layout: &pliant_runtime::frame::FrameLayout,
    target_frames: &transport::FrameSubscriber,
    taken_frame: &[u8],
    id: u32,
    timeout: Duration,
) -> Result<String, String> {
    use pliant_sdk::{Message, ModeReport, SafetyEvent};
    let has_report = |l: &pliant_runtime::frame::FrameLayout| {
        l.slots
            .iter()
            .filter(|s| s.type_id == ModeReport::TYPE_ID)
            .count()
            == 1
    };
    let other;
    let (layout, frames, first) =
        if has_report(target_layout) {
            (target_layout, target_frames, Some(taken_frame))
        } else {
            let pipeline = target_layout.pipeline.clone();
            match ipc.find_layout(
                |l| l.pipeline == pipeline && has_report(l),
                Duration::from_secs(1),
            ) {
                Ok(l) => {
                    other = (ipc.frame_subscriber(&l).map_err(|e| e.to_string())?, l);
                    (&other.1, &other.0, None)
                }
                Err(_) => return Ok(
                    "the pipeline has no safety stage (no ModeReport port) to accept or refuse it"
                        .into(),
                ),
            }
        };
    let slot = layout
        .slots
        .iter()
        .find(|s| s.type_id == ModeReport::TYPE_ID)
        .expect("found");
    let by = slot.stage.as_str();
    let verdict = |bytes: &[u8]| -> Option<Result<String, String>> {
        let report = slot.read::<ModeReport>(bytes)?;
        if report.decided_id != id {
            return None;
        }
        Some(match report.event {
            SafetyEvent::TARGET_QUEUED => Ok(format!(
                "queued by `{by}` (the sensor is taring): it is taken when the arm is ready"
            )),
            SafetyEvent::TARGET_REJECTED => Err(format!(
                "rejected by `{by}`: {} (the pipeline's output gives the numbers)",
                report.refusal
            )),
            // Accepted — or accepted and already further along (contact, detour, reached).
            _ => Ok(format!("accepted by `{by}`")),
        })
    };
    if let Some(v) = first.and_then(verdict) {
        return v;
    }
    let deadline = std::time::Instant::now() + timeout.max(Duration::from_secs(1));
    while std::time::Instant::now() < deadline {
        while let Ok(Some(sample)) = frames.receive() {
            if let Some(v) = verdict(pliant_runtime::frame::words_as_bytes(sample.payload())) {
                return v;
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Err(format!(
        "`{}` said nothing about it within {:.1} s",
        slot.stage,
        timeout.max(Duration::from_secs(1)).as_secs_f64()
    ))
}
