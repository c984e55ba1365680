//! What several commands take, written once: the pipeline file, its variables (`--var`,
//! `--scenario`) and the value parsers that turn text into checked values (`--timeout` into a
//! wait, `--var` into a name and a value). A value a parser refuses is clap's usage error
//! (exit 2), said with the option and what to write.

use std::time::Duration;

/// The pipeline file, a positional argument.
#[derive(clap::Args, Clone, Debug, PartialEq)]
pub struct PipelineArg {
    /// The pipeline file.
    #[arg(default_value = "pipeline.ron")]
    pub file: String,
}

/// A pipeline variable: `--var NAME=VALUE`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Var {
    /// Its name (`scenario`, `run_name`, `rate_hz`, or any `${NAME}` of the file).
    pub name: String,
    /// Its text.
    pub value: String,
}

impl Var {
    /// `--var NAME=VALUE`, as a child process is given it.
    pub fn arg(&self) -> String {
        format!("{}={}", self.name, self.value)
    }
}

/// `--var NAME=VALUE`: the form, and for `rate_hz` a rate.
pub fn var(text: &str) -> Result<Var, String> {
    let (name, value) = text.split_once('=').ok_or_else(|| {
        format!(
            "`{text}` needs the form NAME=VALUE, for example --var scenario=scenarios/detour_1.ron"
        )
    })?;
    if name == pliant_runtime::config::RATE_VAR
        && !value
            .trim()
            .parse::<f64>()
            .is_ok_and(|r| r > 0.0 && r <= 1_000_000.0)
    {
        return Err(format!(
            "`rate_hz={value}`: the loop rate must be a number of Hz above 0 and at most 1000000, for example --var rate_hz=100"
        ));
    }
    Ok(Var {
        name: name.to_string(),
        value: value.to_string(),
    })
}

/// The pipeline file's variables.
#[derive(clap::Args, Clone, Debug, Default, PartialEq)]
pub struct Vars {
    /// Set a variable of the pipeline file: `--var scenario=scenarios/detour_1.ron`; `--var rate_hz=100` sets the loop rate.
    #[arg(long = "var", value_name = "NAME=VALUE", value_parser = var)]
    pub vars: Vec<Var>,
}

impl Vars {
    /// As (name, value) pairs, in the order given.
    pub fn pairs(&self) -> Vec<(String, String)> {
        self.vars
            .iter()
            .map(|v| (v.name.clone(), v.value.clone()))
            .collect()
    }
}

/// The variables of a run: `--var`s and the `--scenario` shorthand.
#[derive(clap::Args, Clone, Debug, Default, PartialEq)]
pub struct RunVars {
    #[command(flatten)]
    pub vars: Vars,
    /// Shorthand for `--var scenario=scenarios/NAME.ron --var run_name=NAME`
    /// (compliance_circles, detour_1, detour_2, detour_3, bottle_speed, sensor_faults); it
    /// wins over `--var scenario`, and an explicit `--var run_name` wins over it.
    #[arg(long)]
    pub scenario: Option<String>,
}

impl RunVars {
    /// The pairs a run is given: the `--var`s, then `scenario` and `run_name` of
    /// `--scenario NAME` (the scenario's name unless `--var run_name` gives one).
    pub fn pairs(&self) -> Vec<(String, String)> {
        let mut pairs = self.vars.pairs();
        if let Some(s) = &self.scenario {
            let path = if s.ends_with(".ron") {
                s.clone()
            } else {
                format!("scenarios/{s}.ron")
            };
            let name = std::path::Path::new(&path)
                .file_stem()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            pairs.retain(|(k, _)| k != "scenario");
            pairs.push(("scenario".into(), path));
            if !pairs.iter().any(|(k, _)| k == "run_name") {
                pairs.push(("run_name".into(), name));
            }
        }
        pairs
    }

    /// Variables given as pairs (no `--scenario`).
    pub fn from_pairs(pairs: &[(String, String)]) -> RunVars {
        RunVars {
            vars: Vars {
                vars: pairs
                    .iter()
                    .map(|(name, value)| Var {
                        name: name.clone(),
                        value: value.clone(),
                    })
                    .collect(),
            },
            scenario: None,
        }
    }

    /// The same arguments again, for a child process (`--var …`, `--scenario …`).
    pub fn args(&self) -> Vec<String> {
        self.vars
            .vars
            .iter()
            .flat_map(|v| ["--var".to_string(), v.arg()])
            .chain(
                self.scenario
                    .iter()
                    .flat_map(|s| ["--scenario".to_string(), s.clone()]),
            )
            .collect()
    }
}

/// `--timeout SECONDS` as a wait: from 0 to a day (at least 0.1 s is waited); NaN, infinite
/// or larger values are refused rather than overflowing.
pub fn wait(text: &str) -> Result<Duration, String> {
    let s: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a number of seconds"))?;
    if !(s.is_finite() && (0.0..=86_400.0).contains(&s)) {
        return Err(format!("a number of seconds from 0 to 86400, not {text}"));
    }
    Ok(Duration::from_secs_f64(s.max(0.1)))
}

/// A positive, finite number of seconds (`record --duration`).
pub fn positive_seconds(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(s) if s.is_finite() && s > 0.0 => Ok(s),
        _ => Err(format!("a positive number of seconds, not {text}")),
    }
}

/// A rate [Hz] from 0 (no limit) to 1 MHz (`view --max-rate`).
pub fn rate_limit(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(r) if r.is_finite() && (0.0..=1e6).contains(&r) => Ok(r),
        _ => Err(format!(
            "a rate in Hz from 0 (every tick) to 1000000, not {text}"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_var_needs_its_form_and_a_rate_is_a_rate() {
        assert_eq!(
            var("scenario=a=b.ron"),
            Ok(Var {
                name: "scenario".into(),
                value: "a=b.ron".into()
            })
        );
        assert!(var("scenario").unwrap_err().contains("NAME=VALUE"));
        for bad in ["rate_hz=0", "rate_hz=NaN", "rate_hz=2e6", "rate_hz=fast"] {
            assert!(var(bad).unwrap_err().contains("loop rate"), "{bad}");
        }
        assert!(var("rate_hz=250").is_ok());
    }

    #[test]
    fn the_scenario_shorthand_names_the_run_unless_a_var_does() {
        let scenario = |vars: &[&str], s: &str| RunVars {
            vars: Vars {
                vars: vars.iter().map(|v| var(v).unwrap()).collect(),
            },
            scenario: Some(s.into()),
        };
        assert_eq!(
            scenario(&["scenario=x.ron"], "detour_1").pairs(),
            [
                ("scenario".to_string(), "scenarios/detour_1.ron".to_string()),
                ("run_name".into(), "detour_1".into())
            ]
        );
        assert_eq!(
            scenario(&["run_name=mine"], "tests/scenarios/idle.ron").pairs(),
            [
                ("run_name".to_string(), "mine".to_string()),
                ("scenario".into(), "tests/scenarios/idle.ron".into())
            ]
        );
    }

    #[test]
    fn a_wait_is_bounded_and_never_zero() {
        assert_eq!(wait("0"), Ok(Duration::from_millis(100)));
        assert_eq!(wait("2.5"), Ok(Duration::from_millis(2500)));
        for bad in ["NaN", "inf", "-1", "1e300", "soon"] {
            assert!(wait(bad).is_err(), "{bad}");
        }
        assert!(positive_seconds("0").is_err() && positive_seconds("inf").is_err());
        assert_eq!(positive_seconds("1.5"), Ok(1.5));
    }
}
