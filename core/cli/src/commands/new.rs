//! `pliant new stage NAME`: a plugin crate from a template — inside the pliant workspace (a
//! member under `plugins/`) or anywhere else (`--out DIR`: a crate of its own that depends on
//! pliant-sdk by path and builds with a plain `cargo build --release`).

use std::path::{Path, PathBuf};

/// Creates `dir/name` with a Cargo.toml and a working stage; returns what to do next.
/// `sdk`: the pliant-sdk crate a crate outside the workspace depends on (default: the SDK
/// this `pliant` was built from).
/// `pliant new`.
#[derive(clap::Args)]
pub struct NewArgs {
    #[command(subcommand)]
    pub what: NewWhat,
}

/// What `pliant new` creates.
#[derive(clap::Subcommand)]
pub enum NewWhat {
    /// A stage plugin crate that builds and loads without touching the core.
    Stage {
        /// Plugin name (letters, digits, `_`), e.g. `my_detour_rule`.
        name: String,
        /// Directory to create it in (the crate is DIR/NAME). Inside the pliant workspace it
        /// becomes a member; anywhere else, a crate of its own that builds with
        /// `cargo build --release` and loads via PLIANT_PLUGIN_DIR.
        #[arg(long, visible_alias = "dir", default_value = "plugins")]
        out: std::path::PathBuf,
        /// The pliant-sdk crate a crate outside the workspace depends on (default: the one
        /// this pliant was built from); for `--lang cpp`, the SDK whose `include/` folder
        /// (pliant.h, pliant.hpp) the Makefile uses.
        #[arg(long)]
        sdk: Option<std::path::PathBuf>,
        /// The stage's language: `rust` (a crate), `cpp` (a C++17 file, its test and a
        /// Makefile: `make` builds the plugin, `make test` runs its tests), or `python` (a
        /// class for the `python` plugin and its pytest test).
        #[arg(long, value_enum, default_value_t = Lang::Rust)]
        lang: Lang,
    },
}

/// The language of a new stage.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Lang {
    /// A Rust crate (a cdylib on pliant-sdk).
    Rust,
    /// C++17 on the generated C header and pliant.hpp, built by make.
    Cpp,
    /// A Python class (`pliant.Stage`), run by the `python` plugin.
    Python,
}

pub fn run(a: &NewArgs) -> Result<crate::error::Done, crate::error::CliError> {
    match &a.what {
        NewWhat::Stage {
            name,
            out,
            sdk,
            lang,
        } => match lang {
            Lang::Rust => create(name, out, sdk.as_deref()),
            Lang::Cpp => create_cpp(name, out, sdk.as_deref()),
            Lang::Python => create_python(name, out, sdk.as_deref()),
        }
        .map(crate::error::Done::Said)
        .map_err(crate::error::CliError::Failed),
    }
}

/// Refuses a name that is not a plugin name.
fn check_name(name: &str) -> Result<(), String> {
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
    Ok(())
}

/// `dir/name` for a new stage: a valid name, and no folder there yet.
fn new_folder(name: &str, dir: &Path) -> Result<PathBuf, String> {
    check_name(name)?;
    let root = dir.join(name);
    if root.exists() {
        return Err(format!(
            "{} already exists; pick another name or remove it",
            root.display()
        ));
    }
    Ok(root)
}

/// The SDK a new stage builds on: `--sdk`, else the one this pliant was built from.
fn sdk_dir(sdk: Option<&Path>) -> Result<PathBuf, String> {
    match sdk {
        Some(p) => p.canonicalize().map_err(|e| {
            format!("--sdk {}: {e}; give the folder of the pliant-sdk crate (core/sdk in the pliant repository)", p.display())
        }),
        None => sdk_path().ok_or_else(|| {
            "the pliant-sdk sources this pliant was built from are gone; pass `--sdk PATH` (the folder core/sdk of a pliant checkout)".to_string()
        }),
    }
}

/// `my_detour_rule` → `MyDetourRule`.
fn type_name_of(name: &str) -> String {
    name.split('_')
        .filter(|p| !p.is_empty())
        .map(|p| {
            let mut c = p.chars();
            c.next()
                .map(|f| f.to_ascii_uppercase().to_string() + c.as_str())
                .unwrap_or_default()
        })
        .collect()
}

/// Creates `dir/name` with a C++ stage from the template (examples/cpp/wrench_gain), its test
/// and a Makefile whose include folder is the SDK's.
fn create_cpp(name: &str, dir: &Path, sdk: Option<&Path>) -> Result<String, String> {
    let root = new_folder(name, dir)?;
    let sdk = sdk_dir(sdk)?;
    let include = sdk.join("include");
    if !include.join("pliant.hpp").exists() {
        return Err(format!(
            "{} has no pliant.hpp: give `--sdk` the folder core/sdk of a pliant checkout",
            include.display()
        ));
    }
    let type_name = type_name_of(name);
    let fill = |text: &str| {
        text.replace(CPP_TEMPLATE_NAME, name)
            .replace(CPP_TEMPLATE_TYPE, &type_name)
            .replace(CPP_TEMPLATE_FILE, name)
            .replace(CPP_TEMPLATE_INCLUDE, &include.display().to_string())
    };
    std::fs::create_dir_all(&root).map_err(|e| format!("cannot create {}: {e}", root.display()))?;
    for (file, text) in [
        (format!("{name}.cpp"), CPP_TEMPLATE),
        (format!("test_{name}.cpp"), CPP_TEMPLATE_TEST),
        ("Makefile".to_string(), CPP_TEMPLATE_MAKEFILE),
    ] {
        std::fs::write(root.join(&file), fill(text))
            .map_err(|e| format!("cannot write {}: {e}", root.join(&file).display()))?;
    }
    Ok(format!(
        "created {root}\n\nnext:\n  1. edit {root}/{name}.cpp (ports, settings, step)\n  2. make -C {root} test   (its tests)\n  3. make -C {root}        (the plugin: {root}/build/lib{name}.so)\n  4. let pliant find it: export PLIANT_PLUGIN_DIR={root}/build\n  5. add it to pipeline.ron:\n       Stage(name: \"{name}\", plugin: \"{name}\", config: (gain: 1.0), swappable: true, inputs: {{\"wrench\": \"calibration.wrench\"}}),\n  6. pliant check pipeline.ron\n  7. pliant run pipeline.ron --watch   (`make` again and the new build is swapped in live)",
        root = root.display()
    ))
}

/// Creates `dir/name` with a Python stage from the template (examples/python/wrench_gain.py)
/// and its pytest test.
fn create_python(name: &str, dir: &Path, sdk: Option<&Path>) -> Result<String, String> {
    let root = new_folder(name, dir)?;
    let sdk = sdk_dir(sdk)?;
    let type_name = type_name_of(name);
    let fill = |text: &str| {
        text.replace(PY_TEMPLATE_TYPE, &type_name)
            .replace(PY_TEMPLATE_NAME, name)
            .replace("examples/python/", &format!("{}/", root.display()))
    };
    std::fs::create_dir_all(&root).map_err(|e| format!("cannot create {}: {e}", root.display()))?;
    for (file, text) in [
        (format!("{name}.py"), PY_TEMPLATE),
        (format!("test_{name}.py"), PY_TEMPLATE_TEST),
    ] {
        std::fs::write(root.join(&file), fill(text))
            .map_err(|e| format!("cannot write {}: {e}", root.join(&file).display()))?;
    }
    Ok(format!(
        "created {root}\n\nnext:\n  1. edit {root}/{name}.py (ports, settings, step)\n  2. PYTHONPATH={python}:{root} python3 -m pytest {root}   (its tests; pytest from PyPI)\n  3. add it to pipeline.ron (the `python` plugin, built by `cargo build --workspace`, runs it):\n       Stage(name: \"{name}\", plugin: \"python\", config: (module: \"{root}/{name}.py\", class: \"{type_name}\", gain: 1.0), swappable: true, inputs: {{\"wrench\": \"calibration.wrench\"}}),\n  4. pliant check pipeline.ron\n  5. pliant run pipeline.ron --watch   (save {name}.py and the stage is swapped in live)",
        root = root.display(),
        python = sdk.join("python").display(),
    ))
}

fn create(name: &str, dir: &Path, sdk: Option<&Path>) -> Result<String, String> {
    let root = new_folder(name, dir)?;
    let workspace = find_workspace(dir);
    let (package_fields, sdk_dep, serde_dep) = match &workspace {
        Some(_) => (
            "version.workspace = true\nedition.workspace = true\nlicense.workspace = true"
                .to_string(),
            "pliant-sdk.workspace = true".to_string(),
            "serde.workspace = true".to_string(),
        ),
        None => {
            let sdk = sdk_dir(sdk)?;
            (
                "version = \"0.1.0\"\nedition = \"2024\"".to_string(),
                format!("pliant-sdk = {{ path = {:?} }}", sdk.display().to_string()),
                "serde = { version = \"1\", features = [\"derive\"] }".to_string(),
            )
        }
    };
    // A crate outside the workspace is a workspace of its own, so it builds wherever it lies.
    let own_workspace = if workspace.is_none() {
        "\n# A workspace of its own: builds with `cargo build --release` wherever it lies.\n[workspace]\n"
    } else {
        ""
    };
    let cargo = format!(
        "[package]\nname = \"{name}\"\ndescription = \"A pliant stage plugin\"\n{package_fields}\npublish = false\n\n[lib]\ncrate-type = [\"cdylib\", \"rlib\"]\n\n[dependencies]\n{sdk_dep}\n{serde_dep}\n{own_workspace}"
    );
    let type_name = type_name_of(name);
    let lib = TEMPLATE
        .replace(TEMPLATE_NAME, name)
        .replace(TEMPLATE_TYPE, &type_name);
    std::fs::create_dir_all(root.join("src"))
        .map_err(|e| format!("cannot create {}: {e}", root.display()))?;
    std::fs::write(root.join("Cargo.toml"), cargo).map_err(|e| e.to_string())?;
    std::fs::write(root.join("src/lib.rs"), lib).map_err(|e| e.to_string())?;
    let (build, find) = match &workspace {
        Some(_) => (
            format!("cargo build --release -p {name}"),
            "it lands next to `pliant` and is found by name".to_string(),
        ),
        None => (
            format!("cd {} && cargo build --release", root.display()),
            format!(
                "let pliant find it: export PLIANT_PLUGIN_DIR={}/target/release",
                root.display()
            ),
        ),
    };
    Ok(format!(
        "created {root}\n\nnext:\n  1. edit {root}/src/lib.rs (ports, config, start, step, stop)\n  2. {build}\n  3. {find}\n  4. add it to pipeline.ron:\n       Stage(name: \"{name}\", plugin: \"{name}\", config: (gain: 1.0), swappable: true, inputs: {{\"wrench\": \"calibration.wrench\"}}),\n  5. pliant check pipeline.ron\n  6. pliant run pipeline.ron --watch   (build again and the new build is swapped in live)",
        root = root.display()
    ))
}

/// `path` made absolute and without `.` and `..` (resolved by the names, as a user reads
/// them: `../stages` from inside a repository is beside it, not in it).
fn normalized(path: &Path) -> Option<PathBuf> {
    use std::path::Component;
    let absolute = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().ok()?.join(path)
    };
    let mut out = PathBuf::new();
    for c in absolute.components() {
        match c {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    Some(out)
}

/// The pliant workspace whose members the new crate in `dir` would be one of, if any (a
/// Cargo.toml with `[workspace]` and `pliant-sdk` among its workspace dependencies, whose
/// `members` match `dir/NAME`). A folder inside a workspace that is not one of its members
/// gets a crate with a workspace of its own.
fn find_workspace(dir: &Path) -> Option<PathBuf> {
    let start = normalized(dir)?;
    let mut cur: Option<&Path> = Some(&start);
    while let Some(d) = cur {
        if let Ok(text) = std::fs::read_to_string(d.join("Cargo.toml"))
            && text.contains("[workspace]")
            && text.contains("pliant-sdk")
        {
            let inside = start.strip_prefix(d).ok()?.to_string_lossy().into_owned();
            return members_of(&text)
                .iter()
                .any(|m| m.strip_suffix("/*").is_some_and(|parent| parent == inside))
                .then(|| d.to_path_buf());
        }
        cur = d.parent();
    }
    None
}

/// The `members = [...]` patterns of a workspace's Cargo.toml text.
fn members_of(cargo_toml: &str) -> Vec<String> {
    let Some(at) = cargo_toml.find("members") else {
        return Vec::new();
    };
    let rest = &cargo_toml[at..];
    let (Some(open), Some(close)) = (rest.find('['), rest.find(']')) else {
        return Vec::new();
    };
    rest[open + 1..close]
        .split(',')
        .map(|m| m.trim().trim_matches('"').to_string())
        .filter(|m| !m.is_empty())
        .collect()
}

/// The SDK crate this `pliant` was built from, if its sources are still there.
fn sdk_path() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../sdk");
    p.join("Cargo.toml")
        .exists()
        .then(|| p.canonicalize().ok())
        .flatten()
}

/// The template: the `wrench_gain` plugin of this workspace, compiled and tested with it, so
/// a new stage always starts from code that builds against the current SDK.
const TEMPLATE: &str = include_str!("../../../../plugins/wrench_gain/src/lib.rs");
/// The template's plugin name and type name, replaced by the new stage's.
const TEMPLATE_NAME: &str = "wrench_gain";
const TEMPLATE_TYPE: &str = "WrenchGain";

/// The C++ template: the example `examples/cpp/wrench_gain`, built and tested by tests/cpp.rs.
const CPP_TEMPLATE: &str = include_str!("../../../../examples/cpp/wrench_gain/wrench_gain.cpp");
const CPP_TEMPLATE_TEST: &str =
    include_str!("../../../../examples/cpp/wrench_gain/test_wrench_gain.cpp");
const CPP_TEMPLATE_MAKEFILE: &str = include_str!("../../../../examples/cpp/wrench_gain/Makefile");
/// What the C++ template's texts are named by (its plugin name, class, files and include
/// folder), replaced by the new stage's, in this order.
const CPP_TEMPLATE_NAME: &str = "wrench_gain_cpp";
const CPP_TEMPLATE_TYPE: &str = "WrenchGainCpp";
const CPP_TEMPLATE_FILE: &str = "wrench_gain";
const CPP_TEMPLATE_INCLUDE: &str = "../../../core/sdk/include";

/// The Python template: examples/python/wrench_gain.py and its test, run by tests/python.rs.
const PY_TEMPLATE: &str = include_str!("../../../../examples/python/wrench_gain.py");
const PY_TEMPLATE_TEST: &str = include_str!("../../../../examples/python/test_wrench_gain.py");
/// Its class and module names, replaced by the new stage's (the class first).
const PY_TEMPLATE_TYPE: &str = "WrenchGain";
const PY_TEMPLATE_NAME: &str = "wrench_gain";

#[cfg(test)]
mod workspace_tests {
    use super::*;

    #[test]
    fn a_folder_is_in_the_workspace_only_where_its_members_are() {
        let ws = std::env::temp_dir().join(format!("pliant-new-ws-{}", std::process::id()));
        std::fs::create_dir_all(ws.join("plugins")).unwrap();
        std::fs::create_dir_all(ws.join("other")).unwrap();
        std::fs::write(
            ws.join("Cargo.toml"),
            "[workspace]\nmembers = [\"core/*\", \"plugins/*\"]\n[workspace.dependencies]\npliant-sdk = { path = \"core/sdk\" }\n",
        )
        .unwrap();
        assert_eq!(find_workspace(&ws.join("plugins")), Some(ws.clone()));
        // `plugins/../other` is `other`: in the folder, not among the members.
        assert_eq!(find_workspace(&ws.join("plugins/../other")), None);
        assert_eq!(find_workspace(&ws.join("other")), None);
        // Beside the workspace.
        assert_eq!(find_workspace(&ws.join("plugins/../../elsewhere")), None);
        std::fs::remove_dir_all(&ws).unwrap();
    }
}
