//! Finding, loading and calling stage plugins.
//!
//! A plugin is opened with `RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE` and never unloaded
//! (unloading Rust cdylibs with thread-locals is unsound under glibc). Its header is checked
//! field by field — magic, ABI version, panic strategy, descriptor — before any of its code
//! runs beyond the entry function.
//!
//! A library is known by its file's identity (device, inode, size, modification time) and its
//! contents by their hash (XXH3-128). The first version of a path is opened where it lies;
//! when the file at that path is another one later (a `cargo build` of the plugin), the new
//! bytes are copied into an owner-only folder under a name of their hash and opened from
//! there — opening the same path again would hand back the old code, which stays mapped for
//! the stages that still run it. A version whose bytes were loaded before is that plugin
//! again.

use std::collections::HashMap;
use std::ffi::c_void;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use pliant_sdk::MotionLimits;
use pliant_sdk::abi::{
    ABI_VERSION, CreateContext, ENTRY_SYMBOL, EntryFn, ErrorBuf, InputSlot, MAGIC, OutputSlot,
    PORTS_SYMBOL, PluginHeader, PortDesc, STATUS_OK, STATUS_PANIC, Status, StrRef, TickInfo,
};

/// Plugins of this workspace that exist for the tests (they misbehave on purpose, or are one
/// constant apart): built with the workspace and loadable by name, but never listed by
/// `pliant plugins` or offered in a "write one of" hint.
pub const TEST_FIXTURES: &[&str] = &[
    "fault_stage",
    "wrong_abi",
    "not_a_plugin",
    "test_rebuilt_v1",
    "test_rebuilt_v2",
];

/// A port as the runtime sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PortInfo {
    /// Port name.
    pub name: String,
    /// Message type id.
    pub type_id: u64,
    /// Message type name, as the plugin declares it.
    pub type_name: String,
    /// Message size in bytes.
    pub size: usize,
    /// Message alignment in bytes.
    pub align: usize,
}

impl PortInfo {
    /// Short label of the port's type (`Wrench`).
    pub fn type_label(&self) -> String {
        match pliant_sdk::MessageInfo::by_id(self.type_id) {
            Some(m) => m.short_name.to_string(),
            None => self.type_name.clone(),
        }
    }
}

/// A loaded, checked plugin library.
#[derive(Clone)]
pub struct Plugin {
    /// The stage name the plugin declares.
    pub name: String,
    /// Version of the plugin crate.
    pub version: String,
    /// SDK version it was built with.
    pub sdk_version: String,
    /// Where it was loaded from.
    pub path: PathBuf,
    /// Input ports in declaration order.
    pub inputs: Vec<PortInfo>,
    /// Output ports in declaration order.
    pub outputs: Vec<PortInfo>,
    /// It reads the pipeline's robot description (`Stage::USES_ROBOT`).
    pub uses_robot: bool,
    /// It reads its config and the robot description as flat settings
    /// ([`pliant_sdk::flat`]), not RON (a C or C++ stage).
    pub flat_settings: bool,
    /// Its ports depend on its config ([`pliant_sdk::abi::USES_CONFIG_PORTS`]): `inputs` and
    /// `outputs` are empty until [`Plugin::for_config`] asks it.
    pub config_ports: bool,
    /// The function that says them.
    ports_fn: Option<pliant_sdk::abi::PortsFn>,
    /// It may stall its thread ([`pliant_sdk::abi::USES_OWN_PROCESS`]): unless the file places
    /// it, the plan gives it a process of its own.
    pub own_process: bool,
    /// The names of the values it publishes per tick besides its ports (`Stage::VALUES`).
    pub values: Vec<String>,
    /// The templates of the events it says from `step` (`Stage::EVENTS`).
    pub events: Vec<String>,
    /// The file whose code runs: `path` for the first version of a library, a private copy
    /// named by its hash for a later one.
    pub library: PathBuf,
    /// XXH3-128 of the library's bytes (hex); empty for a stage linked into the binary.
    pub hash: String,
    header: &'static PluginHeader,
}

impl core::fmt::Debug for Plugin {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Plugin")
            .field("name", &self.name)
            .field("path", &self.path)
            .finish()
    }
}

/// Why a plugin could not be loaded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LoadError {
    /// No file for a plugin name in any plugin directory.
    NotFound {
        /// The name asked for.
        name: String,
        /// Directories searched.
        searched: Vec<PathBuf>,
        /// Plugins that were found instead.
        available: Vec<String>,
    },
    /// The file is missing or is not a loadable library.
    Open(String),
    /// The library exports no `pliant_stage_entry`.
    NoEntry,
    /// The entry returned a header without pliant's magic number.
    BadMagic,
    /// Built against another ABI version.
    WrongAbi {
        /// The plugin's ABI version.
        found: u32,
    },
    /// Built with `panic = "abort"`.
    PanicAbort,
    /// The stage descriptor is malformed.
    BadDescriptor(String),
    /// The library (or its folder) can be replaced by another user: it is not loaded.
    Unsafe(String),
}

impl core::fmt::Display for LoadError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            LoadError::NotFound { name, .. } => write!(f, "no plugin named `{name}`"),
            LoadError::Open(e) => write!(f, "cannot open the library: {e}"),
            LoadError::Unsafe(why) => write!(f, "refused to load: {why}"),
            LoadError::NoEntry => write!(
                f,
                "not a pliant plugin: it exports no `{ENTRY_SYMBOL}` symbol"
            ),
            LoadError::BadMagic => write!(
                f,
                "not a pliant plugin: `{ENTRY_SYMBOL}` returned a header without pliant's magic number"
            ),
            LoadError::WrongAbi { found } if *found < ABI_VERSION => write!(
                f,
                "built against an older pliant SDK (stage ABI version {found}); this runtime speaks version {ABI_VERSION}: rebuild the plugin against the current pliant-sdk"
            ),
            LoadError::WrongAbi { found } => write!(
                f,
                "built for pliant stage ABI version {found}, but this runtime speaks version {ABI_VERSION}"
            ),
            LoadError::PanicAbort => write!(
                f,
                "built with `panic = \"abort\"`: a panic in it would kill the whole pipeline"
            ),
            LoadError::BadDescriptor(e) => write!(f, "malformed stage descriptor: {e}"),
        }
    }
}

impl LoadError {
    /// What the user should do about it.
    pub fn help(&self) -> String {
        match self {
            LoadError::NotFound { searched, available, .. } => {
                let dirs: Vec<String> = searched.iter().map(|d| d.display().to_string()).collect();
                let mut h = if available.is_empty() {
                    "no plugins were found at all; build them with `cargo build --release` (or set PLIANT_PLUGIN_DIR)".to_string()
                } else {
                    format!("write one of: {}", available.join(", "))
                };
                h.push_str(&format!("\nor a path to a plugin file such as \"plugins/my_stage/target/release/libmy_stage.so\"\nsearched: {}", dirs.join(", ")));
                h
            }
            LoadError::Open(_) => "check the path; a plugin is a cdylib built from a crate that depends on pliant-sdk".into(),
            LoadError::NoEntry | LoadError::BadMagic => "a plugin crate must end with `pliant_sdk::export_stage!(MyStage, \"my_stage\");` and set crate-type = [\"cdylib\"]".into(),
            LoadError::WrongAbi { .. } => format!("rebuild the plugin against the current SDK: pliant-sdk {} (ABI {ABI_VERSION}), then `cargo build --release` in its crate", pliant_sdk::abi::SDK_VERSION),
            LoadError::PanicAbort => "remove `panic = \"abort\"` from the plugin's Cargo profile and rebuild".into(),
            LoadError::BadDescriptor(_) => "rebuild the plugin with pliant-sdk's export_stage! macro".into(),
            LoadError::Unsafe(_) => "keep plugins in folders only you (or root) can write, e.g. your cargo target folder; `ls -ld` shows owner and mode".into(),
        }
    }
}

/// Where plugins named by name are looked for.
#[derive(Debug, Clone, Default)]
pub struct PluginSearch {
    /// Directories in search order.
    pub dirs: Vec<PathBuf>,
    /// Stages linked into this binary ([`Plugin::from_static`]), found by name before any
    /// directory (the runtime's own tests use them; they need no prior build).
    pub statics: Vec<Arc<Plugin>>,
}

impl PluginSearch {
    /// `PLIANT_PLUGIN_DIR` (colon-separated), then the directory of the running executable
    /// (the build's `target/<profile>`), and its parent when running from `deps/`.
    pub fn from_env() -> PluginSearch {
        let mut dirs = Vec::new();
        if let Ok(v) = std::env::var("PLIANT_PLUGIN_DIR") {
            dirs.extend(v.split(':').filter(|s| !s.is_empty()).map(PathBuf::from));
        }
        if let Ok(exe) = std::env::current_exe()
            && let Some(dir) = exe.parent()
        {
            dirs.push(dir.to_path_buf());
            if dir.file_name().is_some_and(|n| n == "deps")
                && let Some(up) = dir.parent()
            {
                dirs.push(up.to_path_buf());
            }
        }
        PluginSearch {
            dirs,
            statics: Vec::new(),
        }
    }

    /// Finds and loads the plugin `spec` names (see [`PluginSearch::resolve`]); linked-in
    /// stages first.
    pub fn load(&self, spec: &str, base_dir: &Path) -> Result<Arc<Plugin>, LoadError> {
        if let Some(p) = self.statics.iter().find(|p| p.name == spec) {
            return Ok(p.clone());
        }
        self.resolve(spec, base_dir).and_then(|path| load(&path))
    }

    /// The file a plugin name maps to in `dir`.
    fn file_in(dir: &Path, name: &str) -> PathBuf {
        dir.join(format!(
            "{}{name}{}",
            std::env::consts::DLL_PREFIX,
            std::env::consts::DLL_SUFFIX
        ))
    }

    /// Resolves `spec` — a name, or a path (contains `/` or ends in the library suffix),
    /// relative to `base_dir` — to a file.
    pub fn resolve(&self, spec: &str, base_dir: &Path) -> Result<PathBuf, LoadError> {
        if spec.contains('/') || spec.ends_with(std::env::consts::DLL_SUFFIX) {
            let p = Path::new(spec);
            let p = if p.is_absolute() {
                p.to_path_buf()
            } else {
                base_dir.join(p)
            };
            return if p.exists() {
                Ok(p)
            } else {
                Err(LoadError::Open(format!("{}: no such file", p.display())))
            };
        }
        for dir in &self.dirs {
            let f = Self::file_in(dir, spec);
            if f.exists() {
                return Ok(f);
            }
        }
        Err(LoadError::NotFound {
            name: spec.to_string(),
            searched: self.dirs.clone(),
            // Names from the file names only: a typo must not load (and run) every library.
            available: self
                .candidates()
                .into_iter()
                .map(|(n, _)| n)
                .chain(self.statics.iter().map(|p| p.name.clone()))
                .collect(),
        })
    }

    /// Every library file in the search directories, by plugin name (first directory wins),
    /// without the test fixtures ([`TEST_FIXTURES`]: still loadable by name, never offered).
    pub fn candidates(&self) -> Vec<(String, PathBuf)> {
        self.all_candidates()
            .into_iter()
            .filter(|(n, _)| !TEST_FIXTURES.contains(&n.as_str()))
            .collect()
    }

    /// [`PluginSearch::candidates`] with the test fixtures.
    pub fn all_candidates(&self) -> Vec<(String, PathBuf)> {
        let (pre, suf) = (std::env::consts::DLL_PREFIX, std::env::consts::DLL_SUFFIX);
        let mut seen = HashMap::new();
        let mut out = Vec::new();
        for dir in &self.dirs {
            let Ok(rd) = std::fs::read_dir(dir) else {
                continue;
            };
            let mut files: Vec<PathBuf> = rd.flatten().map(|e| e.path()).collect();
            files.sort();
            for f in files {
                let Some(file) = f.file_name().and_then(|n| n.to_str()) else {
                    continue;
                };
                if let Some(name) = file.strip_prefix(pre).and_then(|n| n.strip_suffix(suf))
                    && seen.insert(name.to_string(), ()).is_none()
                {
                    out.push((name.to_string(), f.clone()));
                }
            }
        }
        out
    }

    /// The names of libraries in the search directories that load as pliant plugins (and
    /// of the linked-in stages).
    pub fn available(&self) -> Vec<(String, Arc<Plugin>)> {
        let mut v: Vec<_> = self
            .candidates()
            .into_iter()
            .filter_map(|(n, p)| load(&p).ok().map(|pl| (n, pl)))
            .chain(self.statics.iter().map(|p| (p.name.clone(), p.clone())))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }
}

/// A library file without reading it: device, inode, size, modification time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct FileIdentity {
    dev: u64,
    ino: u64,
    size: u64,
    mtime_ns: i128,
}

impl FileIdentity {
    fn of(path: &Path) -> Result<FileIdentity, LoadError> {
        use std::os::unix::fs::MetadataExt;
        let m = std::fs::metadata(path)
            .map_err(|e| LoadError::Open(format!("{}: {e}", path.display())))?;
        Ok(FileIdentity {
            dev: m.dev(),
            ino: m.ino(),
            size: m.size(),
            mtime_ns: i128::from(m.mtime()) * 1_000_000_000 + i128::from(m.mtime_nsec()),
        })
    }
}

/// Every version of a library path loaded in this process, and every plugin by its bytes.
#[derive(Default)]
struct Registry {
    versions: HashMap<PathBuf, Vec<(FileIdentity, Result<Arc<Plugin>, LoadError>)>>,
    by_hash: HashMap<String, Arc<Plugin>>,
}

fn registry() -> &'static Mutex<Registry> {
    static R: OnceLock<Mutex<Registry>> = OnceLock::new();
    R.get_or_init(Default::default)
}

/// The hash pliant names a library's bytes by (XXH3-128, hex).
pub fn content_hash(bytes: &[u8]) -> String {
    format!("{:032x}", xxhash_rust::xxh3::xxh3_128(bytes))
}

/// The owner-only folder where later versions of a library are copied to be loaded:
/// `$XDG_RUNTIME_DIR/pliant/plugins`, else `/tmp/pliant-<uid>/plugins`.
fn private_copies() -> Result<PathBuf, LoadError> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt};
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let base = match std::env::var_os("XDG_RUNTIME_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d).join("pliant"),
        _ => PathBuf::from(format!("/tmp/pliant-{me}")),
    };
    let dir = base.join("plugins");
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(&dir)
        .map_err(|e| LoadError::Open(format!("cannot create {}: {e}", dir.display())))?;
    for d in [&base, &dir] {
        let m = std::fs::symlink_metadata(d)
            .map_err(|e| LoadError::Open(format!("{}: {e}", d.display())))?;
        if !m.is_dir() || m.uid() != me || m.mode() & 0o077 != 0 {
            return Err(LoadError::Unsafe(format!(
                "{} must be a folder of yours that no one else can read or write (rebuilt plugins are loaded from it): `chmod 700 {}`, or remove it",
                d.display(),
                d.display()
            )));
        }
    }
    Ok(dir)
}

/// Loads and checks the plugin library at `path`: once per version of the file (see the
/// module's documentation), so a rebuilt plugin's new code is what runs.
pub fn load(path: &Path) -> Result<Arc<Plugin>, LoadError> {
    let key = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
    let identity = FileIdentity::of(&key)?;
    let mut reg = registry().lock().unwrap_or_else(|p| p.into_inner());
    if let Some((_, r)) = reg
        .versions
        .get(&key)
        .and_then(|v| v.iter().find(|(id, _)| *id == identity))
    {
        return r.clone();
    }
    let result = load_version(&mut reg, &key);
    reg.versions
        .entry(key)
        .or_default()
        .push((identity, result.clone()));
    result
}

/// Loads a version of `key` not seen before in this process.
fn load_version(reg: &mut Registry, key: &Path) -> Result<Arc<Plugin>, LoadError> {
    check_ownership(key)?;
    let bytes =
        std::fs::read(key).map_err(|e| LoadError::Open(format!("{}: {e}", key.display())))?;
    let hash = content_hash(&bytes);
    if let Some(p) = reg.by_hash.get(&hash) {
        return Ok(p.clone()); // the same bytes: the same plugin
    }
    let first = reg.versions.get(key).is_none_or(|v| v.is_empty());
    let library = if first {
        key.to_path_buf()
    } else {
        // A later version: its own file, or dlopen would hand back the old code.
        let name = key
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "plugin".into());
        let copy = private_copies()?.join(format!(
            "{name}-{}{}",
            &hash[..16],
            std::env::consts::DLL_SUFFIX
        ));
        if FileIdentity::of(&copy).map(|c| c.size) != Ok(bytes.len() as u64) {
            write_private(&copy, &bytes)?;
        }
        copy
    };
    let mut plugin = load_uncached(&library)?;
    plugin.path = key.to_path_buf();
    plugin.library = library;
    plugin.hash = hash.clone();
    let plugin = Arc::new(plugin);
    reg.by_hash.insert(hash, plugin.clone());
    Ok(plugin)
}

/// Writes `bytes` to `path` (owner-only, read and execute), whole or not at all.
fn write_private(path: &Path, bytes: &[u8]) -> Result<(), LoadError> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let written = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o500 | 0o200)
        .open(&tmp)
        .and_then(|mut f| f.write_all(bytes))
        .and_then(|()| std::fs::rename(&tmp, path));
    written.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        LoadError::Open(format!(
            "cannot copy the rebuilt library to {}: {e}",
            path.display()
        ))
    })
}

/// A library runs its code in the loop's process: only one that no other user can replace is
/// loaded — the file and its folder owned by this user (or root) and writable by nobody else
/// (a folder with the sticky bit, like /tmp, may be writable by all: nobody can replace a file
/// of someone else there).
fn check_ownership(path: &Path) -> Result<(), LoadError> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let check = |p: &Path, what: &str, sticky_ok: bool| -> Result<(), LoadError> {
        let m =
            std::fs::metadata(p).map_err(|e| LoadError::Open(format!("{}: {e}", p.display())))?;
        if m.uid() != me && m.uid() != 0 {
            return Err(LoadError::Unsafe(format!(
                "{what} {} belongs to another user (uid {}); pliant loads only libraries of its own user or root",
                p.display(),
                m.uid()
            )));
        }
        let others_write = m.mode() & 0o022 != 0;
        let sticky = m.mode() & 0o1000 != 0;
        if others_write && !(sticky_ok && sticky) {
            return Err(LoadError::Unsafe(format!(
                "{what} {} can be written by other users (mode {:o}), so anyone could put their code into the loop; `chmod go-w {}`",
                p.display(),
                m.mode() & 0o7777,
                p.display()
            )));
        }
        Ok(())
    };
    check(path, "the library", false)?;
    match path.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(dir) => check(dir, "its folder", true),
        None => check(Path::new("."), "its folder", true),
    }
}

fn load_uncached(path: &Path) -> Result<Plugin, LoadError> {
    use libloading::os::unix::{Library, RTLD_LOCAL, RTLD_NOW};
    check_ownership(path)?;
    // SAFETY: loading a library runs its initialisers; pliant plugins have none beyond Rust's.
    let lib = unsafe { Library::open(Some(path), RTLD_NOW | RTLD_LOCAL | libc::RTLD_NODELETE) }
        .map_err(|e| LoadError::Open(e.to_string()))?;
    // SAFETY: the symbol's type is fixed by the ABI.
    let entry: EntryFn = unsafe { lib.get::<EntryFn>(ENTRY_SYMBOL.as_bytes()) }
        .map(|s| *s)
        .map_err(|_| LoadError::NoEntry)?;
    // SAFETY: the symbol's type is fixed by the ABI; looked up only for a plugin that says it
    // exports it.
    let ports_fn = unsafe { lib.get::<pliant_sdk::abi::PortsFn>(PORTS_SYMBOL.as_bytes()) }
        .map(|s| *s)
        .ok();
    // Never unload: RTLD_NODELETE keeps it mapped, and forgetting the handle keeps dlclose away.
    core::mem::forget(lib);
    // SAFETY: the entry function only returns a pointer to static data.
    let header_ptr = unsafe { entry() };
    // SAFETY: the library stays loaded for the life of the process.
    let plugin = unsafe { check_header(header_ptr, path) }?;
    plugin.with_ports_fn(ports_fn)
}

impl Plugin {
    /// A stage linked into this binary, from its header
    /// (`pliant_sdk::__glue::static_header::<S>(name, version)`), checked exactly as a loaded
    /// library's is.
    pub fn from_static(header: &'static PluginHeader) -> Result<Plugin, LoadError> {
        Plugin::from_static_with_ports(header, None)
    }

    /// [`Plugin::from_static`] for a stage whose ports depend on its config, with its
    /// [`pliant_sdk::abi::PortsFn`].
    pub fn from_static_with_ports(
        header: &'static PluginHeader,
        ports_fn: Option<pliant_sdk::abi::PortsFn>,
    ) -> Result<Plugin, LoadError> {
        // SAFETY: a 'static header; its descriptor is static data of this binary.
        let name = unsafe { (*header.desc).name.to_string_lossy() };
        // SAFETY: as above.
        let plugin = unsafe { check_header(header, Path::new(&format!("<linked stage {name}>"))) }?;
        plugin.with_ports_fn(ports_fn)
    }

    /// Takes the function that says its ports, which a plugin of config ports must have (and
    /// only it uses).
    fn with_ports_fn(
        mut self,
        ports_fn: Option<pliant_sdk::abi::PortsFn>,
    ) -> Result<Plugin, LoadError> {
        if !self.config_ports {
            return Ok(self);
        }
        if !self.inputs.is_empty() || !self.outputs.is_empty() {
            return Err(LoadError::BadDescriptor(
                "it takes its ports from its config but also declares fixed ones".into(),
            ));
        }
        match ports_fn {
            Some(f) => {
                self.ports_fn = Some(f);
                Ok(self)
            }
            None => Err(LoadError::BadDescriptor(format!(
                "it takes its ports from its config but exports no `{PORTS_SYMBOL}`"
            ))),
        }
    }

    /// This plugin as the stage `config` describes: itself for a plugin of fixed ports; for one
    /// whose ports depend on its config, a copy with the ports it says for `config` (checked as
    /// a descriptor's are). `robot`, `limits` and `rate_hz` as `create` gets them.
    pub fn for_config(
        self: &Arc<Plugin>,
        config: &str,
        robot: Option<&str>,
        limits: &MotionLimits,
        rate_hz: f64,
    ) -> Result<Arc<Plugin>, CallError> {
        let Some(ports_fn) = self.ports_fn.filter(|_| self.config_ports) else {
            return Ok(self.clone());
        };
        let robot = if self.uses_robot {
            robot.unwrap_or("")
        } else {
            ""
        };
        let context = CreateContext {
            robot: StrRef::borrow(robot),
            limits: *limits,
            rate_hz,
        };
        let empty = PortDesc {
            name: StrRef::new(""),
            type_id: 0,
            type_name: StrRef::new(""),
            size: 0,
            align: 0,
        };
        let mut inputs = [empty; pliant_sdk::abi::MAX_PORTS];
        let mut outputs = [empty; pliant_sdk::abi::MAX_PORTS];
        let mut table = pliant_sdk::abi::PortTable {
            inputs: inputs.as_mut_ptr(),
            n_inputs: 0,
            outputs: outputs.as_mut_ptr(),
            n_outputs: 0,
            capacity: pliant_sdk::abi::MAX_PORTS,
        };
        let mut error = [0u8; ERROR_CAPACITY];
        let mut buf = ErrorBuf::over(&mut error[..]);
        // SAFETY: ABI contract: a valid config, context, host-owned buffer and table.
        let status = unsafe { ports_fn(StrRef::borrow(config), &context, &mut buf, &mut table) };
        outcome(status, &buf)?;
        let bad = |why: String| CallError::Failed {
            message: format!("its ports for this config are not usable: {why}"),
            location: None,
            in_robot: false,
        };
        if table.n_inputs > table.capacity || table.n_outputs > table.capacity {
            return Err(bad(format!(
                "{} inputs and {} outputs; at most {} each",
                table.n_inputs, table.n_outputs, table.capacity
            )));
        }
        // SAFETY: the plugin wrote that many descriptors into the host's tables; their strings
        // are the plugin's, live while it is loaded (never unloaded).
        let (ins, outs) = unsafe {
            (
                port_infos(inputs.as_ptr(), table.n_inputs),
                port_infos(outputs.as_ptr(), table.n_outputs),
            )
        };
        let (ins, outs) = (
            ins.map_err(|e| bad(e.to_string()))?,
            outs.map_err(|e| bad(e.to_string()))?,
        );
        for (side, ports) in [("input", &ins), ("output", &outs)] {
            for (k, p) in ports.iter().enumerate() {
                let plain = !p.name.is_empty()
                    && p.name
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '_');
                if !plain {
                    return Err(bad(format!(
                        "{side} {:?} is not a plain name (letters, digits, `_`)",
                        p.name
                    )));
                }
                if ports[..k].iter().any(|q| q.name == p.name) {
                    return Err(bad(format!("two {side}s are named `{}`", p.name)));
                }
            }
        }
        Ok(Arc::new(Plugin {
            inputs: ins,
            outputs: outs,
            ..(**self).clone()
        }))
    }
}

/// Checks a plugin header field by field (magic, ABI version, panic strategy, descriptor).
///
/// # Safety
/// `header_ptr` must be null or point to a header and descriptor that live for the rest of
/// the process.
unsafe fn check_header(header_ptr: *const PluginHeader, path: &Path) -> Result<Plugin, LoadError> {
    if header_ptr.is_null() {
        return Err(LoadError::BadMagic);
    }
    // Read only the fields that every ABI version keeps in place before trusting the rest.
    // SAFETY: the first 12 bytes exist in every header version.
    let (magic, abi) = unsafe {
        (
            core::ptr::read(header_ptr.cast::<u64>()),
            core::ptr::read(header_ptr.cast::<u8>().add(8).cast::<u32>()),
        )
    };
    if magic != MAGIC {
        return Err(LoadError::BadMagic);
    }
    if abi != ABI_VERSION {
        return Err(LoadError::WrongAbi { found: abi });
    }
    // SAFETY: same ABI version, so the header has this layout and lives forever.
    let header: &'static PluginHeader = unsafe { &*header_ptr };
    if header.panic_unwind != 1 {
        return Err(LoadError::PanicAbort);
    }
    if header.desc.is_null() {
        return Err(LoadError::BadDescriptor("no descriptor".into()));
    }
    // SAFETY: descriptor and its arrays are static data of the plugin.
    let desc = unsafe { &*header.desc };
    // SAFETY: static strings of the plugin.
    let (name, version, sdk_version) = unsafe {
        (
            desc.name.to_string_lossy(),
            desc.version.to_string_lossy(),
            header.sdk_version.to_string_lossy(),
        )
    };
    // SAFETY: the descriptor's tables are static data of the plugin.
    let values = unsafe {
        texts(
            desc.values,
            desc.n_values,
            pliant_sdk::abi::MAX_VALUES,
            "named values",
        )
    }?;
    if let Some(bad) = values
        .iter()
        .find(|n| n.is_empty() || !n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'))
    {
        return Err(LoadError::BadDescriptor(format!(
            "value name {bad:?} is not a plain identifier (letters, digits, `_`)"
        )));
    }
    // SAFETY: as above.
    let events = unsafe {
        texts(
            desc.events,
            desc.n_events,
            pliant_sdk::abi::MAX_EVENTS,
            "events",
        )
    }?;
    if let Some(bad) = events
        .iter()
        .find(|t| pliant_sdk::events::placeholders(t) > pliant_sdk::abi::EVENT_VALUES)
    {
        return Err(LoadError::BadDescriptor(format!(
            "event {bad:?} takes more than {} numbers",
            pliant_sdk::abi::EVENT_VALUES
        )));
    }
    Ok(Plugin {
        name,
        version,
        sdk_version,
        path: path.to_path_buf(),
        values,
        events,
        // SAFETY: static tables of the plugin.
        inputs: unsafe { port_infos(desc.inputs, desc.n_inputs) }?,
        // SAFETY: as above.
        outputs: unsafe { port_infos(desc.outputs, desc.n_outputs) }?,
        uses_robot: desc.uses & pliant_sdk::abi::USES_ROBOT != 0,
        flat_settings: desc.uses & pliant_sdk::abi::USES_FLAT_SETTINGS != 0,
        config_ports: desc.uses & pliant_sdk::abi::USES_CONFIG_PORTS != 0,
        own_process: desc.uses & pliant_sdk::abi::USES_OWN_PROCESS != 0,
        ports_fn: None,
        library: path.to_path_buf(),
        hash: String::new(),
        header,
    })
}

/// A table of `n` port descriptors, checked (sizes, alignment, the catalog's sizes).
///
/// # Safety
/// `ptr` must be null or point to `n` descriptors whose strings are live.
unsafe fn port_infos(ptr: *const PortDesc, n: usize) -> Result<Vec<PortInfo>, LoadError> {
    if n == 0 {
        return Ok(Vec::new());
    }
    if ptr.is_null() || n > 256 {
        return Err(LoadError::BadDescriptor(
            "port table pointer is null or absurdly long".into(),
        ));
    }
    // SAFETY: static array of n descriptors.
    let slice = unsafe { core::slice::from_raw_parts(ptr, n) };
    slice
        .iter()
        .map(|p| {
            // SAFETY: static strings of the plugin.
            let info = unsafe {
                PortInfo {
                    name: p.name.to_string_lossy(),
                    type_id: p.type_id,
                    type_name: p.type_name.to_string_lossy(),
                    size: p.size as usize,
                    align: p.align as usize,
                }
            };
            if info.align == 0 || info.align > 8 || info.size % info.align != 0 || info.size < 16 {
                return Err(LoadError::BadDescriptor(format!("port `{}` has size {} and alignment {} (messages are at least 16 bytes, aligned to at most 8)", info.name, info.size, info.align)));
            }
            if let Some(known) = pliant_sdk::MessageInfo::by_id(info.type_id)
                && known.size != info.size
            {
                return Err(LoadError::BadDescriptor(format!("port `{}` says {} is {} bytes, the catalog says {}", info.name, known.short_name, info.size, known.size)));
            }
            Ok(info)
        })
        .collect()
}

/// A descriptor's table of `n` static strings (value names, event templates), at most `max`.
///
/// # Safety
/// `table` must be null or point to `n` [`StrRef`]s of static strings.
unsafe fn texts(
    table: *const StrRef,
    n: usize,
    max: usize,
    what: &str,
) -> Result<Vec<String>, LoadError> {
    if n > max || (n > 0 && table.is_null()) {
        return Err(LoadError::BadDescriptor(format!(
            "{n} {what} declared; at most {max}"
        )));
    }
    if n == 0 {
        return Ok(Vec::new());
    }
    // SAFETY: per the contract.
    Ok(unsafe { core::slice::from_raw_parts(table, n) }
        .iter()
        // SAFETY: static strings of the plugin.
        .map(|t| unsafe { t.to_string_lossy() })
        .collect())
}

/// The result of a call into a plugin that can fail.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CallError {
    /// The plugin returned an error; location is 1-based (line, column) in the config text.
    Failed {
        /// The plugin's message.
        message: String,
        /// Where in its config text (or the robot description's, `in_robot`), if it said.
        location: Option<(u32, u32)>,
        /// The location is in the robot description, not the stage's config.
        in_robot: bool,
    },
    /// The plugin panicked (caught inside the plugin).
    Panicked(String),
}

impl CallError {
    /// What happened in lifecycle call `call` (`start`, `stop`), as a run reports it:
    /// `failed to start: …`, or the panic's message and `in stop`.
    pub fn during(&self, call: &str) -> String {
        match self {
            CallError::Panicked(m) => format!("{m} in {call}"),
            CallError::Failed { message, .. } => format!("failed to {call}: {message}"),
        }
    }
}

impl core::fmt::Display for CallError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            CallError::Failed { message, .. } => f.write_str(message),
            CallError::Panicked(m) => f.write_str(m),
        }
    }
}

const ERROR_CAPACITY: usize = 1024;

/// One created stage: a plugin and its handle.
pub struct StageInstance {
    /// The plugin it came from.
    pub plugin: Arc<Plugin>,
    handle: *mut c_void,
    error: Box<[u8; ERROR_CAPACITY]>,
    /// Bytes of `error` the last failed step wrote.
    error_len: usize,
    started: bool,
}

// SAFETY: a stage handle is a boxed `Stage` of its plugin, and `Stage: Send` (the SDK's bound,
// so `export_stage!` of a type that is not Send does not compile); the runtime uses it from
// one thread at a time: it creates and starts a replacement on a helper thread, hands it to
// the tick thread (live swap), and hands the old one back to be stopped and destroyed. The
// error buffer is owned. A raw pointer is all that keeps the compiler from seeing it.
unsafe impl Send for StageInstance {}

/// Decodes a table call's status and error buffer.
fn outcome(status: Status, buf: &ErrorBuf) -> Result<(), CallError> {
    if status == STATUS_OK {
        return Ok(());
    }
    // SAFETY: the buffer's storage is alive for the caller.
    let message = unsafe { buf.message() };
    Err(if status == STATUS_PANIC {
        CallError::Panicked(message)
    } else {
        CallError::Failed {
            message,
            location: buf.location(),
            in_robot: buf.origin == pliant_sdk::abi::ORIGIN_ROBOT,
        }
    })
}

impl StageInstance {
    /// Calls the plugin's `create` with the stage's RON config text, the robot description
    /// (handed on only if the plugin declares that it reads it) and the ceilings in force.
    pub fn create(
        plugin: Arc<Plugin>,
        config: &str,
        robot: Option<&str>,
        limits: &MotionLimits,
        rate_hz: f64,
    ) -> Result<StageInstance, CallError> {
        let mut error = Box::new([0u8; ERROR_CAPACITY]);
        let mut buf = ErrorBuf::over(&mut error[..]);
        let mut handle: *mut c_void = core::ptr::null_mut();
        let robot = if plugin.uses_robot {
            robot.unwrap_or("")
        } else {
            ""
        };
        // A stage that reads flat settings gets them made from the RON texts here, and its
        // errors about a line of them are located at that line's key in the RON text.
        let flat = if plugin.flat_settings {
            let flat = |text: &str, in_robot: bool| {
                pliant_sdk::flat::flatten(text).map_err(|e| CallError::Failed {
                    message: e.message,
                    location: e.location,
                    in_robot,
                })
            };
            let robot = if robot.is_empty() {
                String::new()
            } else {
                flat(robot, true)?
            };
            Some((flat(config, false)?, robot))
        } else {
            None
        };
        let (config_text, robot_text) = match &flat {
            Some((c, r)) => (c.as_str(), r.as_str()),
            None => (config, robot),
        };
        let context = CreateContext {
            robot: StrRef::borrow(robot_text),
            limits: *limits,
            rate_hz,
        };
        // SAFETY: ABI contract: valid strings and context, host-owned buffer, out pointer.
        let status = unsafe {
            (plugin.header.create)(StrRef::borrow(config_text), &context, &mut buf, &mut handle)
        };
        outcome(status, &buf).map_err(|e| match (&flat, e) {
            (
                Some((flat_config, flat_robot)),
                CallError::Failed {
                    message,
                    location: Some((line, _)),
                    in_robot,
                },
            ) => {
                let (flat, ron) = if in_robot {
                    (flat_robot, robot)
                } else {
                    (flat_config, config)
                };
                // The key, or the nearest field above it that the text writes (`joints.min`
                // for `joints.min.0`).
                let location = pliant_sdk::flat::key_of_line(flat, line).and_then(|key| {
                    let fields = pliant_sdk::Fields::of(ron);
                    let mut path = key;
                    loop {
                        if let Some(at) = fields.locate(path) {
                            return Some(at);
                        }
                        path = path.rsplit_once('.')?.0;
                    }
                });
                CallError::Failed {
                    message,
                    location,
                    in_robot,
                }
            }
            (_, e) => e,
        })?;
        if handle.is_null() {
            return Err(CallError::Failed {
                message: "create returned no stage".into(),
                location: None,
                in_robot: false,
            });
        }
        Ok(StageInstance {
            plugin,
            handle,
            error,
            error_len: 0,
            started: false,
        })
    }

    /// Calls the plugin's `start` (once; `tick` describes the first tick to come).
    pub fn start(&mut self, tick: &TickInfo) -> Result<(), CallError> {
        assert!(!self.started, "stage started twice");
        let mut buf = ErrorBuf::over(&mut self.error[..]);
        // SAFETY: handle from create, live tick and buffer.
        let status = unsafe { (self.plugin.header.start)(self.handle, tick, &mut buf) };
        outcome(status, &buf)?;
        self.started = true;
        Ok(())
    }

    /// Whether `start` succeeded and `stop` has not run yet.
    pub fn is_started(&self) -> bool {
        self.started
    }

    /// Calls the plugin's `stop` if it was started (`tick`: the last tick that ran). Stops at
    /// most once; a stage that was never started is not stopped.
    pub fn stop(&mut self, tick: &TickInfo) -> Result<(), CallError> {
        if !self.started {
            return Ok(());
        }
        self.started = false;
        let mut buf = ErrorBuf::over(&mut self.error[..]);
        // SAFETY: handle from create, live tick and buffer.
        let status = unsafe { (self.plugin.header.stop)(self.handle, tick, &mut buf) };
        outcome(status, &buf)
    }

    /// Calls the plugin's `step`. A failure leaves its message in the stage's own error buffer
    /// ([`StageInstance::step_message`]): a failing step allocates nothing here.
    ///
    /// # Safety
    /// Slots must match the plugin's ports in number and type and point to live messages.
    #[inline]
    pub unsafe fn step(
        &mut self,
        tick: &mut TickInfo,
        inputs: &[InputSlot],
        outputs: &mut [OutputSlot],
    ) -> Result<(), StepError> {
        let mut buf = ErrorBuf::over(&mut self.error[..]);
        // SAFETY: per the caller's contract.
        let status = unsafe {
            (self.plugin.header.step)(
                self.handle,
                tick,
                inputs.as_ptr(),
                inputs.len(),
                outputs.as_mut_ptr(),
                outputs.len(),
                &mut buf,
            )
        };
        if status == STATUS_OK {
            return Ok(());
        }
        self.error_len = buf.len.min(ERROR_CAPACITY);
        Err(if status == STATUS_PANIC {
            StepError::Panicked
        } else {
            StepError::Failed
        })
    }

    /// The message of the last failed step (the valid UTF-8 it begins with: a plugin's bytes
    /// are never trusted), borrowed from the error buffer.
    pub fn step_message(&self) -> &str {
        let written = &self.error[..self.error_len];
        match core::str::from_utf8(written) {
            Ok(m) => m,
            Err(e) => core::str::from_utf8(&written[..e.valid_up_to()]).unwrap_or(""),
        }
    }
}

/// How a step went wrong; its message is [`StageInstance::step_message`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepError {
    /// The plugin returned an error.
    Failed,
    /// The plugin panicked (caught inside the plugin).
    Panicked,
}

impl Drop for StageInstance {
    /// Destroys the stage. A started stage should have been stopped by the runner; if not
    /// (an error path), it is stopped here with an empty tick so `stop` still runs once.
    fn drop(&mut self) {
        let _ = self.stop(&TickInfo::default());
        // SAFETY: handle from create, destroyed once.
        unsafe { (self.plugin.header.destroy)(self.handle) };
    }
}

#[cfg(test)]
mod tests {
    use pliant_sdk::{Context, Stage, StageError, Tick, inputs, outputs};

    use super::*;

    inputs! {
        /// None.
        pub struct NoInputs {}
    }
    outputs! {
        /// None.
        pub struct NoOutputs {}
    }

    /// A stage whose only difference is what it declares.
    macro_rules! declaring {
        ($name:ident, $($decl:tt)*) => {
            struct $name;
            impl Stage for $name {
                type Inputs<'a> = NoInputs<'a>;
                type Outputs<'a> = NoOutputs<'a>;
                $($decl)*
                fn create(_: &str, _: &Context<'_>) -> Result<Self, StageError> {
                    Ok($name)
                }
                fn step(&mut self, _: &mut Tick, _: NoInputs<'_>, _: NoOutputs<'_>) -> Result<(), StageError> {
                    Ok(())
                }
            }
        };
    }

    declaring! { ThirtyThreeEvents, const EVENTS: &'static [&'static str] = &["said"; 33]; }
    declaring! { FiveNumbers, const EVENTS: &'static [&'static str] = &["fine {}", "{} {} {x} {n} {}"]; }
    declaring! { BadValueName, const VALUES: &'static [&'static str] = &["gain", "not a name"]; }
    declaring! {
        AtTheLimits,
        const EVENTS: &'static [&'static str] = &["{} {} {x} {n}"; 32];
        const VALUES: &'static [&'static str] = &["gain"];
    }

    fn load<S: Stage>() -> Result<Plugin, LoadError> {
        Plugin::from_static(pliant_sdk::__glue::static_header::<S>("declaring", "0"))
    }

    #[test]
    fn more_events_than_the_abi_keeps_are_refused_by_the_plugins_name() {
        let e = load::<ThirtyThreeEvents>().err().expect("refused");
        assert!(matches!(e, LoadError::BadDescriptor(_)), "{e}");
        assert!(e.to_string().contains("events"), "{e}");
    }

    #[test]
    fn an_event_with_more_numbers_than_a_slot_holds_is_refused() {
        let e = load::<FiveNumbers>().err().expect("refused");
        assert!(
            e.to_string()
                .contains("event \"{} {} {x} {n} {}\" takes more than 4 numbers"),
            "{e}"
        );
    }

    #[test]
    fn a_value_name_that_is_not_an_identifier_is_refused() {
        let e = load::<BadValueName>().err().expect("refused");
        assert!(
            e.to_string()
                .contains("\"not a name\" is not a plain identifier"),
            "{e}"
        );
    }

    #[test]
    fn what_fits_the_abi_exactly_loads() {
        let p = load::<AtTheLimits>().expect("at the limits");
        assert_eq!(p.events.len(), pliant_sdk::abi::MAX_EVENTS);
        assert_eq!(p.values, ["gain"]);
    }
}
