//! `run_log`: what a run leaves behind. Every tick it appends a CSV row (time, mode, event,
//! wrist position and reference, joints, base-frame force); when the run ends it writes a
//! summary (per target: reached, collisions, detours, peak contact force; path length,
//! duration) and SVG plots like the thesis figures: the wrist path (x–y and x–z views),
//! x/y/z against time, and force against time.
//!
//! The CSV is formatted and written by a thread of its own: `step` only pushes a fixed-size
//! row into a lock-free ring buffer (no file I/O, no lock, no system call in the loop). If the
//! writer falls behind, rows are dropped
//! and counted, never waited for; the summary says how many.
//!
//! The same source builds `chain_run_log` (feature `chain`, plugins/chain_run_log): the log of
//! any serial arm from its URDF (`urdf`, `tip`: the wrist link), one CSV column per joint
//! (`q1_rad` … or `_m` for a prismatic joint).

use std::io::Write;

use pliant_arm::WristKinematics;
use pliant_sdk::{
    Context, ModeReport, SafetyEvent, SafetyMode, Stage, StageError, Tick, Wrench, WristReference,
    inputs, outputs, parse_config,
};
use plotters::prelude::*;

/// The thesis arm, from the pipeline's robot description.
#[cfg(not(feature = "chain"))]
mod arm {
    pub use pliant_arm::wrist::thesis::*;

    pub fn load(
        _: &super::RunLogConfig,
        context: &pliant_sdk::Context<'_>,
    ) -> Result<Arm, pliant_sdk::StageError> {
        pliant_arm::wrist::thesis::load(context)
    }

    pub fn values(q: &[f64; 4]) -> &[f64] {
        q
    }

    pub fn joint_header(_: &Arm) -> String {
        "q1_rad,q2_rad,q3_rad,q4_rad".into()
    }
}

/// Any serial arm, from the URDF the config names.
#[cfg(feature = "chain")]
mod arm {
    pub use pliant_arm::wrist::any_arm::*;

    pub fn load(
        c: &super::RunLogConfig,
        _: &pliant_sdk::Context<'_>,
    ) -> Result<Arm, pliant_sdk::StageError> {
        pliant_arm::wrist::any_arm::load(&c.urdf, c.tip.as_deref())
    }

    pub fn values(q: &pliant_arm::ArmJoints) -> &[f64] {
        q.as_slice()
    }

    pub fn joint_header(arm: &Arm) -> String {
        arm.chain
            .movable()
            .enumerate()
            .map(|(k, j)| match j.motion {
                pliant_arm::chain::Motion::Prismatic => format!("q{}_m", k + 1),
                _ => format!("q{}_rad", k + 1),
            })
            .collect::<Vec<_>>()
            .join(",")
    }
}

/// One set of the arm's joint values.
type Joints = <arm::Arm as WristKinematics>::Joints;

/// Configuration of `run_log`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunLogConfig {
    /// Folder to write into (created).
    pub out_dir: String,
    /// Draw the plots at the end.
    pub plots: bool,
    /// Largest size of log.csv [MB] (0.001…10⁵; default 256 MB, about 40 min at 1 kHz):
    /// further rows are counted in the summary, not written, so a run of a day fills no disk.
    /// Everything of a long run: `pliant run --record` (MCAP).
    pub max_csv_mb: f64,
    /// The scenario file the run plays, if any: its obstacles are drawn on the path plot.
    pub scenario: Option<String>,
    /// `chain_run_log`: the arm's URDF.
    #[cfg(feature = "chain")]
    pub urdf: String,
    /// `chain_run_log`: the wrist link (the URDF's last link when `None`).
    #[cfg(feature = "chain")]
    pub tip: Option<String>,
}

impl Default for RunLogConfig {
    fn default() -> Self {
        RunLogConfig {
            out_dir: "runs/latest".into(),
            plots: true,
            max_csv_mb: 256.0,
            scenario: None,
            #[cfg(feature = "chain")]
            urdf: String::new(),
            #[cfg(feature = "chain")]
            tip: None,
        }
    }
}

inputs! {
    /// What is logged.
    pub struct RunLogInputs { mode: ModeReport, reference: WristReference, joints: arm::Joints, wrench: Wrench }
}
outputs! {
    /// No outputs.
    pub struct RunLogOutputs {}
}

/// One CSV row, handed to the writer thread.
#[derive(Clone, Copy)]
struct Row {
    t: f64,
    mode: SafetyMode,
    event: SafetyEvent,
    wrist: [f64; 3],
    reference: [f64; 3],
    joints: Joints,
    force: [f64; 3],
    collisions: u32,
    detours: u32,
}

/// One plotted point (every 10th tick).
struct Sample {
    t: f64,
    wrist: [f64; 3],
    reference: [f64; 3],
    force: [f64; 3],
}

#[derive(Default, Clone)]
struct TargetSummary {
    id: u32,
    target: [f64; 3],
    accepted_s: f64,
    outcome: &'static str,
    end_s: f64,
    collisions: u32,
    detours: u32,
    peak_force_n: f64,
}

/// The stage.
pub struct RunLog {
    config: RunLogConfig,
    arm: arm::Arm,
    /// The scenario's obstacles (drawn on the path plot).
    obstacles: Vec<pliant_arm::scenario::Obstacle>,
    rows_out: Option<rtrb::Producer<Row>>,
    /// The writer thread; it returns how many rows it left out at the size cap.
    writer: Option<std::thread::JoinHandle<std::io::Result<u64>>>,
    /// Rows not written to log.csv because it reached `max_csv_mb`.
    rows_over_cap: u64,
    dropped_rows: u64,
    samples: Vec<Sample>,
    targets: Vec<TargetSummary>,
    /// Safety events with their time [s], and the fault's cause with a fault.
    events: Vec<(f64, SafetyEvent, pliant_sdk::FaultCause)>,
    last_event_seq: u32,
    path_length: f64,
    last_pos: Option<[f64; 3]>,
    t_end: f64,
    rows: u64,
    /// Every how many rows a plot sample is kept (doubles when the samples fill up).
    sample_every: u64,
}

/// Plot samples kept at most: a run of any length draws from bounded memory (the stride
/// doubles and every other sample is dropped when they fill up).
const MAX_PLOT_SAMPLES: usize = 20_000;
/// Events listed in the summary at most (later ones are counted).
const MAX_LOGGED_EVENTS: usize = 10_000;

impl Stage for RunLog {
    type Inputs<'a> = RunLogInputs<'a>;
    type Outputs<'a> = RunLogOutputs<'a>;

    const USES_ROBOT: bool = arm::USES_ROBOT;

    fn create(config: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let text = config;
        let config: RunLogConfig = parse_config(text)?;
        pliant_sdk::Fields::of(text).within("max_csv_mb", config.max_csv_mb, 0.001, 1e5, "MB")?;
        // The arm's FK turns the measured joints into the wrist path of the plots.
        let arm = arm::load(&config, context)?;
        if config.out_dir.is_empty() {
            return Err("out_dir must name a folder, for example \"runs/latest\"".into());
        }
        let obstacles = match &config.scenario {
            Some(path) => {
                pliant_arm::scenario::Scenario::load(path)
                    .map_err(|e| pliant_sdk::Fields::of(text).error("scenario", e))?
                    .obstacles
            }
            None => Vec::new(),
        };
        // Files are created in `start`, so `pliant check` (which only creates) writes nothing.
        Ok(RunLog {
            config,
            arm,
            obstacles,
            rows_out: None,
            writer: None,
            dropped_rows: 0,
            rows_over_cap: 0,
            samples: Vec::new(),
            targets: Vec::new(),
            events: Vec::new(),
            last_event_seq: 0,
            path_length: 0.0,
            last_pos: None,
            t_end: 0.0,
            rows: 0,
            sample_every: 10,
        })
    }

    /// Creates the output folder and the CSV and starts the writer thread; a path that cannot
    /// be created fails the start with the path and the OS error.
    fn start(&mut self, _tick: &Tick) -> Result<(), StageError> {
        self.samples.reserve(MAX_PLOT_SAMPLES + 1);
        self.start_writer()
    }

    /// Flushes the CSV, then writes the summary and the plots.
    fn stop(&mut self, _tick: &Tick) -> Result<(), StageError> {
        self.finish()
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        i: RunLogInputs<'_>,
        _o: RunLogOutputs<'_>,
    ) -> Result<(), StageError> {
        // (`chain_run_log`: joints of another arm are not logged)
        let (Some(_), Some(q)) = (
            i.mode.latest(),
            i.joints.latest().and_then(|j| arm::joints(&self.arm, j)),
        ) else {
            return Ok(());
        };
        let (m, r, w) = (i.mode.get(), i.reference.get().position, i.wrench.get());
        let t = tick.time();
        let p: [f64; 3] = self.arm.position(&q).into();
        if let Some(lp) = self.last_pos {
            self.path_length +=
                ((p[0] - lp[0]).powi(2) + (p[1] - lp[1]).powi(2) + (p[2] - lp[2]).powi(2)).sqrt();
        }
        self.last_pos = Some(p);
        self.t_end = t;
        let event = if m.event_seq != self.last_event_seq {
            m.event
        } else {
            SafetyEvent::NONE
        };
        if event != SafetyEvent::NONE {
            self.last_event_seq = m.event_seq;
            if self.events.len() < MAX_LOGGED_EVENTS {
                self.events.push((t, event, m.fault));
            }
            match event {
                SafetyEvent::TARGET_ACCEPTED => {
                    if let Some(ts) = self.targets.last_mut().filter(|ts| ts.outcome == "running") {
                        ts.outcome = "superseded by a new target";
                        ts.end_s = t;
                    }
                    self.targets.push(TargetSummary {
                        id: m.target_id,
                        target: m.target,
                        accepted_s: t,
                        outcome: "running",
                        ..Default::default()
                    })
                }
                SafetyEvent::TARGET_REACHED | SafetyEvent::GAVE_UP | SafetyEvent::FAULT => {
                    if let Some(ts) = self.targets.last_mut().filter(|ts| ts.outcome == "running") {
                        ts.outcome = match event {
                            SafetyEvent::TARGET_REACHED => "reached",
                            SafetyEvent::GAVE_UP => "gave up",
                            _ => "fault",
                        };
                        ts.end_s = t;
                    }
                }
                _ => {}
            }
        }
        if let Some(ts) = self.targets.last_mut().filter(|ts| ts.id == m.target_id) {
            ts.collisions = m.collisions;
            ts.detours = m.detours;
            ts.peak_force_n = m.peak_force;
        }
        let row = Row {
            t,
            mode: m.mode,
            event,
            wrist: p,
            reference: r,
            joints: q,
            force: w.force,
            collisions: m.collisions,
            detours: m.detours,
        };
        if let Some(out) = &mut self.rows_out
            && out.push(row).is_err()
        {
            self.dropped_rows += 1;
        }
        self.keep_sample(Sample {
            t,
            wrist: p,
            reference: r,
            force: w.force,
        });
        Ok(())
    }
}

impl RunLog {
    /// Keeps every `sample_every`-th row for the plots; when they fill up, every other one is
    /// dropped and the stride doubles, so memory stays bounded however long the run.
    fn keep_sample(&mut self, sample: Sample) {
        if self.rows.is_multiple_of(self.sample_every) {
            if self.samples.len() >= MAX_PLOT_SAMPLES {
                let mut k = 0;
                self.samples.retain(|_| {
                    k += 1;
                    k % 2 == 1
                });
                self.sample_every *= 2;
            }
            self.samples.push(sample);
        }
        self.rows += 1;
    }

    /// Creates the output folder and the CSV, and starts the writer thread.
    fn start_writer(&mut self) -> Result<(), StageError> {
        std::fs::create_dir_all(&self.config.out_dir).map_err(|e| {
            format!(
                "cannot create the folder `{}`: {e}; set `out_dir` to a folder you may write",
                self.config.out_dir
            )
        })?;
        let path = format!("{}/log.csv", self.config.out_dir);
        let file = std::fs::File::create(&path).map_err(|e| {
            format!("cannot create `{path}`: {e}; set `out_dir` to a folder you may write")
        })?;
        let (rows_out, mut rows_in) = rtrb::RingBuffer::<Row>::new(1 << 16);
        let cap_bytes = (self.config.max_csv_mb * 1e6) as usize;
        let header = format!(
            "t_s,mode,event,x_m,y_m,z_m,ref_x_m,ref_y_m,ref_z_m,{},fx_n,fy_n,fz_n,collisions,detours\n",
            arm::joint_header(&self.arm)
        );
        let writer = std::thread::Builder::new()
            .name("run_log writer".into())
            .spawn(move || {
                let mut csv = std::io::BufWriter::new(file);
                let mut line = String::with_capacity(256);
                let (mut written, mut over_cap) = (header.len(), 0u64);
                csv.write_all(header.as_bytes())?;
                // Poll the lock-free ring: the stage never makes a system call to wake us.
                loop {
                    let done = rows_in.is_abandoned();
                    while let Ok(r) = rows_in.pop() {
                        use std::fmt::Write as _;
                        let (p, rf, q, f) = (r.wrist, r.reference, r.joints, r.force);
                        line.clear();
                        let _ = write!(
                            line,
                            "{:.4},{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},",
                            r.t, r.mode.0, r.event.0, p[0], p[1], p[2], rf[0], rf[1], rf[2]
                        );
                        for v in arm::values(&q) {
                            let _ = write!(line, "{v:.6},");
                        }
                        let _ = writeln!(
                            line,
                            "{:.9},{:.9},{:.9},{},{}",
                            f[0], f[1], f[2], r.collisions, r.detours
                        );
                        if written + line.len() > cap_bytes {
                            over_cap += 1;
                            continue;
                        }
                        written += line.len();
                        csv.write_all(line.as_bytes())?;
                    }
                    if done {
                        return csv.flush().map(|()| over_cap);
                    }
                    std::thread::sleep(std::time::Duration::from_millis(5));
                }
            })
            .map_err(|e| format!("cannot start the log writer: {e}"))?;
        self.rows_out = Some(rows_out);
        self.writer = Some(writer);
        Ok(())
    }

    /// Ends the writer thread (after the rows queued so far), then writes the summary and
    /// draws the plots; every failure names the file.
    fn finish(&mut self) -> Result<(), StageError> {
        drop(self.rows_out.take()); // ends the writer's loop
        let mut failures = Vec::new();
        if let Some(w) = self.writer.take() {
            match w.join() {
                Ok(Ok(over_cap)) => self.rows_over_cap = over_cap,
                Ok(Err(e)) => {
                    failures.push(format!("cannot write {}/log.csv: {e}", self.config.out_dir))
                }
                Err(_) => failures.push("the log writer thread panicked".to_string()),
            }
        }
        let summary = self.summary();
        let path = format!("{}/summary.txt", self.config.out_dir);
        if let Err(e) = std::fs::write(&path, &summary) {
            failures.push(format!("cannot write {path}: {e}"));
        }
        let path = format!("{}/log.summary.ron", self.config.out_dir);
        if let Err(e) = std::fs::write(&path, self.summary_fields()) {
            failures.push(format!("cannot write {path}: {e}"));
        }
        if self.config.plots
            && let Err(e) = self.plots()
        {
            failures.push(format!(
                "cannot draw the plots in {}: {e}",
                self.config.out_dir
            ));
        }
        eprintln!(
            "run_log: wrote {}/log.csv, summary.txt{}\n{summary}",
            self.config.out_dir,
            if self.config.plots {
                ", path.svg, xyz.svg, force.svg"
            } else {
                ""
            }
        );
        if failures.is_empty() {
            Ok(())
        } else {
            Err(failures.join("; ").into())
        }
    }

    /// The summary as a RON map of field → number or text (`log.summary.ron`), the form
    /// `pliant sweep` tabulates: the run's totals, then each target's fields.
    fn summary_fields(&self) -> String {
        let mut f: Vec<(String, String)> = vec![
            ("duration_s".into(), format!("{:.3}", self.t_end)),
            ("path_length_m".into(), format!("{:.4}", self.path_length)),
            ("targets".into(), self.targets.len().to_string()),
            (
                "targets_reached".into(),
                self.targets
                    .iter()
                    .filter(|t| t.outcome == "reached")
                    .count()
                    .to_string(),
            ),
            (
                "collisions".into(),
                self.targets
                    .iter()
                    .map(|t| t.collisions)
                    .sum::<u32>()
                    .to_string(),
            ),
            (
                "detours".into(),
                self.targets
                    .iter()
                    .map(|t| t.detours)
                    .sum::<u32>()
                    .to_string(),
            ),
            (
                "peak_force_n".into(),
                format!(
                    "{:.3}",
                    self.targets
                        .iter()
                        .map(|t| t.peak_force_n)
                        .fold(0.0, f64::max)
                ),
            ),
        ];
        for t in &self.targets {
            let outcome = if t.outcome == "running" {
                "not reached"
            } else {
                t.outcome
            };
            f.push((format!("target_{}_outcome", t.id), format!("{outcome:?}")));
            f.push((
                format!("target_{}_peak_force_n", t.id),
                format!("{:.3}", t.peak_force_n),
            ));
            f.push((
                format!("target_{}_collisions", t.id),
                t.collisions.to_string(),
            ));
        }
        let body: Vec<String> = f.iter().map(|(k, v)| format!("    {k:?}: {v},")).collect();
        format!("{{\n{}\n}}\n", body.join("\n"))
    }

    fn summary(&self) -> String {
        let mut s = format!(
            "duration_s: {:.3}\npath_length_m: {:.4}\nlog_rows_dropped: {}\ntargets: {}\n",
            self.t_end,
            self.path_length,
            self.dropped_rows,
            self.targets.len()
        );
        if self.rows_over_cap > 0 {
            s.push_str(&format!(
                "log_rows_over_cap: {} (log.csv stopped at max_csv_mb = {} MB; raise it, or record the run with --record)\n",
                self.rows_over_cap, self.config.max_csv_mb
            ));
        }
        for t in &self.targets {
            s.push_str(&format!(
                "target {} ({:.3}, {:.3}, {:.3}) m: {} after {:.2} s, collisions {}, detours {}, peak contact force {:.2} N ({:.1} thesis units)\n",
                t.id, t.target[0], t.target[1], t.target[2], if t.outcome == "running" { "not reached when the run ended" } else { t.outcome }, if t.end_s > 0.0 { t.end_s - t.accepted_s } else { self.t_end - t.accepted_s }, t.collisions, t.detours, t.peak_force_n,
                pliant_arm::units::newtons_to_thesis_units(t.peak_force_n)
            ));
        }
        s.push_str("events:\n");
        for (t, e, cause) in &self.events {
            if *e == SafetyEvent::FAULT {
                s.push_str(&format!("  {t:.3} s  {e}: {}\n", cause.describe()));
            } else {
                s.push_str(&format!("  {t:.3} s  {e}\n"));
            }
        }
        s
    }

    /// Axis range covering the finite values `pick` gives, with a 5 % margin.
    fn range(&self, pick: fn(&Sample) -> [f64; 3]) -> (f64, f64) {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in self.samples.iter().flat_map(pick).filter(|v| v.is_finite()) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if lo > hi {
            (-1.0, 1.0) // nothing finite to show: an axis of its own, never an infinite one
        } else if lo == hi {
            (lo - 0.01, lo + 0.01)
        } else {
            (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        }
    }

    /// The range of wrist coordinate `axis` in a path view: centred on the data (measured and
    /// reference), as wide as the widest coordinate needs, so both axes of a view have the
    /// same scale and the path fills it.
    fn view_range(&self, axis: usize) -> core::ops::Range<f64> {
        let bounds = |k: usize| {
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for v in self
                .samples
                .iter()
                .flat_map(|s| [s.wrist[k], s.reference[k]])
                .filter(|v| v.is_finite())
            {
                lo = lo.min(v);
                hi = hi.max(v);
            }
            if lo <= hi { (lo, hi) } else { (0.0, 0.0) }
        };
        let span = (0..3)
            .map(|k| {
                let (lo, hi) = bounds(k);
                hi - lo
            })
            .fold(0.02_f64, f64::max)
            * 1.1;
        let (lo, hi) = bounds(axis);
        let mid = 0.5 * (lo + hi);
        mid - 0.5 * span..mid + 0.5 * span
    }

    /// Three components of `pick` against time, in `file`; `quantity` labels the y axis.
    fn time_plot(
        &self,
        file: &str,
        caption: &str,
        quantity: &str,
        labels: [&str; 3],
        pick: fn(&Sample) -> [f64; 3],
    ) -> Result<(), Box<dyn std::error::Error>> {
        let root = SVGBackend::new(file, (900, 400)).into_drawing_area();
        root.fill(&WHITE)?;
        let (lo, hi) = self.range(pick);
        let t_end = self.t_end.max(1e-3);
        let mut chart = ChartBuilder::on(&root)
            .caption(caption, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, lo..hi)?;
        let (tx, ty) = (tick_label(t_end), tick_label(hi - lo));
        chart
            .configure_mesh()
            .x_desc("time [s]")
            .y_desc(quantity)
            .x_label_formatter(&tx)
            .y_label_formatter(&ty)
            .draw()?;
        let points: Vec<(f64, f64)> = self
            .samples
            .iter()
            .flat_map(|s| pick(s).map(|v| (s.t, v)))
            .collect();
        let corner = quiet_corner(&points, (0.0, t_end), (lo, hi));
        for (k, color) in [(0, RED), (1, GREEN), (2, BLUE)] {
            let points = self
                .samples
                .iter()
                .map(|s| (s.t, pick(s)[k]))
                .filter(|p| p.1.is_finite());
            chart
                .draw_series(LineSeries::new(points, &color))?
                .label(labels[k])
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
        chart
            .configure_series_labels()
            .position(corner)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    }

    fn plots(&self) -> Result<(), Box<dyn std::error::Error>> {
        if self.samples.is_empty() {
            return Ok(());
        }
        let dir = &self.config.out_dir;
        // Wrist path, two views, with where it started, the targets and the obstacles.
        let file = format!("{dir}/path.svg");
        let root = SVGBackend::new(&file, (1000, 500)).into_drawing_area();
        root.fill(&WHITE)?;
        let start = self
            .samples
            .iter()
            .map(|s| s.wrist)
            .find(|w| w.iter().all(|v| v.is_finite()));
        for (area, (a, b, name)) in root
            .split_evenly((1, 2))
            .iter()
            .zip([(0usize, 1usize, "x–y"), (0, 2, "x–z")])
        {
            let (xr, yr) = (self.view_range(a), self.view_range(b));
            let mut chart = ChartBuilder::on(area)
                .caption(format!("wrist path, {name} view"), ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d(xr.clone(), yr.clone())?;
            let axis = ["x [m]", "y [m]", "z [m]"];
            let (tx, ty) = (tick_label(xr.end - xr.start), tick_label(yr.end - yr.start));
            chart
                .configure_mesh()
                .x_desc(axis[a])
                .y_desc(axis[b])
                .x_label_formatter(&tx)
                .y_label_formatter(&ty)
                .draw()?;
            for (k, o) in self.obstacles.iter().enumerate() {
                let grey = RGBColor(150, 150, 160);
                let shape = obstacle_outline(o, a, b);
                let series =
                    chart.draw_series(std::iter::once(Polygon::new(shape, grey.mix(0.35))))?;
                if k == 0 {
                    series.label("obstacle").legend(move |(x, y)| {
                        Rectangle::new([(x, y - 5), (x + 20, y + 5)], grey.mix(0.35).filled())
                    });
                }
            }
            let path = |pick: fn(&Sample) -> [f64; 3]| {
                self.samples
                    .iter()
                    .map(move |s| (pick(s)[a], pick(s)[b]))
                    .filter(|p| p.0.is_finite() && p.1.is_finite())
            };
            chart
                .draw_series(LineSeries::new(path(|s| s.wrist), &BLUE))?
                .label("measured (FK of the joints)")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
            let reference = RED.mix(0.5);
            chart
                .draw_series(LineSeries::new(path(|s| s.reference), reference))?
                .label("reference (safety stage)")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], reference));
            if let Some(w) = start {
                chart
                    .draw_series(std::iter::once(Circle::new(
                        (w[a], w[b]),
                        5,
                        BLACK.filled(),
                    )))?
                    .label("start")
                    .legend(|(x, y)| Circle::new((x + 10, y), 4, BLACK.filled()));
            }
            let targets: Vec<(f64, f64)> = self
                .targets
                .iter()
                .map(|t| (t.target[a], t.target[b]))
                .collect();
            if !targets.is_empty() {
                let green = RGBColor(20, 150, 40);
                chart
                    .draw_series(
                        targets
                            .iter()
                            .map(|&p| Cross::new(p, 7, green.stroke_width(3))),
                    )?
                    .label("target")
                    .legend(move |(x, y)| Cross::new((x + 10, y), 5, green.stroke_width(3)));
            }
            let mut points: Vec<(f64, f64)> =
                path(|s| s.wrist).chain(path(|s| s.reference)).collect();
            points.extend(targets);
            let corner = quiet_corner(&points, (xr.start, xr.end), (yr.start, yr.end));
            chart
                .configure_series_labels()
                .position(corner)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()?;
        }
        root.present()?;
        self.time_plot(
            &format!("{dir}/xyz.svg"),
            "wrist position against time",
            "wrist position [m]",
            ["x", "y", "z"],
            |s| s.wrist,
        )?;
        self.time_plot(
            &format!("{dir}/force.svg"),
            "force in the base frame against time",
            "force [N]",
            ["Fx", "Fy", "Fz"],
            |s| s.force,
        )?;
        Ok(())
    }
}

/// A tick label formatter for an axis spanning `span`: as many decimals as the span needs,
/// and never "-0" (a tick at zero reads 0).
fn tick_label(span: f64) -> impl Fn(&f64) -> String {
    let decimals = if !(span.is_finite() && span > 0.0) {
        2
    } else {
        (1.0 - span.log10().floor()).clamp(0.0, 6.0) as usize
    };
    move |v: &f64| {
        let text = format!("{v:.decimals$}");
        match text.strip_prefix('-') {
            Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
            _ => text,
        }
    }
}

/// The corner of a plot (x range `xr`, y range `yr`) with the fewest of `points` near it:
/// where its legend covers the least data.
fn quiet_corner(points: &[(f64, f64)], xr: (f64, f64), yr: (f64, f64)) -> SeriesLabelPosition {
    let (w, h) = ((xr.1 - xr.0).max(1e-12), (yr.1 - yr.0).max(1e-12));
    let count = |left: bool, upper: bool| {
        points
            .iter()
            .filter(|(x, y)| {
                let fx = (x - xr.0) / w;
                let fy = (y - yr.0) / h;
                (if left { fx < 0.4 } else { fx > 0.6 })
                    && (if upper { fy > 0.6 } else { fy < 0.4 })
            })
            .count()
    };
    [
        (SeriesLabelPosition::UpperRight, count(false, true)),
        (SeriesLabelPosition::UpperLeft, count(true, true)),
        (SeriesLabelPosition::LowerRight, count(false, false)),
        (SeriesLabelPosition::LowerLeft, count(true, false)),
    ]
    .into_iter()
    .min_by_key(|(_, n)| *n)
    .map_or(SeriesLabelPosition::UpperRight, |(p, _)| p)
}

/// The outline of obstacle `o` in the view of axes `a`, `b`: a sphere's circle, a box's
/// rectangle, a bottle's disc from above or its side from the side (where it stands at the
/// start).
fn obstacle_outline(o: &pliant_arm::scenario::Obstacle, a: usize, b: usize) -> Vec<(f64, f64)> {
    use pliant_arm::scenario::Obstacle;
    let circle = |c: [f64; 3], r: f64| {
        (0..48)
            .map(|k| {
                let t = k as f64 / 48.0 * core::f64::consts::TAU;
                (c[a] + r * t.cos(), c[b] + r * t.sin())
            })
            .collect::<Vec<_>>()
    };
    let rect = |lo: [f64; 3], hi: [f64; 3]| {
        vec![
            (lo[a], lo[b]),
            (hi[a], lo[b]),
            (hi[a], hi[b]),
            (lo[a], hi[b]),
        ]
    };
    match *o {
        Obstacle::Sphere { center, radius, .. } => circle(center, radius),
        Obstacle::Box { min, max, .. } => rect(min, max),
        Obstacle::Bottle {
            base,
            radius,
            height,
            ..
        } => {
            if b == 2 {
                let lo = [base[0] - radius, base[1] - radius, base[2]];
                let hi = [base[0] + radius, base[1] + radius, base[2] + height];
                rect(lo, hi)
            } else {
                circle(base, radius)
            }
        }
    }
}

#[cfg(not(feature = "chain"))]
pliant_sdk::export_stage!(RunLog, "run_log");
#[cfg(feature = "chain")]
pliant_sdk::export_stage!(RunLog, "chain_run_log");

#[cfg(all(test, not(feature = "chain")))]
mod tests {
    use super::*;
    use pliant_sdk::JointState;
    use pliant_sdk::testing::TestStage;

    #[test]
    fn a_long_run_keeps_its_plot_samples_bounded_and_spread_over_the_run() {
        let mut log = RunLog::create("(plots: false)", &pliant_arm::thesis_context()).unwrap();
        let rows = 2_000_000u64; // 33 min at 1 kHz
        for k in 0..rows {
            log.keep_sample(Sample {
                t: k as f64 * 1e-3,
                wrist: [0.0; 3],
                reference: [0.0; 3],
                force: [0.0; 3],
            });
        }
        assert!(
            log.samples.len() <= MAX_PLOT_SAMPLES,
            "{}",
            log.samples.len()
        );
        assert!(log.samples.len() > MAX_PLOT_SAMPLES / 4);
        let last = log.samples.last().unwrap().t;
        assert!(
            last > (rows - log.sample_every * 2) as f64 * 1e-3,
            "the end of the run is kept"
        );
        assert_eq!(log.samples[0].t, 0.0, "and its start");
    }

    #[test]
    fn the_csv_stops_at_its_size_cap_and_the_summary_says_how_many_rows_it_left_out() {
        let dir = std::env::temp_dir().join(format!("pliant-runlog-cap-{}", std::process::id()));
        // 2 kB: the header and about 15 rows of 130 bytes.
        let config = format!(
            "(out_dir: {:?}, plots: false, max_csv_mb: 0.002)",
            dir.to_string_lossy()
        );
        let mut t = TestStage::<RunLog>::new_in(&config, pliant_arm::thesis_context()).unwrap();
        t.set_input(
            "joints",
            JointState {
                position: [f64::NAN; 4],
                ..Default::default()
            },
        );
        t.set_input(
            "wrench",
            Wrench {
                force: [f64::NAN, f64::INFINITY, 1.0],
                ..Default::default()
            },
        );
        t.set_input("reference", WristReference::default());
        t.set_input("mode", ModeReport::default());
        for _ in 0..1000 {
            t.step().unwrap();
        }
        drop(t); // stop: NaN joints and an infinite force must not hang the summary either
        let size = std::fs::metadata(dir.join("log.csv")).unwrap().len();
        assert!(size <= 2000, "{size} bytes");
        let summary = std::fs::read_to_string(dir.join("summary.txt")).unwrap();
        let over: u64 = summary
            .lines()
            .find_map(|l| l.strip_prefix("log_rows_over_cap: "))
            .and_then(|l| l.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("{summary}"));
        let written = std::fs::read_to_string(dir.join("log.csv"))
            .unwrap()
            .lines()
            .count() as u64
            - 1;
        assert_eq!(written + over, 1000);
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn nan_joints_and_forces_do_not_hang_the_plots() {
        let dir = std::env::temp_dir().join(format!("pliant-runlog-nan-{}", std::process::id()));
        let config = format!("(out_dir: {:?})", dir.to_string_lossy());
        let mut t = TestStage::<RunLog>::new_in(&config, pliant_arm::thesis_context()).unwrap();
        t.set_input(
            "joints",
            JointState {
                position: [f64::NAN; 4],
                ..Default::default()
            },
        );
        t.set_input(
            "wrench",
            Wrench {
                force: [f64::NAN; 3],
                ..Default::default()
            },
        );
        t.set_input(
            "reference",
            WristReference {
                position: [f64::INFINITY; 3],
                ..Default::default()
            },
        );
        t.set_input("mode", ModeReport::default());
        for _ in 0..100 {
            t.step().unwrap();
        }
        t.stop().unwrap();
        for f in ["path.svg", "xyz.svg", "force.svg"] {
            assert!(dir.join(f).exists(), "{f}");
        }
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn a_run_leaves_its_log_summary_and_plots_and_a_check_leaves_nothing() {
        let dir = std::env::temp_dir().join(format!("pliant-runlog-{}", std::process::id()));
        let config = format!("(out_dir: {:?})", dir.to_string_lossy());
        drop(TestStage::<RunLog>::create_in(&config, pliant_arm::thesis_context()).unwrap());
        assert!(
            !dir.exists(),
            "creating the stage (pliant check) must not write files"
        );
        let mut t = TestStage::<RunLog>::new_in(&config, pliant_arm::thesis_context()).unwrap();
        t.set_input("joints", JointState::default());
        t.set_input("wrench", Wrench::default());
        t.set_input("reference", WristReference::default());
        for k in 1..=30u32 {
            let event = if k == 5 {
                SafetyEvent::TARGET_ACCEPTED
            } else if k == 20 {
                SafetyEvent::TARGET_REACHED
            } else {
                SafetyEvent::NONE
            };
            t.set_input(
                "mode",
                ModeReport {
                    mode: SafetyMode::MOTION,
                    event,
                    event_seq: if event != SafetyEvent::NONE { k } else { 0 },
                    target_id: 1,
                    target: [0.1, 0.0, -0.4],
                    ..Default::default()
                },
            );
            t.step().unwrap();
        }
        drop(t);
        let summary = std::fs::read_to_string(dir.join("summary.txt")).unwrap();
        assert!(
            summary.contains("target 1 (0.100, 0.000, -0.400) m: reached after 0.01 s"),
            "{summary}"
        );
        let csv = std::fs::read_to_string(dir.join("log.csv")).unwrap();
        assert_eq!(csv.lines().count(), 31);
        assert!(!summary.contains("log_rows_over_cap"), "{summary}");
        for f in ["path.svg", "xyz.svg", "force.svg"] {
            assert!(dir.join(f).exists(), "{f}");
        }
        std::fs::remove_dir_all(dir).ok();
    }
}

#[cfg(all(test, feature = "chain"))]
mod chain_tests {
    use super::*;
    use pliant_sdk::ArmJointState;
    use pliant_sdk::testing::TestStage;

    #[test]
    fn on_the_panda_the_csv_has_a_column_per_joint_and_the_wrist_by_its_chain() {
        let dir = std::env::temp_dir().join(format!("pliant-chain-log-{}", std::process::id()));
        let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/../../robots/panda.urdf");
        let mut t = TestStage::<RunLog>::new(&format!(
            "(out_dir: {:?}, plots: false, urdf: {urdf:?}, tip: Some(\"flange\"))",
            dir.display().to_string()
        ))
        .unwrap();
        let q = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
        let mut joints = ArmJointState {
            count: 7,
            ..Default::default()
        };
        joints.position[..7].copy_from_slice(&q);
        t.set_input("mode", ModeReport::default());
        t.set_input("reference", WristReference::default());
        t.set_input("wrench", Wrench::default());
        t.set_input("joints", joints);
        t.step().unwrap();
        t.stop().unwrap();
        let csv = std::fs::read_to_string(dir.join("log.csv")).unwrap();
        let mut lines = csv.lines();
        assert_eq!(
            lines.next().unwrap(),
            "t_s,mode,event,x_m,y_m,z_m,ref_x_m,ref_y_m,ref_z_m,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad,q7_rad,fx_n,fy_n,fz_n,collisions,detours"
        );
        let row: Vec<f64> = lines
            .next()
            .unwrap()
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect();
        assert_eq!(row.len(), 21);
        let arm = pliant_arm::ChainArm::new(
            pliant_arm::chain::Chain::load(urdf, Some("flange")).unwrap(),
        );
        let p = arm.position(&pliant_arm::ArmJoints::of(&q));
        for k in 0..3 {
            assert!((row[3 + k] - p[k]).abs() < 1e-6, "the flange by FK");
        }
        for k in 0..7 {
            assert!((row[9 + k] - q[k]).abs() < 1e-6);
        }
        std::fs::remove_dir_all(dir).ok();
    }
}
