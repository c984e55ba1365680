//! `pliant sweep`: one pipeline over a grid of variables, every run on the simulated clock as a
//! `pliant run` process of its own (in parallel over the CPUs, each under its own shared-memory
//! prefix), and a table of every run's summary fields — `sweep.md`, `sweep.csv` — and a plot,
//! `sweep.svg`, in `runs/NAME/`.
//!
//! A run's summary fields are what its stages write as `*.summary.ron` maps into
//! `runs/${run_name}/` (the thesis pipeline: run_log's `log.summary.ron`, the simulated sensor's
//! `world.summary.ron`); the sweep sets `run_name` to `NAME/NNN`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};

use crate::error::{CliError, Done};
use std::time::Duration;

/// `pliant sweep`.
#[derive(clap::Args)]
pub struct SweepArgs {
    #[command(flatten)]
    pub pipeline: crate::args::PipelineArg,
    /// A grid axis: `NAME=V1,V2,…` (repeat for more axes; the first is the plot's x axis).
    #[arg(long = "var", value_name = "NAME=V1,V2,…", required = true, value_parser = axis)]
    pub axes: Vec<(String, Vec<String>)>,
    /// Shorthand for `--var scenario=scenarios/NAME.ron` on every run.
    #[arg(long)]
    pub scenario: Option<String>,
    /// Runs at once (default: the CPUs this process may use).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// The folder under runs/ (default: sweep_SCENARIO).
    #[arg(long, value_parser = folder_name)]
    pub name: Option<String>,
    /// The summary field plotted against the first axis.
    #[arg(long, default_value = "peak_force_n")]
    pub plot: String,
}

/// `--name`: a plain folder name under runs/.
fn folder_name(name: &str) -> Result<String, String> {
    if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
        return Err(format!(
            "`{name}` must be a plain folder name under runs/, for example --name bottle"
        ));
    }
    Ok(name.to_string())
}

/// `pliant sweep`: the arguments resolved (the folder's name, the jobs), then run.
pub fn run(a: &SweepArgs) -> Result<Done, CliError> {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    sweep(&Sweep {
        file: a.pipeline.file.clone(),
        scenario: a.scenario.clone(),
        axes: a.axes.clone(),
        jobs: a.jobs.unwrap_or(cpus).clamp(1, 64),
        name: a
            .name
            .clone()
            .unwrap_or_else(|| format!("sweep_{}", a.scenario.as_deref().unwrap_or("pipeline"))),
        plot: a.plot.clone(),
    })
}

/// What to sweep: [`SweepArgs`] resolved.
struct Sweep {
    /// The pipeline file.
    pub file: String,
    /// `--scenario`, passed to every run.
    pub scenario: Option<String>,
    /// `--var NAME=V1,V2,…`: the grid's axes, in order.
    pub axes: Vec<(String, Vec<String>)>,
    /// Runs at once.
    pub jobs: usize,
    /// The folder under `runs/` (and the prefix of every run's `run_name`).
    pub name: String,
    /// The summary field plotted against the first axis.
    pub plot: String,
}

/// One point of the grid and what became of it.
struct Point {
    vars: Vec<(String, String)>,
    run_name: String,
    fields: Vec<(String, String)>,
    failure: Option<String>,
}

/// `--var NAME=V1,V2,…`: an axis of the grid.
fn axis(v: &str) -> Result<(String, Vec<String>), String> {
    let (k, vals) = v.split_once('=').ok_or_else(|| {
        format!("`{v}` needs the form NAME=V1,V2,…, for example --var rate_hz=100,1000")
    })?;
    let vals: Vec<String> = vals
        .split(',')
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect();
    if vals.is_empty() {
        return Err(format!("`{v}` gives no values"));
    }
    let k = k.trim();
    if k.is_empty() || !k.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
        return Err(format!(
            "`{v}` names no variable: write NAME=V1,V2,… with NAME a `${{NAME}}` of the file (letters, digits, `_`)"
        ));
    }
    Ok((k.to_string(), vals))
}

/// Every combination of the axes' values, the first axis changing slowest.
fn grid(axes: &[(String, Vec<String>)]) -> Vec<Vec<(String, String)>> {
    axes.iter()
        .fold(vec![Vec::new()], |points, (name, values)| {
            points
                .iter()
                .flat_map(|p| {
                    values.iter().map(move |v| {
                        let mut p = p.clone();
                        p.push((name.clone(), v.clone()));
                        p
                    })
                })
                .collect()
        })
}

/// A grid of at most this many runs (a sweep is bounded like every other setting).
pub const MAX_RUNS: usize = 10_000;

/// Runs the sweep; the table's path on success.
fn sweep(s: &Sweep) -> Result<Done, CliError> {
    check_grid(s)?;
    // A sweep's folder of its own too: a second sweep of one scenario does not replace the
    // first one's table.
    let name = crate::run_folder::free_name(&s.name);
    if name != s.name {
        eprintln!(
            "runs/{} holds an earlier sweep: this one writes to runs/{name}",
            s.name
        );
    }
    let dir = PathBuf::from("runs").join(&name);
    std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create `{}`: {e}", dir.display()))?;
    let mut points: Vec<Point> = grid(&s.axes)
        .into_iter()
        .enumerate()
        .map(|(k, vars)| Point {
            vars,
            run_name: format!("{name}/{k:03}"),
            fields: Vec::new(),
            failure: None,
        })
        .collect();
    eprintln!(
        "sweep `{}`: {} runs of {} ({}), {} at a time → {}",
        name,
        points.len(),
        s.file,
        s.axes
            .iter()
            .map(|(k, v)| format!("{k} ∈ {{{}}}", v.join(", ")))
            .collect::<Vec<_>>()
            .join(" × "),
        s.jobs,
        dir.display()
    );
    run_points(s, &dir, &mut points)?;
    let table = Table::of(&s.axes, &points);
    let written = [
        ("sweep.md", table.markdown(&s.file, s.scenario.as_deref())),
        ("sweep.csv", table.csv()),
    ]
    .into_iter()
    .try_for_each(|(f, text)| {
        std::fs::write(dir.join(f), text)
            .map_err(|e| format!("cannot write {}: {e}", dir.join(f).display()))
    });
    written.and_then(|()| plot(&dir.join("sweep.svg"), &s.axes, &points, &s.plot))?;
    print!("{}", table.markdown(&s.file, s.scenario.as_deref()));
    let failed = points.iter().filter(|p| p.failure.is_some()).count();
    eprintln!(
        "wrote {0}/sweep.md, {0}/sweep.csv, {0}/sweep.svg; {failed} of {1} runs failed",
        dir.display(),
        points.len()
    );
    if failed > 0 {
        Err(CliError::Failed(format!(
            "{failed} of {} runs failed; each one's messages are in {}/NNN.stderr",
            points.len(),
            dir.display()
        )))
    } else {
        Ok(Done::Said(String::new()))
    }
}

/// Refuses a grid beyond [`MAX_RUNS`] (its size multiplied without overflow, before it is
/// built) and an axis the file does not use (its rows would all be the same run).
fn check_grid(s: &Sweep) -> Result<(), CliError> {
    let runs = s
        .axes
        .iter()
        .try_fold(1usize, |n, (_, v)| n.checked_mul(v.len()))
        .filter(|n| *n <= MAX_RUNS);
    if runs.is_none() {
        return Err(CliError::Failed(format!(
            "the grid has {} runs; at most {MAX_RUNS} — give fewer values",
            s.axes
                .iter()
                .map(|(_, v)| v.len().to_string())
                .collect::<Vec<_>>()
                .join(" × ")
        )));
    }
    let first_values: Vec<(String, String)> = s
        .axes
        .iter()
        .map(|(k, v)| (k.clone(), v[0].clone()))
        .chain(
            s.scenario
                .iter()
                .map(|sc| ("scenario".to_string(), sc.clone())),
        )
        .collect();
    pliant_runtime::config::PipelineFile::load(&s.file)
        .and_then(|f| f.check_vars(&first_values))?;
    Ok(())
}

/// Runs every point, `--jobs` at a time, each a `pliant run` of its own (its own
/// shared-memory prefix, its stderr in `DIR/NNN.stderr`, kept only when it failed), with a
/// progress bar; fills each point's fields from its summaries, or its failure.
fn run_points(s: &Sweep, dir: &Path, points: &mut [Point]) -> Result<(), CliError> {
    let bar = indicatif::ProgressBar::new(points.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} runs  {elapsed}  {msg}")
            .expect("valid template"),
    );
    let prefix = pliant_runtime::transport::prefix_from_env();
    let mut running: Vec<(usize, Child, PathBuf)> = Vec::new();
    let mut next = 0;
    while next < points.len() || !running.is_empty() {
        while running.len() < s.jobs && next < points.len() {
            let k = next;
            next += 1;
            let err_file = dir.join(format!("{k:03}.stderr"));
            match start_point(
                s,
                &points[k],
                &format!("{prefix}sweep{}_{k}_", std::process::id()),
                &err_file,
            )? {
                Ok(child) => running.push((k, child, err_file)),
                Err(why) => {
                    points[k].failure = Some(why);
                    bar.inc(1);
                }
            }
        }
        std::thread::sleep(Duration::from_millis(20));
        running.retain_mut(|(k, child, err_file)| match child.try_wait() {
            Ok(Some(status)) => {
                let p = &mut points[*k];
                if !status.success() {
                    let err = std::fs::read_to_string(&*err_file).unwrap_or_default();
                    p.failure = Some(crate::children::why_it_failed(&err).to_string());
                } else {
                    let _ = std::fs::remove_file(&*err_file);
                    p.fields = read_fields(&PathBuf::from("runs").join(&p.run_name));
                }
                bar.inc(1);
                bar.set_message(format!(
                    "{} failed",
                    points.iter().filter(|p| p.failure.is_some()).count()
                ));
                false
            }
            Ok(None) => true,
            Err(_) => false,
        });
    }
    bar.finish();
    Ok(())
}

/// Starts the run of point `p` under shared-memory prefix `prefix`, its stderr to `err_file`;
/// `Ok(Err(why))` when this point cannot start (its folder cannot be cleared, no process).
fn start_point(
    s: &Sweep,
    p: &Point,
    prefix: &str,
    err_file: &Path,
) -> Result<Result<Child, String>, CliError> {
    // A point's folder holds only what its own run writes (an earlier sweep's figures
    // would otherwise stand in for a run that failed).
    let run_dir = PathBuf::from("runs").join(&p.run_name);
    if run_dir.exists()
        && let Err(e) = std::fs::remove_dir_all(&run_dir)
    {
        return Ok(Err(format!(
            "cannot clear {} from an earlier run: {e}",
            run_dir.display()
        )));
    }
    let point = crate::children::RunProcess {
        file: s.file.clone(),
        vars: crate::args::RunVars {
            scenario: s.scenario.clone(),
            ..crate::args::RunVars::from_pairs(
                &std::iter::once(("run_name".to_string(), p.run_name.clone()))
                    .chain(p.vars.iter().cloned())
                    .collect::<Vec<_>>(),
            )
        },
        quiet: true,
        ..Default::default()
    };
    let mut c = crate::children::command(&point.args())?;
    // Each run its own shared-memory prefix: the same pipeline runs many times at once.
    c.env("PLIANT_IPC_PREFIX", prefix).stdout(Stdio::null());
    Ok(std::fs::File::create(err_file)
        .and_then(|f| c.stderr(f).spawn())
        .map_err(|e| format!("cannot start: {e}")))
}

/// The fields of every `*.summary.ron` map in a run's folder, in file order.
fn read_fields(run_dir: &Path) -> Vec<(String, String)> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(run_dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with(".summary.ron"))
        .collect();
    files.sort();
    let mut out = Vec::new();
    for f in files {
        let Ok(text) = pliant_sdk::files::read_text(&f) else {
            continue;
        };
        let Ok(ron::Value::Map(map)) = ron::from_str::<ron::Value>(&text) else {
            continue;
        };
        for (k, v) in map.iter() {
            let key = match k {
                ron::Value::String(s) => s.clone(),
                other => format!("{other:?}"),
            };
            let value = match v {
                ron::Value::String(s) => s.clone(),
                ron::Value::Number(n) => n.into_f64().to_string(),
                ron::Value::Bool(b) => b.to_string(),
                other => format!("{other:?}"),
            };
            out.push((key, value));
        }
    }
    out
}

/// The sweep's results as rows: the axes' values, then every summary field seen.
struct Table {
    columns: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    fn of(axes: &[(String, Vec<String>)], points: &[Point]) -> Table {
        let mut columns: Vec<String> = axes.iter().map(|(k, _)| k.clone()).collect();
        columns.push("status".into());
        for p in points {
            for (k, _) in &p.fields {
                if !columns.contains(k) {
                    columns.push(k.clone());
                }
            }
        }
        let rows = points
            .iter()
            .map(|p| {
                let fields: BTreeMap<&str, &str> = p
                    .vars
                    .iter()
                    .chain(&p.fields)
                    .map(|(k, v)| (k.as_str(), v.as_str()))
                    .collect();
                columns
                    .iter()
                    .map(|c| match c.as_str() {
                        "status" => p.failure.clone().unwrap_or_else(|| "ok".into()),
                        c => fields.get(c).map_or(String::new(), |v| v.to_string()),
                    })
                    .collect()
            })
            .collect();
        Table { columns, rows }
    }

    fn markdown(&self, file: &str, scenario: Option<&str>) -> String {
        let mut s = format!(
            "# Sweep of {file}{}\n\n| {} |\n|{}|\n",
            scenario.map_or(String::new(), |sc| format!(", scenario {sc}")),
            self.columns.join(" | "),
            self.columns
                .iter()
                .map(|_| "---")
                .collect::<Vec<_>>()
                .join("|")
        );
        for r in &self.rows {
            s.push_str(&format!("| {} |\n", r.join(" | ").replace('\n', " ")));
        }
        s
    }

    fn csv(&self) -> String {
        let quote = |v: &str| {
            if v.contains([',', '"', '\n']) {
                format!("\"{}\"", v.replace('"', "\"\""))
            } else {
                v.to_string()
            }
        };
        let mut s = self
            .columns
            .iter()
            .map(|c| quote(c))
            .collect::<Vec<_>>()
            .join(",")
            + "\n";
        for r in &self.rows {
            s.push_str(&(r.iter().map(|v| quote(v)).collect::<Vec<_>>().join(",") + "\n"));
        }
        s
    }
}

/// `field` against the first axis, one line per combination of the other axes.
fn plot(
    path: &Path,
    axes: &[(String, Vec<String>)],
    points: &[Point],
    field: &str,
) -> Result<(), String> {
    use plotters::prelude::*;
    let x_name = &axes[0].0;
    let mut series: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for p in points {
        let x = p.vars[0].1.parse::<f64>();
        let y = p
            .fields
            .iter()
            .find(|(k, _)| k == field)
            .and_then(|(_, v)| v.parse::<f64>().ok());
        if let (Ok(x), Some(y)) = (x, y)
            && x.is_finite()
            && y.is_finite()
        {
            let label = p.vars[1..]
                .iter()
                .map(|(k, v)| format!("{k} = {v}"))
                .collect::<Vec<_>>()
                .join(", ");
            series.entry(label).or_default().push((x, y));
        }
    }
    let all: Vec<(f64, f64)> = series.values().flatten().copied().collect();
    let (x0, x1) = all
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.0), b.max(p.0))
        });
    let (y0, y1) = all
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
    let (x0, x1) = if x0 < x1 {
        (x0, x1)
    } else if x0.is_finite() {
        (x0 - 1.0, x0 + 1.0)
    } else {
        (0.0, 1.0)
    };
    let (y0, y1) = if y0 < y1 {
        (y0 - 0.05 * (y1 - y0), y1 + 0.05 * (y1 - y0))
    } else if y0.is_finite() {
        (y0 - 1.0, y0 + 1.0)
    } else {
        (0.0, 1.0)
    };
    let log_x = x0 > 0.0 && x1 / x0 >= 10.0;
    let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
    let e = |e: DrawingAreaErrorKind<_>| format!("cannot draw {}: {e}", path.display());
    root.fill(&WHITE).map_err(e)?;
    let caption = format!("{field} against {x_name}");
    let colors = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(x_name.as_str())
                .y_desc(field)
                .draw()
                .map_err(e)?;
            for (k, (label, pts)) in series.iter().enumerate() {
                let mut pts = pts.clone();
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                let c = colors[k % colors.len()];
                chart
                    .draw_series(LineSeries::new(pts, &c))
                    .map_err(e)?
                    .label(if label.is_empty() {
                        field.to_string()
                    } else {
                        label.clone()
                    })
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
            }
            chart
                .configure_series_labels()
                .border_style(BLACK)
                .background_style(WHITE)
                .draw()
                .map_err(e)?;
        }};
    }
    let builder = || {
        let mut b = ChartBuilder::on(&root);
        b.caption(&caption, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(55);
        b
    };
    if log_x {
        draw!(
            builder()
                .build_cartesian_2d((x0..x1).log_scale(), y0..y1)
                .map_err(e)?
        );
    } else {
        draw!(builder().build_cartesian_2d(x0..x1, y0..y1).map_err(e)?);
    }
    root.present().map_err(e)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_is_every_combination_with_the_first_axis_slowest() {
        let a = vec![
            axis("rate_hz=100,1000").unwrap(),
            axis("speed=0.1, 0.2,0.3").unwrap(),
        ];
        let g = grid(&a);
        assert_eq!(g.len(), 6);
        assert_eq!(
            g[0],
            vec![
                ("rate_hz".into(), "100".into()),
                ("speed".into(), "0.1".into())
            ]
        );
        assert_eq!(
            g[5],
            vec![
                ("rate_hz".into(), "1000".into()),
                ("speed".into(), "0.3".into())
            ]
        );
        assert!(axis("rate_hz").is_err());
        assert!(axis("rate_hz=").is_err());
        assert!(axis("rate hz=1").is_err());
        assert!(folder_name("../x").is_err() && folder_name(".hidden").is_err());
    }
}
