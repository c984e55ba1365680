//! The thesis loop in simulation, recorded tick by tick (tests/thesis.rs, tests/fault_matrix.rs).

use std::cell::RefCell;
use std::rc::Rc;

use pliant_runtime::frame::FrameLayout;
use pliant_runtime::plugin::PluginSearch;
use pliant_runtime::scheduler::{self, TickObserver};
use pliant_sdk::{JointState, ModeReport, WristReference};

use crate::{IpcPrefix, workspace_root};

/// What the thesis loop did, tick by tick.
#[derive(Default)]
pub struct Trace {
    /// The measured joints [rad].
    pub joints: Vec<[f64; 4]>,
    /// The safety stage's mode report.
    pub modes: Vec<ModeReport>,
    /// The wrist reference [m].
    pub reference: Vec<[f64; 3]>,
}

struct Obs(Rc<RefCell<Trace>>);

fn read<T: pliant_sdk::Message>(layout: &FrameLayout, frame: &[u8], port: &str) -> T {
    let s = layout
        .find(port)
        .unwrap_or_else(|| panic!("no port {port}"));
    s.read(frame)
        .unwrap_or_else(|| panic!("{port} carries no {}", T::TYPE_NAME))
}

impl TickObserver for Obs {
    fn observe(&mut self, layout: &FrameLayout, frame: &[u8]) {
        let mut t = self.0.borrow_mut();
        t.joints
            .push(read::<JointState>(layout, frame, "drive.joint_state").position);
        t.modes
            .push(read::<ModeReport>(layout, frame, "safety.mode"));
        t.reference
            .push(read::<WristReference>(layout, frame, "safety.reference").position);
    }
}

/// Runs the default pipeline (optionally with its text edited) on a scenario.
pub fn run(scenario: &str, edit: impl Fn(String) -> String) -> (Trace, String) {
    let root = workspace_root();
    let prefix = IpcPrefix::new();
    let run_name = format!(
        "test_{}_{}",
        std::path::Path::new(scenario)
            .file_stem()
            .unwrap()
            .to_string_lossy(),
        prefix.0
    );
    let text = edit(std::fs::read_to_string(root.join("pipeline.ron")).unwrap());
    let path = root.join(format!("target/{run_name}.ron"));
    std::fs::write(&path, text).unwrap();
    let vars = [
        ("scenario".to_string(), scenario.to_string()),
        ("run_name".to_string(), run_name.clone()),
    ];
    let (plan, stages) =
        pliant_runtime::check_with(path.to_str().unwrap(), &PluginSearch::from_env(), &vars)
            .unwrap_or_else(|d| panic!("{d}"));
    let trace = Rc::new(RefCell::new(Trace::default()));
    let mut options = prefix.run_options();
    options.observers.push(Box::new(Obs(trace.clone())));
    let summary = scheduler::run(&plan, stages, options).unwrap();
    // No stage failed or panicked (what stages say, such as a drive holding until the first
    // command comes, are events too, and allowed).
    assert!(
        summary
            .stages
            .iter()
            .all(|s| s.errors == 0 && s.panicked_at.is_none()),
        "stage failures: {:?}",
        summary.events
    );
    assert!(
        !summary
            .events
            .iter()
            .any(|e| e.contains(") failed: ") || e.contains("panicked")),
        "stage failures: {:?}",
        summary.events
    );
    let out = root.join("runs").join(&run_name);
    let text = std::fs::read_to_string(out.join("summary.txt")).unwrap();
    for f in ["log.csv", "path.svg", "xyz.svg", "force.svg"] {
        assert!(out.join(f).metadata().unwrap().len() > 100, "{f} missing");
    }
    std::fs::remove_dir_all(out).ok();
    std::fs::remove_file(path).ok();
    (Rc::try_unwrap(trace).ok().unwrap().into_inner(), text)
}

/// No jump: between ticks no joint moves faster than its Table 2.1 speed limit, nothing is NaN.
pub fn assert_no_jump(t: &Trace) {
    assert_no_jump_at(t, 1e-3);
}

/// [`assert_no_jump`] for a loop of period `dt` [s].
pub fn assert_no_jump_at(t: &Trace, dt: f64) {
    let limits = pliant_arm::JointLimits::default();
    for w in t.joints.windows(2) {
        for k in 0..4 {
            assert!(w[1][k].is_finite());
            assert!(
                (w[1][k] - w[0][k]).abs() <= limits.max_speed[k] * dt + 1e-4,
                "joint {} jumped: {} → {}",
                k + 1,
                w[0][k],
                w[1][k]
            );
        }
    }
}
