//! `pliant echo`: the values of a port of a running pipeline, live, from another process.

use std::time::Duration;

use pliant_runtime::transport;

use crate::error::{CliError, Done};

/// `pliant echo`.
#[derive(clap::Args)]
pub struct EchoArgs {
    /// Reach a pipeline on another machine (`--remote ENDPOINT`).
    #[command(flatten)]
    pub remote: crate::bridge::RemoteArgs,
    /// The port, as `stage.port`.
    #[arg(value_parser = port)]
    pub port: String,
    /// Stop after printing this many values.
    #[arg(long, short = 'n')]
    pub count: Option<u64>,
    /// Print at most one value per this many milliseconds (0 prints every tick).
    #[arg(long, default_value_t = 100)]
    pub every_ms: u64,
    /// Fail unless the port carries this message type (e.g. `Wrench`).
    #[arg(long = "type")]
    pub expect_type: Option<String>,
    /// One JSON object per line instead of text: `{"tick", "age_ticks" (0 fresh, null never
    /// written), "port", "type", "value"}`, the value as the recorder writes it (field names of
    /// the catalog, SI units, codes as numbers, NaN as null).
    #[arg(long)]
    pub json: bool,
    /// How long to wait for a running pipeline [s].
    #[arg(long, default_value = "5", value_parser = crate::args::wait)]
    pub timeout: Duration,
}

/// `stage.port`.
pub fn port(text: &str) -> Result<String, String> {
    if text.contains('.') {
        Ok(text.to_string())
    } else {
        Err(format!(
            "`{text}` is not a port; write `stage.port`, for example `calibration.wrench`"
        ))
    }
}

pub fn run(a: &EchoArgs) -> Result<Done, CliError> {
    echo(a)
        .map(|()| Done::Said(String::new()))
        .map_err(CliError::Failed)
}

fn echo(a: &EchoArgs) -> Result<(), String> {
    let (port, count, every_ms, timeout) = (a.port.as_str(), a.count, a.every_ms, a.timeout);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, stop.clone());
    }
    let ipc = transport::IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-echo-{}", std::process::id()),
    )?;
    let layout = ipc.find_port(port, timeout)?;
    let slot = layout.find(port).expect("find_port checked").clone();
    let info = pliant_sdk::MessageInfo::by_id(slot.type_id);
    let label = if slot.type_id == pliant_runtime::frame::STAGE_VALUES_TYPE_ID {
        format!("named values: {}", slot.value_names.join(", "))
    } else {
        info.map_or(slot.type_name.clone(), |m| m.short_name.to_string())
    };
    if let Some(t) = &a.expect_type {
        let wanted = pliant_sdk::MessageInfo::by_name(t).ok_or_else(|| {
            let names: Vec<&str> = pliant_sdk::CATALOG.iter().map(|m| m.short_name).collect();
            format!(
                "unknown message type `{t}`; the catalog has: {}",
                names.join(", ")
            )
        })?;
        if wanted.type_id != slot.type_id {
            return Err(format!(
                "type mismatch: `{port}` carries {label}, not {}",
                wanted.short_name
            ));
        }
    }
    if let Some(m) = info
        && m.size != slot.size
    {
        return Err(format!(
            "`{port}` says {label} is {} bytes but this pliant's catalog says {}; rebuild one of them",
            slot.size, m.size
        ));
    }
    let subscriber = ipc.frame_subscriber(&layout)?;
    eprintln!("echo {port} ({label}) from pipeline `{}`", layout.pipeline);
    let mut printed = 0u64;
    let mut last_print: Option<std::time::Instant> = None;
    let mut last_frame = std::time::Instant::now();
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let mut got = false;
        while let Ok(Some(sample)) = subscriber.receive() {
            got = true;
            last_frame = std::time::Instant::now();
            let words = sample.payload();
            let bytes = pliant_runtime::frame::words_as_bytes(words);
            if bytes.len() < layout.bytes() {
                return Err("received a frame shorter than its layout".into());
            }
            let Some(header) = pliant_runtime::frame::FrameHeader::read(bytes) else {
                return Err("received a frame shorter than its header".into());
            };
            if header.layout_hash != layout.hash {
                return Err("the pipeline's layout changed; run echo again".into());
            }
            let tick = header.seq;
            let now = std::time::Instant::now();
            if every_ms > 0 && last_print.is_some_and(|t| now - t < Duration::from_millis(every_ms))
            {
                continue;
            }
            last_print = Some(now);
            let msg = &bytes[slot.offset..slot.offset + slot.size];
            let age =
                pliant_runtime::frame::staleness(pliant_runtime::frame::message_seq(msg, 0), tick);
            if a.json {
                println!("{}", json_line(&slot, info, tick, age, msg));
            } else {
                println!(
                    "tick {tick} [{}] {}",
                    age_text(age),
                    text_of(&slot, info, bytes, msg)
                );
            }
            printed += 1;
            if count.is_some_and(|c| printed >= c) {
                return Ok(());
            }
        }
        if !got {
            if last_frame.elapsed() > timeout {
                return Err(format!(
                    "no frame from pipeline `{}` for {:.1} s; it has stopped",
                    layout.pipeline,
                    timeout.as_secs_f64()
                ));
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    Ok(())
}

/// "fresh", "stale N ticks" or "never written".
fn age_text(age: Option<u32>) -> String {
    match age {
        None => "never written".to_string(),
        Some(0) => "fresh".to_string(),
        Some(n) => format!("stale {n} ticks"),
    }
}

/// The value as text: a stage's named values by name, a catalog message as the catalog
/// prints it, anything else as bytes.
fn text_of(
    slot: &pliant_runtime::frame::PortSlot,
    info: Option<&pliant_sdk::MessageInfo>,
    frame: &[u8],
    msg: &[u8],
) -> String {
    match (slot.read_values(frame), info) {
        (Some((_, values)), _) => values
            .iter()
            .map(|(n, v)| format!("{n}: {v}"))
            .collect::<Vec<_>>()
            .join(", "),
        (None, Some(m)) => (m.format)(msg),
        (None, None) => format!("{msg:02x?}"),
    }
}

/// One line of `--json`: the value as the recorder encodes it (a type outside this build's
/// catalog as its bytes).
fn json_line(
    slot: &pliant_runtime::frame::PortSlot,
    info: Option<&pliant_sdk::MessageInfo>,
    tick: u64,
    age: Option<u32>,
    msg: &[u8],
) -> serde_json::Value {
    let mut line = serde_json::json!({
        "tick": tick,
        "age_ticks": age,
        "port": slot.qualified(),
        "type": info.map_or(slot.type_name.as_str(), |m| m.short_name),
    });
    match crate::encoding::slot_json(slot, msg) {
        Some(v) => line["value"] = v,
        None => line["bytes"] = serde_json::json!(msg),
    }
    line
}
