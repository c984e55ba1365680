//! `python`: a pliant stage whose class is written in Python.
//!
//! ```ron
//! Stage(name: "detour", plugin: "python",
//!       config: (module: "examples/python/detour_thesis.py", class: "DetourThesis", gain: 400.0),
//!       inputs: {"wrench": "frame.wrench", "joints": "drive.joint_state"})
//! ```
//!
//! CPython is embedded in the process that runs the stage (PyO3). The class (a
//! `pliant.Stage`, see core/sdk/python/pliant/stage.py) declares its ports by name and catalog
//! type; this plugin says them to the runtime for each stage (`USES_CONFIG_PORTS`), hands
//! `__init__` the rest of the config as a dict and a context (the robot description as a dict,
//! the ceilings, the rate), and each step the inputs as `pliant.messages` structures. What
//! Python raises is reported with the stage's traceback; a `pliant.ConfigError(key, …)` in
//! `__init__` is located at `key` in the pipeline file; an exception in `step` is a failed
//! step (its outputs stay stale, so a safety stage downstream holds).
//!
//! The module path is relative to the directory pliant runs in (or absolute). A changed file
//! is imported again when a stage is created from it (a swap, `--watch`).

use core::ffi::c_void;
use std::sync::Once;

use pliant_sdk::abi::{
    CreateContext, ErrorBuf, InputSlot, NEVER_WRITTEN, OutputSlot, PluginHeader, PortDesc,
    PortTable, STATUS_ERROR, STATUS_OK, STATUS_PANIC, StageDesc, Status, StrRef, TickInfo,
};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use ron::Value;

/// The folder holding the `pliant` Python package: `PLIANT_PYTHON_PATH`, else the SDK's.
fn python_path() -> String {
    std::env::var("PLIANT_PYTHON_PATH").unwrap_or_else(|_| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../../core/sdk/python").to_string()
    })
}

/// Starts the interpreter once per process, with libpython's symbols global (Python's C
/// extensions resolve against them; this plugin was opened RTLD_LOCAL) and the `pliant`
/// package on its path.
fn start_python() {
    static START: Once = Once::new();
    START.call_once(|| {
        let name = std::ffi::CString::new(env!("PLIANT_LIBPYTHON")).expect("a name");
        // SAFETY: promotes an already loaded library to global scope (RTLD_NOLOAD).
        unsafe {
            libc::dlopen(
                name.as_ptr(),
                libc::RTLD_NOW | libc::RTLD_GLOBAL | libc::RTLD_NOLOAD,
            )
        };
        Python::initialize();
        Python::attach(|py| {
            if let Ok(path) = py.import("sys").and_then(|s| s.getattr("path")) {
                let _ = path.call_method1("insert", (0, python_path()));
            }
        });
    });
}

/// The stage's config: the module and class, and everything else for `__init__`.
struct Where {
    module: String,
    class: String,
    rest: Vec<(String, Value)>,
}

/// Reads `(module: "…", class: "…", …)`.
fn where_of(text: &str) -> Result<Where, pliant_sdk::StageError> {
    let value: Value = pliant_sdk::parse_config(text)?;
    let fields = pliant_sdk::Fields::of(text);
    let Value::Map(map) = value else {
        return Err(fields.error(
            "module",
            "write the config as `(module: \"stages/my_stage.py\", class: \"MyStage\", …)`",
        ));
    };
    let (mut module, mut class, mut rest) = (None, None, Vec::new());
    for (k, v) in map.iter() {
        let Value::String(key) = k else { continue };
        match (key.as_str(), v) {
            ("module", Value::String(s)) => module = Some(s.clone()),
            ("class", Value::String(s)) => class = Some(s.clone()),
            ("module" | "class", _) => {
                return Err(fields.error(key, format!("`{key}` is a string in double quotes")));
            }
            _ => rest.push((key.clone(), v.clone())),
        }
    }
    let missing = |what: &str, example: &str| pliant_sdk::StageError {
        message: format!(
            "the python stage needs `{what}`: write `config: (module: \"stages/my_stage.py\", class: \"MyStage\", …)`{example}"
        ),
        location: None,
        origin: pliant_sdk::Origin::Config,
    };
    Ok(Where {
        module: module.ok_or_else(|| missing("module", ""))?,
        class: class.ok_or_else(|| missing("class", ""))?,
        rest,
    })
}

/// [`where_of`], its refusal written into the host's `error` buffer.
fn where_or_refuse(text: &str, error: *mut ErrorBuf) -> Option<Where> {
    where_of(text)
        .map_err(|e| {
            // SAFETY: the host's buffer, live for the call.
            unsafe { write_error(error, &e.message, e.location) }
        })
        .ok()
}

/// A RON value as a Python object (a struct or map a dict, a list or tuple a list).
fn to_python<'py>(py: Python<'py>, v: &Value) -> PyResult<Bound<'py, PyAny>> {
    use ron::value::Number as N;
    Ok(match v {
        Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any(),
        Value::Number(n) => match *n {
            N::F32(x) => f64::from(x.get()).into_pyobject(py)?.into_any(),
            N::F64(x) => x.get().into_pyobject(py)?.into_any(),
            N::I8(x) => i64::from(x).into_pyobject(py)?.into_any(),
            N::I16(x) => i64::from(x).into_pyobject(py)?.into_any(),
            N::I32(x) => i64::from(x).into_pyobject(py)?.into_any(),
            N::I64(x) => x.into_pyobject(py)?.into_any(),
            N::U8(x) => u64::from(x).into_pyobject(py)?.into_any(),
            N::U16(x) => u64::from(x).into_pyobject(py)?.into_any(),
            N::U32(x) => u64::from(x).into_pyobject(py)?.into_any(),
            N::U64(x) => x.into_pyobject(py)?.into_any(),
            #[allow(unreachable_patterns)]
            _ => py.None().into_bound(py),
        },
        Value::String(s) => s.into_pyobject(py)?.into_any(),
        Value::Char(c) => c.to_string().into_pyobject(py)?.into_any(),
        Value::Bytes(b) => PyBytes::new(py, b).into_any(),
        Value::Option(None) | Value::Unit => py.None().into_bound(py),
        Value::Option(Some(v)) => to_python(py, v)?,
        Value::Seq(items) => {
            let list = PyList::empty(py);
            for i in items {
                list.append(to_python(py, i)?)?;
            }
            list.into_any()
        }
        Value::Map(map) => {
            let d = PyDict::new(py);
            for (k, v) in map.iter() {
                let key = match k {
                    Value::String(s) => s.clone(),
                    other => format!("{other:?}"),
                };
                d.set_item(key, to_python(py, v)?)?;
            }
            d.into_any()
        }
    })
}

/// What Python raised, as the stage author reads it (traceback of their code, then the error).
fn describe(py: Python<'_>, e: &PyErr) -> String {
    let tb = e
        .traceback(py)
        .map_or_else(|| py.None().into_bound(py), |t| t.into_any());
    py.import("pliant._host")
        .and_then(|h| h.getattr("describe"))
        .and_then(|f| f.call1((e.value(py), tb)))
        .and_then(|s| s.extract::<String>())
        .unwrap_or_else(|_| e.to_string())
}

/// Writes `message` (at `location` in the config, if any) into the host's buffer.
///
/// # Safety
/// `error` is the host's live buffer.
unsafe fn write_error(error: *mut ErrorBuf, message: &str, location: Option<(u32, u32)>) {
    let (l, c) = location.unwrap_or((0, 0));
    // SAFETY: per the caller.
    unsafe { (*error).write(message, l, c) };
}

/// A Python error as a status: a `pliant.ConfigError` located at its key in `config`.
fn refuse(py: Python<'_>, e: &PyErr, config: &str, error: *mut ErrorBuf) -> Status {
    let value = e.value(py);
    let is_config = py
        .import("pliant")
        .and_then(|p| p.getattr("ConfigError"))
        .is_ok_and(|c| value.is_instance(&c).unwrap_or(false));
    let (message, location) = if is_config {
        let key: String = value
            .getattr("key")
            .and_then(|k| k.extract())
            .unwrap_or_default();
        let message: String = value
            .getattr("message")
            .and_then(|m| m.extract())
            .unwrap_or_else(|_| value.to_string());
        (message, pliant_sdk::Fields::of(config).locate(&key))
    } else {
        (format!("raised:\n{}", describe(py, e)), None)
    };
    // SAFETY: the host's buffer.
    unsafe { write_error(error, &message, location) };
    STATUS_ERROR
}

/// Runs `f`, a panic inside it reported as such (it must not unwind into the runtime).
fn guarded(error: *mut ErrorBuf, f: impl FnOnce() -> Status) -> Status {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(s) => s,
        Err(p) => {
            let what = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            if !error.is_null() {
                // SAFETY: the host's buffer.
                unsafe { write_error(error, &format!("panicked: {what}"), None) };
            }
            STATUS_PANIC
        }
    }
}

/// The ports of the class the config names.
unsafe extern "C" fn ports(
    config: StrRef,
    _: *const CreateContext,
    error: *mut ErrorBuf,
    table: *mut PortTable,
) -> Status {
    guarded(error, || {
        // SAFETY: the host's text.
        let text = unsafe { config.to_string_lossy() };
        let Some(w) = where_or_refuse(&text, error) else {
            return STATUS_ERROR;
        };
        start_python();
        Python::attach(|py| {
            let said = py
                .import("pliant._host")
                .and_then(|h| h.getattr("ports"))
                .and_then(|f| f.call1((w.module.as_str(), w.class.as_str())))
                .and_then(|r| r.extract::<(Vec<(String, u64)>, Vec<(String, u64)>)>());
            let (ins, outs) = match said {
                Ok(p) => p,
                Err(e) => return refuse(py, &e, &text, error),
            };
            // SAFETY: the host's table with room for `capacity` each way.
            let t = unsafe { &mut *table };
            for (list, room, n) in [
                (&ins, t.inputs, &mut t.n_inputs),
                (&outs, t.outputs, &mut t.n_outputs),
            ] {
                if list.len() > t.capacity {
                    // SAFETY: the host's buffer.
                    unsafe {
                        write_error(
                            error,
                            &format!(
                                "{} declares {} ports; at most {}",
                                w.class,
                                list.len(),
                                t.capacity
                            ),
                            None,
                        )
                    };
                    return STATUS_ERROR;
                }
                for (k, (name, type_id)) in list.iter().enumerate() {
                    let info = pliant_sdk::MessageInfo::by_id(*type_id).expect("checked by _host");
                    // The names live as long as the library: leaked, once per stage planned.
                    let name: &'static str = Box::leak(name.clone().into_boxed_str());
                    // SAFETY: k < capacity.
                    unsafe {
                        *room.add(k) = PortDesc {
                            name: StrRef::new(name),
                            type_id: *type_id,
                            type_name: StrRef::new(info.type_name),
                            size: info.size as u32,
                            align: info.align as u32,
                        }
                    };
                }
                *n = list.len();
            }
            STATUS_OK
        })
    })
}

/// One stage: the Python host object and its port counts.
struct PyStage {
    host: Py<PyAny>,
    sizes: Vec<usize>,
    inputs: Vec<usize>,
}

unsafe extern "C" fn create(
    config: StrRef,
    context: *const CreateContext,
    error: *mut ErrorBuf,
    handle: *mut *mut c_void,
) -> Status {
    guarded(error, || {
        // SAFETY: the host's text and context.
        let (text, ctx) = unsafe { (config.to_string_lossy(), &*context) };
        // SAFETY: as above.
        let robot = unsafe { ctx.robot.to_string_lossy() };
        let Some(w) = where_or_refuse(&text, error) else {
            return STATUS_ERROR;
        };
        start_python();
        Python::attach(|py| {
            let made = (|| -> PyResult<PyStage> {
                let cfg = PyDict::new(py);
                for (k, v) in &w.rest {
                    cfg.set_item(k, to_python(py, v)?)?;
                }
                let context = PyDict::new(py);
                let robot_value = if robot.trim().is_empty() {
                    py.None().into_bound(py)
                } else {
                    match pliant_sdk::parse_robot::<Value>(&robot) {
                        Ok(v) => to_python(py, &v)?,
                        Err(_) => py.None().into_bound(py),
                    }
                };
                context.set_item("robot", robot_value)?;
                let l = ctx.limits;
                let limits = PyDict::new(py);
                limits.set_item("cartesian_speed_m_s", l.cartesian_speed_m_s)?;
                limits.set_item("cartesian_accel_m_s2", l.cartesian_accel_m_s2)?;
                limits.set_item("contact_threshold_n", l.contact_threshold_n)?;
                limits.set_item("joint_speed_rad_s", l.joint_speed_rad_s)?;
                context.set_item("limits", limits)?;
                context.set_item("rate_hz", ctx.rate_hz)?;
                let host = py.import("pliant._host")?.getattr("Host")?.call1((
                    w.module.as_str(),
                    w.class.as_str(),
                    cfg,
                    context,
                ))?;
                let sizes_of = |which: &str| -> PyResult<Vec<usize>> {
                    let ports: Vec<(String, Bound<'_, PyAny>)> = host.getattr(which)?.extract()?;
                    ports
                        .iter()
                        .map(|(_, kind)| {
                            let id: u64 = kind.getattr("TYPE_ID")?.extract()?;
                            Ok(pliant_sdk::MessageInfo::by_id(id).map_or(0, |m| m.size))
                        })
                        .collect()
                };
                Ok(PyStage {
                    inputs: sizes_of("inputs")?,
                    sizes: sizes_of("outputs")?,
                    host: host.unbind(),
                })
            })();
            match made {
                Ok(stage) => {
                    // SAFETY: the host's out pointer.
                    unsafe { *handle = Box::into_raw(Box::new(stage)).cast() };
                    STATUS_OK
                }
                Err(e) => refuse(py, &e, &text, error),
            }
        })
    })
}

/// `(seq, stamp_ns, period_ns, simulated)` for Python.
fn tick_args(t: &TickInfo) -> (u64, u64, u64, bool) {
    (t.seq, t.stamp_ns, t.period_ns, t.simulated != 0)
}

unsafe extern "C" fn step(
    handle: *mut c_void,
    tick: *mut TickInfo,
    inputs: *const InputSlot,
    n_inputs: usize,
    outputs: *mut OutputSlot,
    n_outputs: usize,
    error: *mut ErrorBuf,
) -> Status {
    guarded(error, || {
        // SAFETY: the stage `create` made; the runtime's slots and tick.
        let (stage, t) = unsafe { (&*handle.cast::<PyStage>(), &*tick) };
        let (ins, outs) = unsafe {
            (
                core::slice::from_raw_parts(inputs, n_inputs),
                core::slice::from_raw_parts_mut(outputs, n_outputs),
            )
        };
        Python::attach(|py| {
            let raw = PyList::empty(py);
            let ages = PyList::empty(py);
            for (slot, &size) in ins.iter().zip(&stage.inputs) {
                if slot.staleness == NEVER_WRITTEN {
                    let _ = raw.append(py.None());
                    let _ = ages.append(py.None());
                } else {
                    // SAFETY: the input's message, `size` bytes in the frame.
                    let bytes = unsafe { core::slice::from_raw_parts(slot.data, size) };
                    let _ = raw.append(PyBytes::new(py, bytes));
                    let _ = ages.append(slot.staleness);
                }
            }
            let (seq, stamp, period, simulated) = tick_args(t);
            let result = stage
                .host
                .bind(py)
                .call_method1("step", (seq, stamp, period, simulated, raw, ages))
                .and_then(|r| r.extract::<Vec<Option<Vec<u8>>>>());
            match result {
                Ok(produced) => {
                    for ((slot, &size), bytes) in outs.iter_mut().zip(&stage.sizes).zip(produced) {
                        let Some(bytes) = bytes else { continue };
                        if bytes.len() != size {
                            continue;
                        }
                        // SAFETY: the output's room in the frame, `size` bytes.
                        unsafe { core::ptr::copy_nonoverlapping(bytes.as_ptr(), slot.data, size) };
                        slot.produced = 1;
                    }
                    STATUS_OK
                }
                Err(e) => {
                    // SAFETY: the host's buffer.
                    unsafe { write_error(error, &format!("raised:\n{}", describe(py, &e)), None) };
                    STATUS_ERROR
                }
            }
        })
    })
}

/// Calls the stage's `start` or `stop`.
fn lifecycle(
    handle: *mut c_void,
    tick: *const TickInfo,
    error: *mut ErrorBuf,
    which: &str,
) -> Status {
    guarded(error, || {
        // SAFETY: the stage `create` made and the runtime's tick.
        let (stage, t) = unsafe { (&*handle.cast::<PyStage>(), &*tick) };
        Python::attach(
            |py| match stage.host.bind(py).call_method1(which, tick_args(t)) {
                Ok(_) => STATUS_OK,
                Err(e) => {
                    // SAFETY: the host's buffer.
                    unsafe {
                        write_error(
                            error,
                            &format!("raised in {which}:\n{}", describe(py, &e)),
                            None,
                        )
                    };
                    STATUS_ERROR
                }
            },
        )
    })
}

unsafe extern "C" fn start(
    handle: *mut c_void,
    tick: *const TickInfo,
    error: *mut ErrorBuf,
) -> Status {
    lifecycle(handle, tick, error, "start")
}

unsafe extern "C" fn stop(
    handle: *mut c_void,
    tick: *const TickInfo,
    error: *mut ErrorBuf,
) -> Status {
    lifecycle(handle, tick, error, "stop")
}

unsafe extern "C" fn destroy(handle: *mut c_void) -> Status {
    guarded(core::ptr::null_mut(), || {
        // SAFETY: the box `create` made; the Python object is released with the GIL held.
        let stage = unsafe { Box::from_raw(handle.cast::<PyStage>()) };
        Python::attach(|_| drop(stage));
        STATUS_OK
    })
}

/// The plugin's header: no fixed ports (`USES_CONFIG_PORTS`), the robot description read, a
/// process of its own by default (`USES_OWN_PROCESS`).
fn header() -> &'static PluginHeader {
    static DESC: StageDesc = StageDesc {
        name: StrRef::new("python"),
        version: StrRef::new(env!("CARGO_PKG_VERSION")),
        inputs: core::ptr::null(),
        n_inputs: 0,
        outputs: core::ptr::null(),
        n_outputs: 0,
        // A Python stage runs in a process of its own unless the file keeps it in the loop's:
        // the interpreter lock and the garbage collector must not delay the loop.
        uses: pliant_sdk::abi::USES_CONFIG_PORTS
            | pliant_sdk::abi::USES_ROBOT
            | pliant_sdk::abi::USES_OWN_PROCESS,
        _pad: 0,
        values: core::ptr::null(),
        n_values: 0,
        events: core::ptr::null(),
        n_events: 0,
    };
    static HEADER: PluginHeader = PluginHeader {
        magic: pliant_sdk::abi::MAGIC,
        abi_version: pliant_sdk::abi::ABI_VERSION,
        panic_unwind: 1,
        sdk_version: StrRef::new(pliant_sdk::abi::SDK_VERSION),
        target: StrRef::new(pliant_sdk::abi::TARGET),
        desc: &DESC,
        create,
        step,
        destroy,
        start,
        stop,
    };
    &HEADER
}

/// The entry the runtime looks up.
#[unsafe(no_mangle)]
pub extern "C" fn pliant_stage_entry() -> *const PluginHeader {
    header()
}

/// The ports the runtime asks for each stage.
///
/// # Safety
/// Called by the runtime per the ABI ([`pliant_sdk::abi::PortsFn`]).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pliant_stage_ports(
    config: StrRef,
    context: *const CreateContext,
    error: *mut ErrorBuf,
    table: *mut PortTable,
) -> Status {
    // SAFETY: per the caller.
    unsafe { ports(config, context, error, table) }
}
