//! Each run writes into a folder of its own: `runs/${run_name}` is where the thesis stages
//! write (run_log's CSV and plots, the simulated sensor's world summary, the CAN log). A run
//! whose folder already holds an earlier run's files gets the next free `NAME-2`, `NAME-3`, …
//! instead, and says so — the README's first command's plots are never replaced by an idle run.
//! Group processes of a run, and the runs of a sweep (whose folders the sweep clears itself),
//! are given their folder: only the top-level command resolves it.

use std::path::{Path, PathBuf};

/// The folder every run's `${run_name}` lies under.
pub const RUNS: &str = "runs";

/// Whether `dir` holds anything.
fn occupied(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|mut d| d.next().is_some())
}

/// The first of `name`, `name-2`, `name-3`, … whose folder under `runs/` is free.
pub fn free_name(name: &str) -> String {
    if !occupied(&Path::new(RUNS).join(name)) {
        return name.to_string();
    }
    (2..)
        .map(|n| format!("{name}-{n}"))
        .find(|n| !occupied(&Path::new(RUNS).join(n)))
        .expect("some number is free")
}

/// The `run_name` a run of `f` gets: the last one given in `vars`, else the file's own.
pub fn run_name(
    f: &pliant_runtime::config::PipelineFile,
    vars: &[(String, String)],
) -> Option<String> {
    fn given<'a>(mut list: impl Iterator<Item = &'a (String, String)>) -> Option<String> {
        list.find(|(k, _)| k == "run_name").map(|(_, v)| v.clone())
    }
    given(vars.iter().rev()).or_else(|| given(f.config.vars.iter()))
}

/// Resolves the run's `run_name` (given in `vars`, else the file's own) to a free folder,
/// when the file uses `${run_name}`: sets it in `vars` and says where the run writes, if
/// that is not where the name alone would have put it. Returns the folder.
pub fn claim(file: &str, vars: &mut Vec<(String, String)>) -> Option<PathBuf> {
    let f = pliant_runtime::config::PipelineFile::load(file).ok()?;
    if !f.var_uses().iter().any(|(n, _)| n == "run_name") {
        return None;
    }
    let wanted = run_name(&f, vars)?;
    let name = free_name(&wanted);
    if name != wanted {
        eprintln!(
            "runs/{wanted} holds an earlier run: this one writes to runs/{name} (remove the folder, or give `--var run_name=…`, to choose)"
        );
    }
    vars.retain(|(k, _)| k != "run_name");
    vars.push(("run_name".into(), name.clone()));
    Some(Path::new(RUNS).join(name))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_occupied_folder_gives_the_next_free_number() {
        let base = format!("test_run_folder_{}", std::process::id());
        let dir = Path::new(RUNS).join(&base);
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(free_name(&base), base, "an empty folder is free");
        std::fs::write(dir.join("log.csv"), "x").unwrap();
        assert_eq!(free_name(&base), format!("{base}-2"));
        let second = Path::new(RUNS).join(format!("{base}-2"));
        std::fs::create_dir_all(&second).unwrap();
        std::fs::write(second.join("log.csv"), "x").unwrap();
        assert_eq!(free_name(&base), format!("{base}-3"));
        std::fs::remove_dir_all(dir).unwrap();
        std::fs::remove_dir_all(second).unwrap();
    }
}
