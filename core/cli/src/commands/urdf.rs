//! `pliant urdf`: the URDF of a robot description, written from its RON file
//! (`pliant_arm::urdf`), so that the RON file stays the one source of the arm's numbers.

use pliant_runtime::diag::{Diagnostic, Diagnostics};
use pliant_runtime::graph::RobotDescription;

use crate::error::{CliError, Done};

/// `pliant urdf`.
#[derive(clap::Args)]
pub struct UrdfArgs {
    /// The robot description (RON).
    #[arg(default_value = "robots/thesis_arm.ron")]
    pub robot: String,
    /// Write the URDF to this file instead of standard output.
    #[arg(long)]
    pub out: Option<String>,
}

pub fn run(a: &UrdfArgs) -> Result<Done, CliError> {
    let text = pliant_sdk::files::read_text(&a.robot).map_err(|e| {
        CliError::Failed(format!(
            "cannot read the robot description `{}`: {e}",
            a.robot
        ))
    })?;
    let robot =
        pliant_arm::Robot::parse(&text, &pliant_sdk::MotionLimits::DEFAULT).map_err(|e| {
            let described = RobotDescription {
                path: a.robot.clone(),
                text: text.clone(),
                fields: Vec::new(),
            };
            let at = e.location.map(|(l, c)| described.locate_line_col(l, c));
            CliError::Config(Diagnostics(vec![
                Diagnostic::new(format!("the robot description: {}", e.message))
                    .at_opt(at)
                    .help("see robots/thesis_arm.ron for every field, its unit and range"),
            ]))
        })?;
    let urdf = pliant_arm::urdf::urdf(&robot);
    match &a.out {
        None => Ok(Done::Said(urdf.trim_end().to_string())),
        Some(path) => {
            std::fs::write(path, &urdf)
                .map_err(|e| CliError::Failed(format!("cannot write {path}: {e}")))?;
            Ok(Done::Told(format!("wrote {path} from {}", a.robot)))
        }
    }
}
