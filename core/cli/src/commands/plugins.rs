//! `pliant plugins`: the plugins found in the plugin directories, with their ports and types.

use pliant_runtime::plugin::PluginSearch;

use crate::error::{CliError, Done};

pub fn run() -> Result<Done, CliError> {
    let search = PluginSearch::from_env();
    let candidates = search.candidates();
    if candidates.is_empty() {
        return Err(CliError::Failed(format!(
            "no plugin libraries found in: {}\nbuild them with `cargo build --release`, or set PLIANT_PLUGIN_DIR",
            search
                .dirs
                .iter()
                .map(|d| d.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        )));
    }
    let mut out = String::new();
    // One line of the listing.
    macro_rules! say {
        ($($t:tt)*) => {{
            out.push_str(&format!($($t)*));
            out.push('\n');
        }};
    }
    for (name, path) in candidates {
        match pliant_runtime::plugin::load(&path) {
            Ok(p) => {
                say!(
                    "{name} {} (sdk {})  {}",
                    p.version,
                    p.sdk_version,
                    path.display()
                );
                if p.config_ports {
                    say!(
                        "    ports            from each stage's config (`pliant check FILE` shows them)"
                    );
                }
                for i in &p.inputs {
                    say!("    in   {:<16} {}", i.name, i.type_label());
                }
                for o in &p.outputs {
                    say!("    out  {:<16} {}", o.name, o.type_label());
                }
                if !p.values.is_empty() {
                    say!("    values           {}", p.values.join(", "));
                }
            }
            Err(e) => say!("{name}  {}\n    not loadable: {e}", path.display()),
        }
    }
    Ok(Done::Said(out))
}
