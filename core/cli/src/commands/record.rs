//! `pliant record`: a process beside the loop that writes every port of a running pipeline
//! (every group) to an MCAP file. Per port a channel `/<stage>/<port>` in `json` with a
//! `jsonschema` generated from the message catalog (Foxglove and Lichtblick plot every field);
//! per group the exact frame bytes on `/pliant/frame/<group>` with the layout as the schema, for
//! bit-exact replay; metadata `pliant` with the pipeline's text, layouts, plugins and rate.
//! Log time is the tick's time of validity, sequence the tick. Chunks (lz4) close every
//! second or every 4 MiB, whichever comes first (on the simulated clock too, where frames never
//! stop coming), so a recorder killed outright loses at most the last second. Encoding happens here,
//! never in the loop; the loop waits for a recorder only on the simulated clock
//! (`pliant_runtime::scheduler::recorder`).

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pliant_runtime::frame::{FrameHeader, FrameLayout, words_as_bytes};
use pliant_runtime::transport::{self, FrameSubscriber, IpcNode, RECORDER_BUFFER_FRAMES};

use crate::args::Vars;
use crate::children::RecorderProcess;
use crate::encoding;
use crate::error::{CliError, Done};
use crate::recording::{FRAME_ENCODING, LAYOUT_SCHEMA, METADATA};

/// The raw frame channel of `group`.
pub fn frame_topic(group: &str) -> String {
    format!("/pliant/frame/{group}")
}

/// `pliant record`.
#[derive(clap::Args)]
pub struct RecordArgs {
    /// Reach a pipeline on another machine (`--remote ENDPOINT`).
    #[command(flatten)]
    pub remote: crate::bridge::RemoteArgs,
    /// The MCAP file to write.
    #[arg(long, short = 'o', default_value = "recording.mcap")]
    pub out: String,
    /// The pipeline, when more than one runs.
    #[arg(long)]
    pub pipeline: Option<String>,
    /// The pipeline file: its text and plugins go into the metadata, and every group it
    /// has is waited for.
    #[arg(long)]
    pub file: Option<String>,
    #[command(flatten)]
    pub vars: Vars,
    /// Stop after this many seconds (default: when the pipeline ends, or Ctrl-C).
    #[arg(long, value_parser = crate::args::positive_seconds)]
    pub duration: Option<f64>,
    /// How long to wait for a running pipeline [s].
    #[arg(long, default_value = "10", value_parser = crate::args::wait)]
    pub timeout: Duration,
    /// Started by `pliant run --record`: a Ctrl-C (which reaches the whole terminal) lets the
    /// run's last frames in before the file is closed.
    #[arg(long, hide = true)]
    pub follow_run: bool,
    /// The file's stages run in one process (`pliant replay`), whatever its groups: one
    /// group, `main`.
    #[arg(long, hide = true)]
    pub one_process: bool,
    /// How messages are written: `json` (every port, the frames and the 3-D scene; what
    /// `diff` and `replay` read) or `ros2` (the ports ROS 2 has standard types for, `/tf` and
    /// `/robot_description`, as `ros2msg` + `cdr`, for `ros2 bag` and the MCAP ROS 2 readers).
    #[arg(long, value_enum, default_value_t = Encoding::Json)]
    pub encoding: Encoding,
}

/// How `pliant record` writes messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Encoding {
    /// JSON with JSON schemas, the exact frames, the 3-D scene (Foxglove, Lichtblick, pliant).
    Json,
    /// ROS 2 messages (`ros2msg` schemas, `cdr`): what ROS 2 has standard types for.
    Ros2,
}

impl RecordArgs {
    /// This command line as another command starts it ([`RecorderProcess`]; the round trip
    /// of `children.rs`'s tests).
    #[cfg(test)]
    pub fn process(&self) -> RecorderProcess {
        RecorderProcess {
            out: self.out.clone(),
            file: self.file.clone(),
            vars: self.vars.pairs(),
            pipeline: self.pipeline.clone(),
            timeout: self.timeout,
            follow_run: self.follow_run,
            one_process: self.one_process,
            encoding: self.encoding,
        }
    }
}

/// `pliant record`: what it wrote, said on stderr (its stdout stays free).
pub fn run(a: &RecordArgs) -> Result<Done, CliError> {
    record(a).map(Done::Told)
}

/// One group being recorded.
struct Group {
    layout: FrameLayout,
    frames: FrameSubscriber,
    acks: transport::RecordedPublisher,
    /// The frames' channel (none in a ROS 2 recording).
    frame_channel: Option<u16>,
    /// Channel of each slot (same order as `layout.slots`); `None` for a type outside the
    /// catalog (its bytes are in the frame channel only).
    port_channels: Vec<Option<u16>>,
    last_seq: Option<u64>,
    first_seq: Option<u64>,
    missed: u64,
    ended: bool,
}

/// What was written.
#[derive(Debug, Default)]
pub struct RecordSummary {
    /// Frames written, all groups.
    pub frames: u64,
    /// Port messages written.
    pub messages: u64,
    /// Frames the recorder did not get (gaps in the tick numbers).
    pub missed: u64,
    /// Channels.
    pub channels: usize,
    /// Bytes written into the open chunk (before compression).
    pub unflushed_bytes: usize,
}

/// A chunk closes after this many bytes (before compression) or after a second, whichever
/// comes first, however full the queue of frames is.
const CHUNK_BYTES: usize = 4 << 20;
/// Frames taken from one group before the recorder looks at the clock again.
const FRAMES_PER_PASS: u64 = 256;

/// Runs the recorder until the pipeline ends, a signal, or the duration.
fn record(plan: &RecordArgs) -> Result<String, CliError> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).map_err(|e| e.to_string())?;
    }
    let ipc = IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-record-{}", std::process::id()),
    )
    .map_err(|e| e.to_string())?;
    let (mut meta, want_groups, world) = match &plan.file {
        Some(path) => {
            let (meta, mut groups, name, world) = file_metadata(path, &plan.vars.pairs())?;
            if plan.one_process {
                groups = vec!["main".to_string()];
            }
            if plan.pipeline.as_ref().is_some_and(|p| *p != name) {
                return Err(CliError::Failed(format!(
                    "{path} is pipeline `{name}`, not `{}`",
                    plan.pipeline.as_deref().unwrap_or_default()
                )));
            }
            (meta, Some((name, groups)), world)
        }
        None => (
            BTreeMap::new(),
            None,
            Err("no pipeline file (`--file`): no 3-D scene".to_string()),
        ),
    };
    let layouts = find_layouts(
        &ipc,
        plan.timeout,
        plan.pipeline.as_deref(),
        want_groups.as_ref(),
    )?;
    // The file first: an unwritable path is said before anything waits for the recorder.
    let mut writer = create_recording(&plan.out, plan.encoding)?;
    let written = |e: mcap::McapError| write_error(&plan.out, e);
    let mut groups = Vec::new();
    for layout in layouts {
        groups.push(open_group(
            &mut writer,
            &ipc,
            layout,
            &mut meta,
            (plan.encoding, &written),
        )?);
    }
    meta.insert("pipeline".into(), groups[0].layout.pipeline.clone());
    if plan.encoding == Encoding::Ros2 {
        let left: Vec<String> = groups
            .iter()
            .flat_map(|g| {
                g.layout
                    .slots
                    .iter()
                    .zip(&g.port_channels)
                    .filter(|(_, c)| c.is_none())
                    .map(|(s, _)| s.qualified())
            })
            .collect();
        if !left.is_empty() {
            eprintln!(
                "pliant record: ROS 2 has no standard type for {}: not in this recording (`--encoding json`, the default, records every port)",
                left.join(", ")
            );
        }
    }
    let mut scene = match world {
        Ok(world) => Some(SceneChannels::open(
            &mut writer,
            world,
            &groups,
            (plan.encoding, &written),
        )?),
        Err(why) => {
            eprintln!("pliant record: {why}");
            None
        }
    };
    writer
        .write_metadata(&mcap::records::Metadata {
            name: METADATA.into(),
            metadata: meta,
        })
        .map_err(written)?;
    // Listening: the loop may start.
    for g in &groups {
        let _ = g.acks.send_copy(0);
    }
    eprintln!(
        "pliant record: recording pipeline `{}` ({} group{}: {}) to {}",
        groups[0].layout.pipeline,
        groups.len(),
        if groups.len() == 1 { "" } else { "s" },
        groups
            .iter()
            .map(|g| g.layout.group.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        plan.out
    );
    let mut summary = RecordSummary {
        channels: groups
            .iter()
            .map(|g| {
                usize::from(g.frame_channel.is_some()) + g.port_channels.iter().flatten().count()
            })
            .sum::<usize>()
            + scene
                .as_ref()
                .map_or(0, |s| s.channels.iter().flatten().count()),
        ..Default::default()
    };
    let why = record_until_done(
        plan,
        &mut groups,
        &mut writer,
        &mut summary,
        &stop,
        &mut scene,
    )?;
    writer.finish().map_err(written)?;
    let mut inner = writer.into_inner();
    inner
        .flush()
        .map_err(|e| format!("cannot write the recording {}: {e}", plan.out))?;
    let size = inner.stream_position().unwrap_or(0);
    summary.missed = groups.iter().map(|g| g.missed).sum();
    Ok(format!(
        "pliant record: {why}; wrote {} frames ({}), {} port messages on {} channels to {} ({:.2} MB); frames missed: {} (ticks absent between the first and the last: lost by the recorder, or skipped by a group that runs behind its producer)",
        summary.frames,
        ticks_of(&groups),
        summary.messages,
        summary.channels,
        plan.out,
        size as f64 / 1e6,
        summary.missed
    ))
}

/// The recording file, its MCAP writer started (lz4 chunks, committed as they close).
fn create_recording(out: &str, encoding: Encoding) -> Result<mcap::Writer<CommitWriter>, String> {
    let file = std::fs::File::create(out)
        .map_err(|e| format!("cannot create the recording {out}: {e}"))?;
    mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Lz4))
        .chunk_size(None)
        .library(format!("pliant {}", env!("CARGO_PKG_VERSION")))
        .profile(match encoding {
            Encoding::Json => "",
            Encoding::Ros2 => "ros2",
        })
        .create(CommitWriter::new(file))
        .map_err(|e| format!("cannot start the recording {out}: {e}"))
}

/// "Cannot write the recording": with the OS's reason (a full disk), the error's last source.
fn write_error(out: &str, e: mcap::McapError) -> String {
    let mut why = e.to_string();
    let mut source = std::error::Error::source(&e);
    while let Some(inner) = source {
        why = format!("{inner}");
        source = inner.source();
    }
    format!("cannot write the recording {out}: {why}")
}

/// Writes the groups' frames as they come until the pipeline ends, a signal stops it (with
/// `--follow-run`, once the run's last frames are in), `--duration` has passed or no frame
/// came for 5 s; says which. A chunk is closed every second (or at its size), so a SIGKILL
/// loses at most the last second.
fn record_until_done(
    plan: &RecordArgs,
    groups: &mut [Group],
    writer: &mut mcap::Writer<CommitWriter>,
    summary: &mut RecordSummary,
    stop: &AtomicBool,
    scene: &mut Option<SceneChannels>,
) -> Result<String, String> {
    let written = |e: mcap::McapError| write_error(&plan.out, e);
    let t0 = Instant::now();
    let (mut last_flush, mut last_frame) = (Instant::now(), Instant::now());
    let mut stopping: Option<Instant> = None;
    loop {
        let mut got = 0;
        for (k, g) in groups.iter_mut().enumerate() {
            got += take_frames(g, k, writer, summary, scene.as_mut()).map_err(written)?;
        }
        let now = Instant::now();
        if got > 0 {
            last_frame = now;
        }
        if now - last_flush >= Duration::from_secs(1) || summary.unflushed_bytes >= CHUNK_BYTES {
            // Closes the chunk: what a SIGKILL can lose is what came after.
            writer.flush().map_err(written)?;
            last_flush = now;
            summary.unflushed_bytes = 0;
        }
        if groups.iter().all(|g| g.ended) {
            return Ok("the pipeline ended".to_string());
        }
        if stop.load(Ordering::Relaxed) && stopping.is_none() {
            if !plan.follow_run {
                return Ok("stopped by a signal".to_string());
            }
            stopping = Some(now);
        }
        if let Some(at) = stopping
            && (now - at > Duration::from_secs(5)
                || (got == 0 && now - last_frame > Duration::from_millis(300)))
        {
            return Ok("stopped by a signal".to_string());
        }
        if plan
            .duration
            .is_some_and(|d| t0.elapsed().as_secs_f64() >= d)
        {
            return Ok(format!(
                "recorded for {} s",
                plan.duration.unwrap_or_default()
            ));
        }
        if now - last_frame > Duration::from_secs(5) {
            return Ok("no frame for 5 s: the pipeline stopped sending".to_string());
        }
        if got == 0 {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}

/// Per group, the ticks recorded (`main: ticks 1…500, 2 absent`).
fn ticks_of(groups: &[Group]) -> String {
    groups
        .iter()
        .map(|g| match (g.first_seq, g.last_seq) {
            (Some(a), Some(b)) if g.missed > 0 => {
                format!("{}: ticks {a}…{b}, {} absent", g.layout.group, g.missed)
            }
            (Some(a), Some(b)) => format!("{}: ticks {a}…{b}", g.layout.group),
            _ => format!("{}: no ticks", g.layout.group),
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Group `layout`'s channels in the file (its frames, each of its ports), its layout in the
/// metadata, and its subscriber and acknowledgements.
fn open_group<W: Write + Seek>(
    writer: &mut mcap::Writer<W>,
    ipc: &IpcNode,
    layout: FrameLayout,
    meta: &mut BTreeMap<String, String>,
    (encoding, written): (Encoding, &dyn Fn(mcap::McapError) -> String),
) -> Result<Group, String> {
    let text = ron::ser::to_string_pretty(&layout, ron::ser::PrettyConfig::default())
        .expect("a layout serializes");
    meta.insert(format!("layout/{}", layout.group), text.clone());
    let schema = writer
        .add_schema(LAYOUT_SCHEMA, "ron", text.as_bytes())
        .map_err(written)?;
    let frame_channel = match encoding {
        Encoding::Json => Some(
            writer
                .add_channel(
                    schema,
                    &frame_topic(&layout.group),
                    FRAME_ENCODING,
                    &BTreeMap::from([("group".to_string(), layout.group.clone())]),
                )
                .map_err(written)?,
        ),
        Encoding::Ros2 => None,
    };
    let mut port_channels = Vec::new();
    for slot in &layout.slots {
        if encoding == Encoding::Ros2 {
            let channel = match pliant_ros2::ports::port_type(slot.type_id) {
                Some(ros_type) => {
                    let text = pliant_ros2::types::ros2msg_schema(ros_type).expect("a known type");
                    let schema = writer
                        .add_schema(ros_type, "ros2msg", text.as_bytes())
                        .map_err(written)?;
                    Some(
                        writer
                            .add_channel(
                                schema,
                                &format!("/{}/{}", slot.stage, slot.port),
                                "cdr",
                                &BTreeMap::from([
                                    ("group".to_string(), layout.group.clone()),
                                    ("pliant_type".to_string(), slot.type_name.clone()),
                                ]),
                            )
                            .map_err(written)?,
                    )
                }
                None => None,
            };
            port_channels.push(channel);
            continue;
        }
        port_channels.push(match encoding::slot_schema(slot) {
            Some(s) => {
                let schema = writer
                    .add_schema(&slot.type_name, "jsonschema", s.to_string().as_bytes())
                    .map_err(written)?;
                Some(
                    writer
                        .add_channel(
                            schema,
                            &format!("/{}/{}", slot.stage, slot.port),
                            "json",
                            &BTreeMap::from([
                                ("group".to_string(), layout.group.clone()),
                                ("type".to_string(), slot.type_name.clone()),
                            ]),
                        )
                        .map_err(written)?,
                )
            }
            None => None,
        });
    }
    let frames = ipc
        .frame_subscriber_buffered(&layout, RECORDER_BUFFER_FRAMES)
        .map_err(|e| e.to_string())?;
    let acks = ipc
        .recorded_publisher(&layout.pipeline, &layout.group)
        .map_err(|e| e.to_string())?;
    Ok(Group {
        layout,
        frames,
        acks,
        frame_channel,
        port_channels,
        last_seq: None,
        first_seq: None,
        missed: 0,
        ended: false,
    })
}

/// The file under the MCAP writer: bytes reach the file only at a flush, which the recorder
/// does right after closing a chunk, so the file always ends after a whole record — a
/// recorder killed outright leaves the chunks it closed, not the start of an unfinished one
/// (the writer puts a chunk's header first and patches its length at the end).
struct CommitWriter {
    file: BufWriter<std::fs::File>,
    /// Bytes in the file.
    committed: u64,
    /// Bytes after them, not yet written.
    pending: Vec<u8>,
    /// The writer's position.
    pos: u64,
}

impl CommitWriter {
    fn new(file: std::fs::File) -> CommitWriter {
        CommitWriter {
            file: BufWriter::new(file),
            committed: 0,
            pending: Vec::new(),
            pos: 0,
        }
    }
}

impl Write for CommitWriter {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        let at = self
            .pos
            .checked_sub(self.committed)
            .ok_or_else(|| std::io::Error::other("a write before the last flush"))?
            as usize;
        let end = at + data.len();
        if self.pending.len() < end {
            self.pending.resize(end, 0);
        }
        self.pending[at..end].copy_from_slice(data);
        self.pos += data.len() as u64;
        Ok(data.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.write_all(&self.pending)?;
        self.file.flush()?;
        self.committed += self.pending.len() as u64;
        self.pending.clear();
        self.pos = self.pos.max(self.committed);
        Ok(())
    }
}

impl Seek for CommitWriter {
    fn seek(&mut self, to: std::io::SeekFrom) -> std::io::Result<u64> {
        let end = self.committed + self.pending.len() as u64;
        let pos = match to {
            std::io::SeekFrom::Start(p) => p as i128,
            std::io::SeekFrom::End(d) => end as i128 + d as i128,
            std::io::SeekFrom::Current(d) => self.pos as i128 + d as i128,
        };
        if pos < self.committed as i128 || pos > end as i128 {
            return Err(std::io::Error::other("a seek outside the unwritten part"));
        }
        self.pos = pos as u64;
        Ok(self.pos)
    }
}

/// Writes the frames waiting for group `g`; how many.
fn take_frames<W: Write + Seek>(
    g: &mut Group,
    group_index: usize,
    writer: &mut mcap::Writer<W>,
    summary: &mut RecordSummary,
    mut scene: Option<&mut SceneChannels>,
) -> Result<u64, mcap::McapError> {
    let mut n = 0;
    // A bounded pass: on the simulated clock the queue is never empty, and the chunk must
    // still close by size and time.
    while n < FRAMES_PER_PASS
        && let Ok(Some(sample)) = g.frames.receive()
    {
        let words = sample.payload();
        if words.len() < 6 {
            continue;
        }
        let h = FrameHeader::of_words(words);
        if h.layout_hash != g.layout.hash {
            continue;
        }
        match g.last_seq {
            Some(last) if h.seq > last + 1 => g.missed += h.seq - last - 1,
            Some(last) if h.seq <= last => {} // a restarted group counts from its own start
            _ => {}
        }
        g.first_seq.get_or_insert(h.seq);
        g.last_seq = Some(h.seq);
        let bytes = words_as_bytes(words);
        let header = |channel_id| mcap::records::MessageHeader {
            channel_id,
            sequence: h.seq as u32,
            log_time: h.stamp_ns,
            publish_time: h.stamp_ns,
        };
        if let Some(frames) = g.frame_channel {
            writer.write_to_known_channel(&header(frames), bytes)?;
            summary.unflushed_bytes += bytes.len();
        }
        for (slot, channel) in g.layout.slots.iter().zip(&g.port_channels) {
            let Some(channel) = channel else { continue };
            let Some(at) = bytes.get(slot.offset..slot.offset + slot.size) else {
                continue;
            };
            // Only what was produced this tick (a port's header carries its tick).
            let seq = u64::from_ne_bytes(at[..8].try_into().expect("8 bytes"));
            if seq != h.seq {
                continue;
            }
            let message = match g.frame_channel {
                Some(_) => encoding::slot_json(slot, at).map(|v| v.to_string().into_bytes()),
                None => pliant_ros2::ports::port_cdr(slot.type_id, at),
            };
            if let Some(data) = message {
                summary.unflushed_bytes += data.len();
                writer.write_to_known_channel(&header(*channel), &data)?;
                summary.messages += 1;
            }
        }
        if let Some(s) = scene.as_deref_mut() {
            let made = s.scene.on_frame(
                group_index,
                &g.layout,
                bytes,
                (h.seq, h.stamp_ns),
                crate::scene::Wanted::ALL,
            );
            let messages: Vec<(Option<Vec<u8>>, Option<u16>)> = match s.encoding {
                Encoding::Json => vec![
                    (
                        made.robot_description.map(|v| v.to_string().into_bytes()),
                        s.channels[2],
                    ),
                    (made.tf.map(|v| v.to_string().into_bytes()), s.channels[0]),
                    (
                        made.scene.map(|v| v.to_string().into_bytes()),
                        s.channels[1],
                    ),
                ],
                Encoding::Ros2 => vec![
                    (
                        made.robot_description
                            .map(|_| pliant_ros2::ports::string_cdr(&s.scene.world().urdf)),
                        s.channels[2],
                    ),
                    (
                        made.joints.map(|q| {
                            pliant_ros2::ports::tf_cdr(&s.scene.world().robot, &q, h.stamp_ns)
                        }),
                        s.channels[0],
                    ),
                ],
            };
            for (message, channel) in messages {
                if let (Some(data), Some(channel)) = (message, channel) {
                    summary.unflushed_bytes += data.len();
                    writer.write_to_known_channel(&header(channel), &data)?;
                    summary.messages += 1;
                }
            }
        }
        summary.frames += 1;
        n += 1;
        if h.flags & FrameHeader::LAST != 0 {
            g.ended = true;
        }
        if n % 64 == 0 {
            let _ = g.acks.send_copy(h.seq);
        }
    }
    if n > 0
        && let Some(seq) = g.last_seq
    {
        let _ = g.acks.send_copy(seq);
    }
    Ok(n)
}

/// The pipeline file's metadata, its groups and its name.
/// The 3-D scene's channels in the recording.
struct SceneChannels {
    scene: crate::scene::Scene,
    /// `/tf`, `/scene`, `/robot_description` (the order of [`crate::scene::CHANNELS`]); a
    /// ROS 2 recording has no `/scene`.
    channels: [Option<u16>; 3],
    encoding: Encoding,
}

impl SceneChannels {
    /// Adds the scene's channels and the URDF (an attachment) to the recording.
    fn open<W: Write + Seek>(
        writer: &mut mcap::Writer<W>,
        world: crate::scene::World,
        groups: &[Group],
        (encoding, written): (Encoding, &dyn Fn(mcap::McapError) -> String),
    ) -> Result<SceneChannels, String> {
        let mut channels = [None; 3];
        for (k, (topic, name, schema)) in crate::scene::CHANNELS.iter().enumerate() {
            // In ROS 2's types: /tf and the URDF as a string; the markers have none.
            let ros_type = match (encoding, *topic) {
                (Encoding::Json, _) => None,
                (Encoding::Ros2, crate::scene::TF_TOPIC) => Some("tf2_msgs/msg/TFMessage"),
                (Encoding::Ros2, crate::scene::ROBOT_DESCRIPTION_TOPIC) => {
                    Some("std_msgs/msg/String")
                }
                (Encoding::Ros2, _) => continue,
            };
            let (schema, message_encoding) = match ros_type {
                None => (
                    writer
                        .add_schema(name, "jsonschema", schema.as_bytes())
                        .map_err(written)?,
                    "json",
                ),
                Some(t) => (
                    writer
                        .add_schema(
                            t,
                            "ros2msg",
                            pliant_ros2::types::ros2msg_schema(t)
                                .expect("a known type")
                                .as_bytes(),
                        )
                        .map_err(written)?,
                    "cdr",
                ),
            };
            channels[k] = Some(
                writer
                    .add_channel(
                        schema,
                        topic,
                        message_encoding,
                        &BTreeMap::from([(
                            "made_from".to_string(),
                            "the ports, by the recorder (pliant's 3-D scene)".to_string(),
                        )]),
                    )
                    .map_err(written)?,
            );
        }
        writer
            .attach(&mcap::Attachment {
                log_time: 0,
                create_time: 0,
                name: format!("{}.urdf", world.robot.name),
                media_type: "application/xml".into(),
                data: std::borrow::Cow::Borrowed(world.urdf.as_bytes()),
            })
            .map_err(written)?;
        let layouts: Vec<&FrameLayout> = groups.iter().map(|g| &g.layout).collect();
        Ok(SceneChannels {
            scene: crate::scene::Scene::new(world, &layouts),
            channels,
            encoding,
        })
    }
}

/// The pipeline file's metadata, its groups, its name, and the world its 3-D scene draws (or
/// why there is none).
type FileMetadata = (
    BTreeMap<String, String>,
    Vec<String>,
    String,
    Result<crate::scene::World, String>,
);

fn file_metadata(path: &str, vars: &[(String, String)]) -> Result<FileMetadata, CliError> {
    let mut f = pliant_runtime::config::PipelineFile::load(path)?;
    for (k, v) in vars {
        f.set_var(k, v);
    }
    let text = f.text.clone();
    let plan =
        pliant_runtime::graph::Plan::build(f, &pliant_runtime::plugin::PluginSearch::from_env())?;
    let cfg = &plan.file.config;
    let mut meta = BTreeMap::new();
    meta.insert("pipeline_file".into(), path.to_string());
    meta.insert("pipeline_text".into(), text);
    meta.insert(
        "vars".into(),
        vars.iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join("\n"),
    );
    meta.insert("rate_hz".into(), cfg.rate_hz.to_string());
    meta.insert("clock".into(), format!("{:?}", cfg.clock));
    meta.insert(
        "plugins".into(),
        plan.stages
            .iter()
            .map(|s| {
                format!(
                    "{} = {} {} ({})",
                    s.name,
                    s.plugin.name,
                    s.plugin.version,
                    s.plugin.path.display()
                )
            })
            .collect::<Vec<_>>()
            .join("\n"),
    );
    meta.insert("pliant_version".into(), env!("CARGO_PKG_VERSION").into());
    let groups = plan.groups.iter().map(|g| g.name.clone()).collect();
    Ok((
        meta,
        groups,
        cfg.name.clone(),
        crate::scene::World::of_plan(&plan),
    ))
}

/// The layouts of every group of the pipeline: those the file names, or every group that
/// announces itself within half a second of the first.
pub fn find_layouts(
    ipc: &IpcNode,
    timeout: Duration,
    pipeline: Option<&str>,
    want: Option<&(String, Vec<String>)>,
) -> Result<Vec<FrameLayout>, String> {
    let pipeline = match (want, pipeline) {
        (Some((name, _)), _) => name.clone(),
        (None, Some(p)) => p.to_string(),
        (None, None) => {
            let first = ipc
                .find_layout(|_| true, timeout)
                .map_err(|_| ipc.nothing_running().to_string())?;
            first.pipeline
        }
    };
    // One search, so the subscribers it opens stay and see each layout announced (every
    // 100 ms per group).
    let found: std::cell::RefCell<Vec<FrameLayout>> = Default::default();
    let first_at: std::cell::Cell<Option<Instant>> = Default::default();
    let outcome = ipc.find_layout(
        |l| {
            if l.pipeline != pipeline {
                return false;
            }
            let mut found = found.borrow_mut();
            if !found.iter().any(|f| f.group == l.group) {
                first_at.set(first_at.get().or(Some(Instant::now())));
                found.push(l.clone());
            }
            match want {
                Some((_, groups)) => groups.iter().all(|g| found.iter().any(|f| f.group == *g)),
                None => first_at
                    .get()
                    .is_some_and(|t| t.elapsed() > Duration::from_millis(500)),
            }
        },
        timeout,
    );
    let found = found.into_inner();
    if outcome.is_ok() {
        return Ok(found);
    }
    Err(if found.is_empty() {
        format!(
            "pipeline `{pipeline}` is not running (waited {:.0} s); start it with `pliant run`",
            timeout.as_secs_f64()
        )
    } else {
        format!(
            "only groups {} of pipeline `{pipeline}` came up within {:.0} s",
            found
                .iter()
                .map(|f| f.group.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            timeout.as_secs_f64()
        )
    })
}

/// The `pliant record` process of `pliant run --record` and `pliant replay --out`.
pub struct Recorder {
    child: std::process::Child,
    out: String,
}

impl Recorder {
    /// Starts `pliant record` for pipeline file `file` with `vars` (`one_process`: its stages
    /// run in one process); the loop then waits until it listens. An unwritable `out` is
    /// said here, before anything waits for a recorder that cannot start.
    pub fn start(
        out: &str,
        file: &str,
        vars: &[(String, String)],
        one_process: bool,
        encoding: Encoding,
    ) -> Result<Recorder, String> {
        std::fs::OpenOptions::new()
            .create(true)
            .truncate(true)
            .write(true)
            .open(out)
            .map_err(|e| format!("cannot create the recording {out}: {e}; choose a path in a folder you may write"))?;
        let child = crate::children::command(
            &RecorderProcess {
                out: out.to_string(),
                file: Some(file.to_string()),
                vars: vars.to_vec(),
                follow_run: true,
                one_process,
                encoding,
                ..RecorderProcess::default()
            }
            .args(),
        )?
        .spawn()
        .map_err(|e| format!("cannot start the recorder: {e}"))?;
        Ok(Recorder {
            child,
            out: out.to_string(),
        })
    }

    /// After the last tick: tells the recorder (it writes what it still holds and closes the
    /// file) and waits for it; an error if the recording failed.
    pub fn finish_result(mut self) -> Result<(), String> {
        let term = |c: &std::process::Child| {
            // SAFETY: signalling our own child.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        };
        term(&self.child);
        let t0 = Instant::now();
        let status = loop {
            match self.child.try_wait() {
                Ok(Some(s)) => break Some(s),
                Ok(None) if t0.elapsed() > Duration::from_secs(10) => {
                    let _ = self.child.kill();
                    break self.child.wait().ok();
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(10)),
                Err(_) => break None,
            }
        };
        match status {
            Some(s) if s.success() => Ok(()),
            _ => Err(format!(
                "the recorder did not finish {} (its message is above)",
                self.out
            )),
        }
    }
}

/// The outcome of a run with `recorder`: the run's, or a failure if the recording failed
/// (the run's summary is printed all the same).
pub fn finish_run(
    recorder: Option<Recorder>,
    run: Result<String, String>,
) -> Result<Done, CliError> {
    match (run, recorder.map(Recorder::finish_result)) {
        (run, None | Some(Ok(()))) => run.map(Done::Said).map_err(CliError::Failed),
        (Ok(summary), Some(Err(e))) => {
            println!("{summary}");
            Err(CliError::Failed(e))
        }
        (Err(run), Some(Err(e))) => {
            eprintln!("error: {e}");
            Err(CliError::Failed(run))
        }
    }
}
