//! `pliant top`: every group of a running pipeline in a terminal (ratatui) — per stage the
//! step time mean / p99 / max and errors, per group its state, ticks, overruns and deadline
//! misses per link, and the safety stage's mode, target and collisions. It reads the snapshots
//! the groups publish four times a second (`pliant_runtime::scheduler::status`), the
//! supervisor's states of the groups, and the mode report from the frames; `--once --json`
//! prints one snapshot for scripts.

use std::time::{Duration, Instant};

use pliant_runtime::frame::FrameLayout;
use pliant_runtime::scheduler::status::{GroupStatus, unix_ms};
use pliant_runtime::transport::{self, IpcNode, SUPERVISOR_STATUS};
use serde::Serialize;

/// One group in a snapshot.
#[derive(Serialize)]
pub struct GroupView {
    /// Group name.
    pub group: String,
    /// `running`, `restarting`, `failed: …`, `done`, or `not responding` (no snapshot for
    /// over a second and no supervisor to say why).
    pub state: String,
    /// Restarts so far (from the supervisor).
    pub restarts: u32,
    /// Its last snapshot, if any came.
    pub status: Option<GroupStatus>,
    /// Age of that snapshot [s].
    pub age_s: Option<f64>,
}

/// The safety stage as the mode report says.
#[derive(Serialize)]
pub struct SafetyView {
    /// Its port.
    pub port: String,
    /// The tick of the report.
    pub tick: u64,
    /// Mode (`STANDBY`, `MOTION`, …).
    pub mode: String,
    /// Last event.
    pub event: String,
    /// Current target id (0: none) and position [m].
    pub target_id: u32,
    /// Target [m].
    pub target: [f64; 3],
    /// Contacts since the target was accepted.
    pub collisions: u32,
    /// Detours since the target was accepted.
    pub detours: u32,
    /// Largest contact force since then [N].
    pub peak_force_n: f64,
}

/// One look at a pipeline.
#[derive(Serialize)]
pub struct Snapshot {
    /// Pipeline name.
    pub pipeline: String,
    /// Every group.
    pub groups: Vec<GroupView>,
    /// The safety stage, when the pipeline has one mode report.
    pub safety: Option<SafetyView>,
    /// The named values of the stages in the safety stage's group (`Stage::VALUES`): per
    /// stage, each name and its value at the last frame seen.
    pub values: Vec<(String, Vec<(String, f64)>)>,
}

/// Readers of one pipeline's snapshots.
struct Watcher {
    pipeline: String,
    groups: Vec<(String, transport::StatusSubscriber)>,
    supervisor: Option<transport::StatusSubscriber>,
    latest: Vec<Option<GroupStatus>>,
    states: Vec<(String, String, u32)>,
    safety: Option<(pliant_runtime::frame::PortSlot, transport::FrameSubscriber)>,
    last_safety: Option<SafetyView>,
    /// The named-values slots of that group's frame, and what they held last.
    value_slots: Vec<pliant_runtime::frame::PortSlot>,
    last_values: Vec<(String, Vec<(String, f64)>)>,
}

impl Watcher {
    fn new(ipc: &IpcNode, pipeline: Option<&str>, timeout: Duration) -> Result<Watcher, String> {
        let t0 = Instant::now();
        let services = loop {
            let all = ipc.status_services();
            let names: std::collections::BTreeSet<&str> =
                all.iter().map(|(p, _)| p.as_str()).collect();
            let chosen = match pipeline {
                Some(p) if names.contains(p) => Some(p.to_string()),
                Some(_) => None,
                None if names.len() == 1 => names.first().map(|s| s.to_string()),
                None if names.len() > 1 => {
                    return Err(format!(
                        "{} pipelines are running ({}); name one with --pipeline",
                        names.len(),
                        names.into_iter().collect::<Vec<_>>().join(", ")
                    ));
                }
                None => None,
            };
            if let Some(p) = chosen {
                break all.into_iter().filter(|(q, _)| *q == p).collect::<Vec<_>>();
            }
            if t0.elapsed() > timeout {
                return Err(match pipeline {
                    Some(p) => format!("pipeline `{p}` is not running (no group says how it is)"),
                    None => ipc.nothing_running().to_string(),
                });
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let pipeline_name = services[0].0.clone();
        let mut groups = Vec::new();
        let mut supervisor = None;
        for (p, g) in &services {
            let sub = ipc.status_subscriber(p, g).map_err(|e| e.to_string())?;
            if g == SUPERVISOR_STATUS {
                supervisor = Some(sub);
            } else {
                groups.push((g.clone(), sub));
            }
        }
        // The group with the mode report: listened for until found, or until every group of the
        // pipeline has announced its layout without one (a loaded machine announces slowly).
        let has_mode = |l: &FrameLayout| l.slots.iter().any(|s| s.type_id == mode_report_id());
        let announced = std::cell::RefCell::new(std::collections::BTreeSet::new());
        let value_slots = std::cell::RefCell::new(Vec::new());
        let safety = ipc
            .find_layout(
                |l| {
                    if l.pipeline != pipeline_name {
                        return false;
                    }
                    let mut seen = announced.borrow_mut();
                    seen.insert(l.group.clone());
                    has_mode(l) || seen.len() >= groups.len()
                },
                timeout
                    .saturating_sub(t0.elapsed())
                    .max(Duration::from_millis(500)),
            )
            .ok()
            .filter(|l| has_mode(l))
            .and_then(|l| {
                let slot = l
                    .slots
                    .iter()
                    .find(|s| s.type_id == mode_report_id())?
                    .clone();
                *value_slots.borrow_mut() = l
                    .slots
                    .iter()
                    .filter(|s| s.type_id == pliant_runtime::frame::STAGE_VALUES_TYPE_ID)
                    .cloned()
                    .collect();
                Some((slot, ipc.frame_subscriber(&l).ok()?))
            });
        let n = groups.len();
        Ok(Watcher {
            pipeline: pipeline_name,
            groups,
            supervisor,
            latest: vec![None; n],
            states: Vec::new(),
            safety,
            last_safety: None,
            value_slots: value_slots.into_inner(),
            last_values: Vec::new(),
        })
    }

    /// Takes whatever arrived.
    fn poll(&mut self) {
        for (k, (_, sub)) in self.groups.iter().enumerate() {
            while let Ok(Some(s)) = sub.receive() {
                if let Some(st) = std::str::from_utf8(s.payload())
                    .ok()
                    .and_then(GroupStatus::decode)
                {
                    self.latest[k] = Some(st);
                }
            }
        }
        if let Some(sub) = &self.supervisor {
            while let Ok(Some(s)) = sub.receive() {
                if let Some(states) = std::str::from_utf8(s.payload())
                    .ok()
                    .and_then(|t| ron::from_str(t).ok())
                {
                    self.states = states;
                }
            }
        }
        if let Some((slot, frames)) = &self.safety {
            while let Ok(Some(s)) = frames.receive() {
                let bytes = pliant_runtime::frame::words_as_bytes(s.payload());
                self.last_values = self
                    .value_slots
                    .iter()
                    .filter_map(|v| {
                        v.read_values(bytes)
                            .map(|(_, vals)| (v.stage.clone(), vals))
                    })
                    .collect();
                if let Some(r) = slot.read::<pliant_sdk::ModeReport>(bytes) {
                    self.last_safety = Some(SafetyView {
                        port: slot.qualified(),
                        tick: r.header.seq,
                        mode: format!("{:?}", r.mode),
                        event: format!("{:?}", r.event),
                        target_id: r.target_id,
                        target: r.target,
                        collisions: r.collisions,
                        detours: r.detours,
                        peak_force_n: r.peak_force,
                    });
                }
            }
        }
    }

    fn snapshot(&mut self) -> Snapshot {
        let now = unix_ms();
        let groups = self
            .groups
            .iter()
            .zip(&self.latest)
            .map(|((name, _), st)| {
                let age_s = st
                    .as_ref()
                    .map(|s| now.saturating_sub(s.sent_at_ms) as f64 / 1e3);
                let (supervised, restarts) = self
                    .states
                    .iter()
                    .find(|(g, _, _)| g == name)
                    .map(|(_, s, r)| (Some(s.clone()), *r))
                    .unwrap_or((None, 0));
                // A group whose process is gone has ended; one that is there and silent
                // does not respond.
                let gone = st.as_ref().is_some_and(|s| {
                    // SAFETY: signal 0 only asks whether the process exists.
                    s.pid > 0 && unsafe { libc::kill(s.pid as i32, 0) } != 0
                });
                let state = match (supervised, age_s) {
                    (Some(s), _) => s,
                    (None, Some(a)) if a < 1.5 => "running".into(),
                    (None, Some(a)) if gone => format!("ended ({a:.0} s ago)"),
                    (None, Some(a)) => format!("not responding for {a:.1} s"),
                    (None, None) => "not responding".into(),
                };
                GroupView {
                    group: name.clone(),
                    state,
                    restarts,
                    status: st.clone(),
                    age_s,
                }
            })
            .collect();
        Snapshot {
            pipeline: self.pipeline.clone(),
            groups,
            safety: self.last_safety.take(),
            values: self.last_values.clone(),
        }
    }
}

fn mode_report_id() -> u64 {
    use pliant_sdk::Message as _;
    pliant_sdk::ModeReport::TYPE_ID
}

/// `pliant top`.
/// `pliant top`.
#[derive(clap::Args)]
pub struct TopArgs {
    /// Reach a pipeline on another machine (`--remote ENDPOINT`).
    #[command(flatten)]
    pub remote: crate::bridge::RemoteArgs,
    /// The pipeline, when more than one runs.
    #[arg(long)]
    pub pipeline: Option<String>,
    /// Print one snapshot and exit (for scripts; with `--json`, as JSON).
    #[arg(long)]
    pub once: bool,
    /// With `--once`: JSON.
    #[arg(long, requires = "once")]
    pub json: bool,
    /// How long to wait for a running pipeline [s].
    #[arg(long, default_value = "5", value_parser = crate::args::wait)]
    pub timeout: Duration,
}

pub fn run(a: &TopArgs) -> Result<crate::error::Done, crate::error::CliError> {
    top(a.pipeline.as_deref(), a.once, a.json, a.timeout)
        .map(crate::error::Done::Said)
        .map_err(crate::error::CliError::Failed)
}

fn top(
    pipeline: Option<&str>,
    once: bool,
    json: bool,
    timeout: Duration,
) -> Result<String, String> {
    let ipc = IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-top-{}", std::process::id()),
    )
    .map_err(|e| e.to_string())?;
    let mut w = Watcher::new(&ipc, pipeline, timeout)?;
    if once {
        // Every group's next snapshot (they come four times a second of pipeline time).
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_millis(1200) {
            w.poll();
            // A snapshot kept from an earlier watch is old: wait for this one's.
            let now = unix_ms();
            if w.latest.iter().all(|s| {
                s.as_ref()
                    .is_some_and(|s| now.saturating_sub(s.sent_at_ms) < 1000)
            }) && (w.safety.is_none() || w.last_safety.is_some())
                && (w.supervisor.is_none() || !w.states.is_empty())
            {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let snap = w.snapshot();
        return Ok(if json {
            serde_json::to_string_pretty(&snap).expect("a snapshot serializes")
        } else {
            text(&snap)
        });
    }
    interactive(&mut w)?;
    Ok(String::new())
}

/// A snapshot as plain text (`--once`).
fn text(s: &Snapshot) -> String {
    let mut out = format!("pipeline `{}`\n", s.pipeline);
    if let Some(v) = &s.safety {
        out.push_str(&format!(
            "safety ({}) at tick {}: {} (last event {}), target #{} ({:.3}, {:.3}, {:.3}) m, {} collisions, {} detours, peak {:.2} N\n",
            v.port, v.tick, v.mode, v.event, v.target_id, v.target[0], v.target[1], v.target[2], v.collisions, v.detours, v.peak_force_n
        ));
    }
    for g in &s.groups {
        match &g.status {
            Some(st) => {
                out.push_str(&format!(
                    "group `{}`: {} (pid {}, {} restarts), tick {}, {:.1} s, {} overruns{}\n",
                    g.group,
                    g.state,
                    st.pid,
                    g.restarts,
                    st.tick,
                    st.pipeline_s,
                    st.overruns,
                    st.links
                        .iter()
                        .map(|(from, m)| format!(", {m} deadline misses from `{from}`"))
                        .collect::<String>()
                ));
                out.push_str(&format!(
                    "  {:<16} {:<16} {:>9} {:>6} {:>9} {:>9} {:>9}\n",
                    "stage", "plugin", "steps", "errors", "mean µs", "p99 µs", "max µs"
                ));
                for t in &st.stages {
                    out.push_str(&format!(
                        "  {:<16} {:<16} {:>9} {:>6} {:>9.2} {:>9.2} {:>9.2}{}\n",
                        t.name,
                        t.plugin,
                        t.steps,
                        t.errors,
                        t.mean_us,
                        t.p99_us,
                        t.max_us,
                        t.until_tick
                            .map_or(String::new(), |u| format!("  until tick {u} (swapped out)"))
                    ));
                }
                if let Some(e) = &st.last_event {
                    out.push_str(&format!("  last event: {e}\n"));
                }
            }
            None => out.push_str(&format!("group `{}`: {}\n", g.group, g.state)),
        }
    }
    for (stage, values) in &s.values {
        out.push_str(&format!("values of `{stage}`: {}\n", values_text(values)));
    }
    out
}

/// `name: value, …` with values rounded for reading.
fn values_text(values: &[(String, f64)]) -> String {
    values
        .iter()
        .map(|(n, v)| format!("{n}: {v:.4}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The live view, until `q`, Esc or Ctrl-C.
fn interactive(w: &mut Watcher) -> Result<(), String> {
    use ratatui::crossterm::event::{self, Event, KeyCode, KeyModifiers};
    use ratatui::layout::{Constraint, Layout};
    use ratatui::style::{Modifier, Style};
    use ratatui::widgets::{Block, Borders, Paragraph, Row, Table};
    let mut terminal = ratatui::try_init().map_err(|e| format!("cannot use the terminal: {e}"))?;
    let result = (|| -> std::io::Result<()> {
        let mut last = Instant::now() - Duration::from_secs(1);
        let mut snap = w.snapshot();
        loop {
            if last.elapsed() >= Duration::from_millis(250) {
                w.poll();
                snap = w.snapshot();
                last = Instant::now();
            }
            terminal.draw(|f| {
                let head = match &snap.safety {
                    Some(v) => format!(
                        "{}  tick {}  mode {} ({})  target #{} ({:.3}, {:.3}, {:.3}) m  collisions {}  detours {}  peak {:.2} N",
                        snap.pipeline, v.tick, v.mode, v.event, v.target_id, v.target[0], v.target[1], v.target[2], v.collisions, v.detours, v.peak_force_n
                    ),
                    None => snap.pipeline.clone(),
                };
                let head = if snap.values.is_empty() {
                    head
                } else {
                    format!(
                        "{head}\n{}",
                        snap.values
                            .iter()
                            .map(|(stage, v)| format!("{stage}: {}", values_text(v)))
                            .collect::<Vec<_>>()
                            .join("   ")
                    )
                };
                // Cells first, so each column is as wide as what it holds (names are not cut
                // while the right of the screen stays empty).
                let mut cells: Vec<(Vec<String>, bool)> = Vec::new();
                for g in &snap.groups {
                    let (tick, overruns, links) = g.status.as_ref().map_or(
                        (String::new(), String::new(), String::new()),
                        |s| {
                            (
                                s.tick.to_string(),
                                s.overruns.to_string(),
                                s.links
                                    .iter()
                                    .map(|(f, m)| format!("{f}: {m} missed"))
                                    .collect::<Vec<_>>()
                                    .join(", "),
                            )
                        },
                    );
                    cells.push((
                        vec![
                            format!("group {}", g.group),
                            g.state.clone(),
                            format!("tick {tick}"),
                            format!("overruns {overruns}"),
                            format!("restarts {}", g.restarts),
                            String::new(),
                            links,
                        ],
                        true,
                    ));
                    for t in g.status.iter().flat_map(|s| &s.stages) {
                        cells.push((
                            vec![
                                format!("  {}", t.name),
                                t.plugin.clone(),
                                format!("{:.2}", t.mean_us),
                                format!("{:.2}", t.p99_us),
                                format!("{:.2}", t.max_us),
                                t.errors.to_string(),
                                match (t.panicked_at, t.until_tick) {
                                    (_, Some(u)) => format!("swapped out at tick {u}"),
                                    (Some(p), None) => format!("panicked at {p}"),
                                    (None, None) => String::new(),
                                },
                            ],
                            false,
                        ));
                    }
                }
                let header = ["stage", "plugin", "mean µs", "p99 µs", "max µs", "errors", ""];
                let widths: Vec<u16> = (0..header.len())
                    .map(|k| {
                        cells
                            .iter()
                            .map(|(c, _)| c[k].chars().count())
                            .chain([header[k].chars().count()])
                            .max()
                            .unwrap_or(0) as u16
                            + 2
                    })
                    .collect();
                let width = |k: usize| widths[k];
                let rows: Vec<Row> = cells
                    .into_iter()
                    .map(|(c, bold)| {
                        let r = Row::new(c);
                        if bold {
                            r.style(Style::default().add_modifier(Modifier::BOLD))
                        } else {
                            r
                        }
                    })
                    .collect();
                let [top, body] =
                    Layout::vertical([Constraint::Length(4), Constraint::Min(0)]).areas(f.area());
                f.render_widget(
                    Paragraph::new(head).block(Block::default().borders(Borders::ALL).title("pliant top (q to quit)")),
                    top,
                );
                let table = Table::new(
                    rows,
                    [
                        Constraint::Length(width(0)),
                        Constraint::Length(width(1)),
                        Constraint::Length(width(2)),
                        Constraint::Length(width(3)),
                        Constraint::Length(width(4)),
                        Constraint::Length(width(5)),
                        Constraint::Min(10),
                    ],
                )
                .header(
                    Row::new(header.to_vec())
                        .style(Style::default().add_modifier(Modifier::UNDERLINED)),
                )
                .block(Block::default().borders(Borders::ALL));
                f.render_widget(table, body);
            })?;
            if event::poll(Duration::from_millis(100))?
                && let Event::Key(k) = event::read()?
                && (matches!(k.code, KeyCode::Char('q') | KeyCode::Esc)
                    || (k.code == KeyCode::Char('c')
                        && k.modifiers.contains(KeyModifiers::CONTROL)))
            {
                return Ok(());
            }
        }
    })();
    ratatui::restore();
    result.map_err(|e| format!("terminal: {e}"))
}
