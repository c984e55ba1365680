//! `pliant new stage NAME`: a plugin crate from a template.

use std::path::{Path, PathBuf};

/// Creates `dir/name` with a Cargo.toml and a working stage; returns what to do next.
pub fn create(name: &str, dir: &Path) -> Result<String, String> {
    let valid = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        && name.chars().next().is_some_and(|c| c.is_ascii_lowercase());
    if !valid {
        return Err(format!(
            "`{name}` is not a valid plugin name; use lowercase letters, digits and `_`, starting with a letter, e.g. `my_detour_rule`"
        ));
    }
    let root = dir.join(name);
    if root.exists() {
        return Err(format!(
            "{} already exists; pick another name or remove it",
            root.display()
        ));
    }
    let workspace = find_workspace(dir);
    let (package_fields, sdk_dep, serde_dep) = match &workspace {
        Some(_) => (
            "version.workspace = true\nedition.workspace = true\nlicense.workspace = true"
                .to_string(),
            "pliant-sdk.workspace = true".to_string(),
            "serde.workspace = true".to_string(),
        ),
        None => (
            "version = \"0.1.0\"\nedition = \"2024\"".to_string(),
            format!("pliant-sdk = {{ path = \"{}\" }}", sdk_path().display()),
            "serde = { version = \"1\", features = [\"derive\"] }".to_string(),
        ),
    };
    let cargo = format!(
        "[package]\nname = \"{name}\"\ndescription = \"A pliant stage plugin\"\n{package_fields}\npublish = false\n\n[lib]\ncrate-type = [\"cdylib\", \"rlib\"]\n\n[dependencies]\n{sdk_dep}\n{serde_dep}\n"
    );
    let type_name: String = name
        .split('_')
        .filter(|p| !p.is_empty())
        .map(|p| {
            let mut c = p.chars();
            c.next()
                .map(|f| f.to_ascii_uppercase().to_string() + c.as_str())
                .unwrap_or_default()
        })
        .collect();
    let lib = TEMPLATE
        .replace("{{name}}", name)
        .replace("{{Type}}", &type_name);
    std::fs::create_dir_all(root.join("src"))
        .map_err(|e| format!("cannot create {}: {e}", root.display()))?;
    std::fs::write(root.join("Cargo.toml"), cargo).map_err(|e| e.to_string())?;
    std::fs::write(root.join("src/lib.rs"), lib).map_err(|e| e.to_string())?;
    let build = match &workspace {
        Some(_) => format!("cargo build --release -p {name}"),
        None => format!(
            "cargo build --release --manifest-path {}/Cargo.toml",
            root.display()
        ),
    };
    Ok(format!(
        "created {root}\n\nnext:\n  1. edit {root}/src/lib.rs (ports, config, step)\n  2. {build}\n  3. add it to pipeline.ron:\n       Stage(name: \"{name}\", plugin: \"{name}\", config: (gain: 1.0), inputs: {{\"wrench\": \"calibration.wrench\"}}),\n  4. pliant check pipeline.ron",
        root = root.display()
    ))
}

/// The pliant workspace that `dir` lies in, if any (a Cargo.toml with `[workspace]` and
/// `pliant-sdk` among its workspace dependencies).
fn find_workspace(dir: &Path) -> Option<PathBuf> {
    let start = if dir.is_absolute() {
        dir.to_path_buf()
    } else {
        std::env::current_dir().ok()?.join(dir)
    };
    let mut cur: Option<&Path> = Some(&start);
    while let Some(d) = cur {
        if let Ok(text) = std::fs::read_to_string(d.join("Cargo.toml"))
            && text.contains("[workspace]")
            && text.contains("pliant-sdk")
        {
            return Some(d.to_path_buf());
        }
        cur = d.parent();
    }
    None
}

fn sdk_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../sdk")
        .canonicalize()
        .unwrap_or_else(|_| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../sdk")))
}

const TEMPLATE: &str = r#"//! `{{name}}`: a pliant stage plugin.
//!
//! It reads a wrench and publishes it scaled by `gain`. Replace the ports, the config and
//! `step` with your own; the SDK's documentation (`cargo doc -p pliant-sdk --open`) lists the
//! message types and docs/writing-a-stage.md is the one page to read.

use pliant_sdk::{Stage, StageError, TickInfo, Wrench, inputs, outputs, parse_config};

/// Configuration, from the stage's `config: (…)` in pipeline.ron.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Factor applied to force and torque.
    pub gain: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config { gain: 1.0 }
    }
}

inputs! {
    /// What the stage reads each tick.
    pub struct {{Type}}Inputs { wrench: Wrench }
}
outputs! {
    /// What the stage writes each tick.
    pub struct {{Type}}Outputs { wrench: Wrench }
}

/// The stage's state.
pub struct {{Type}} {
    config: Config,
}

impl Stage for {{Type}} {
    type Inputs<'a> = {{Type}}Inputs<'a>;
    type Outputs<'a> = {{Type}}Outputs<'a>;

    fn create(config: &str) -> Result<Self, StageError> {
        let config: Config = parse_config(config)?;
        if !config.gain.is_finite() {
            return Err("gain must be a finite number, for example 1.0".into());
        }
        Ok({{Type}} { config })
    }

    fn step(
        &mut self,
        _tick: &mut TickInfo,
        inputs: {{Type}}Inputs<'_>,
        mut outputs: {{Type}}Outputs<'_>,
    ) -> Result<(), StageError> {
        // A stale input gives a stale output: write nothing, downstream stages see the age.
        let Some(w) = inputs.wrench.fresh() else { return Ok(()) };
        let mut out = *w;
        for v in out.force.iter_mut().chain(out.torque.iter_mut()) {
            *v *= self.config.gain;
        }
        outputs.wrench.put(out);
        Ok(())
    }
}

pliant_sdk::export_stage!({{Type}}, "{{name}}");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_a_non_finite_gain() {
        assert!({{Type}}::create("(gain: inf)").is_err());
        assert!({{Type}}::create("(gain: 2.0)").is_ok());
    }
}
"#;
