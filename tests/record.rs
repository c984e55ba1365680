//! `pliant record` and `pliant run --record`: the MCAP file read back by an independent
//! reader (the MCAP project's Python `mcap` package; installed into the target folder from
//! PyPI when the machine's Python lacks it), a recorder killed outright, a full disk.

use std::process::Command;
use std::time::Duration;

use pliant_tests::processes::{echo, spawn, start_in_standby, stop, wait_for, write};
use pliant_tests::{IpcPrefix, workspace_root};

/// The folder holding Python's `mcap` package when the machine's Python lacks it: installed
/// once from PyPI into the target folder (`pip install --target`), never into the system.
fn python_path() -> std::path::PathBuf {
    pliant_tests::python_package("python-mcap", "mcap==1.6.0", "mcap")
}

/// Runs `script` (Python, with the MCAP project's own `mcap` reader) on `file`; its stdout.
fn python_mcap(script: &str, file: &std::path::Path) -> String {
    let out = Command::new("python3")
        .args(["-c", script])
        .arg(file)
        .env("PYTHONPATH", python_path())
        .output()
        .expect("python3");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Per topic: encoding, schema name, schema encoding and message count; then every
/// `/frame/wrench` message as `W seq fx fy fz`.
const READ_ALL: &str = r#"
import sys, json, collections
from mcap.reader import make_reader
with open(sys.argv[1], 'rb') as f:
    r = make_reader(f)
    s = r.get_summary()
    n = collections.Counter()
    wrench = []
    for schema, ch, msg in r.iter_messages():
        n[ch.topic] += 1
        if ch.topic == '/frame/wrench':
            v = json.loads(msg.data)
            assert v['header']['seq'] == msg.sequence
            wrench.append((msg.sequence, v['force']))
    for c in s.channels.values():
        sc = s.schemas[c.schema_id]
        print('C', c.topic, c.message_encoding, sc.name, sc.encoding, n[c.topic])
    for seq, f in wrench:
        print('W', seq, repr(f[0]), repr(f[1]), repr(f[2]))
    for m in r.iter_metadata():
        print('M', m.name, ' '.join(sorted(m.metadata)))
"#;

#[test]
fn a_recorded_run_opens_in_a_standard_reader_with_a_channel_per_port_and_the_logged_forces() {
    let prefix = IpcPrefix::new();
    let dir = std::env::temp_dir().join(format!("pliant-record-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("run.mcap");
    let run_name = format!("test_record_{}", prefix.0);
    let run = pliant_tests::pliant(
        &prefix,
        &[
            "run",
            "pipeline.ron",
            "--ticks",
            "2000",
            "--var",
            &format!("run_name={run_name}"),
            "--record",
            out.to_str().unwrap(),
        ],
    );
    let said = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(run.status.success(), "{said}");
    assert!(
        said.contains("wrote 2000 frames (main: ticks 1…2000)")
            && said.contains("frames missed: 0"),
        "{said}"
    );
    let read = python_mcap(READ_ALL, &out);
    let channels: Vec<Vec<&str>> = read
        .lines()
        .filter(|l| l.starts_with("C "))
        .map(|l| l.split(' ').collect())
        .collect();
    // Every port of the pipeline, each in JSON with its schema, and the exact frames.
    for port in [
        "/sensor/counts",
        "/calibration/wrench",
        "/frame/wrench",
        "/admittance/twist",
        "/detour/proposal",
        "/safety/reference",
        "/safety/mode",
        "/ik/command",
        "/drive/joint_state",
        "/targets/target",
    ] {
        let c = channels
            .iter()
            .find(|c| c[1] == port)
            .unwrap_or_else(|| panic!("no channel {port}: {read}"));
        assert_eq!((c[2], c[4]), ("json", "jsonschema"), "{c:?}");
        assert!(c[3].starts_with("pliant."), "{c:?}");
    }
    let count = |topic: &str| -> u64 {
        channels.iter().find(|c| c[1] == topic).unwrap()[5]
            .parse()
            .unwrap()
    };
    assert_eq!(count("/pliant/frame/main"), 2000);
    assert_eq!(
        count("/sensor/counts"),
        2000,
        "one message per tick per produced port"
    );
    assert_eq!(count("/drive/joint_state"), 2000);
    assert!(
        read.contains("M pliant ") && read.contains("pipeline_text") && read.contains("plugins")
    );
    // The base-frame force of the recording is the run log's.
    let csv = std::fs::read_to_string(
        workspace_root()
            .join("runs")
            .join(&run_name)
            .join("log.csv"),
    )
    .unwrap();
    let logged: std::collections::HashMap<u64, [f64; 3]> = csv
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            ((v[0] * 1000.0).round() as u64, [v[13], v[14], v[15]])
        })
        .collect();
    let mut compared = 0;
    for l in read.lines().filter(|l| l.starts_with("W ")) {
        let v: Vec<f64> = l[2..].split(' ').map(|x| x.parse().unwrap()).collect();
        if let Some(f) = logged.get(&(v[0] as u64)) {
            for k in 0..3 {
                assert!(
                    (f[k] - v[1 + k]).abs() < 1e-6,
                    "tick {}: {f:?} vs {v:?}",
                    v[0]
                );
            }
            compared += 1;
        }
    }
    assert!(compared > 1900, "only {compared} ticks compared");
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(workspace_root().join("runs").join(&run_name)).ok();
}

#[test]
fn a_recorder_killed_outright_leaves_a_file_that_reads_to_its_last_second_and_the_loop_runs_on() {
    let prefix = IpcPrefix::new();
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron"))
        .unwrap()
        .replace("clock: Simulated", "clock: RealTime");
    let (run, file, run_name) = start_in_standby(&prefix, "record_kill", &text);
    let out = file.with_file_name("killed.mcap");
    let recorder = spawn(&prefix, &["record", "--out", out.to_str().unwrap()]);
    let tick = |prefix: &IpcPrefix| -> u64 {
        let line = echo(prefix, "safety.mode");
        pliant_tests::echoed(&line)
            .unwrap_or_else(|| panic!("{line}"))
            .tick
    };
    // From the moment it records (attaching takes what a loaded machine gives it).
    wait_for("the recorder to attach", Duration::from_secs(30), || {
        recorder.said().contains("pliant record: recording")
    });
    std::thread::sleep(Duration::from_millis(2500));
    let at_kill = tick(&prefix);
    let mut recorder = recorder;
    recorder.kill_supervisor(); // SIGKILL
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        tick(&prefix) > at_kill,
        "the loop stopped with its recorder"
    );
    // Read as a stream: a killed recorder leaves no index, only whole chunks.
    let read = python_mcap(
        r#"
import sys
from mcap.reader import NonSeekingReader
from mcap.exceptions import EndOfFile
seqs = []
try:
    for schema, ch, msg in NonSeekingReader(open(sys.argv[1], 'rb')).iter_messages(log_time_order=False):
        if ch.topic == '/pliant/frame/main':
            seqs.append(msg.sequence)
except EndOfFile:
    print('end of file')
print(len(seqs), seqs[0], seqs[-1])
"#,
        &out,
    );
    let last: u64 = read
        .split_whitespace()
        .last()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{read}"));
    // 1 kHz: at most the last second (and the echo's own delay) is missing.
    assert!(
        last + 1100 >= at_kill,
        "the recording ends at tick {last}, the recorder was killed near tick {at_kill}: {read}"
    );
    stop(prefix, run, &file, &run_name);
}

#[test]
fn a_full_disk_fails_the_recording_not_the_run_and_an_unwritable_path_is_said_at_once() {
    let prefix = IpcPrefix::new();
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron"))
        .unwrap()
        .replace("clock: Simulated", "clock: RealTime");
    let file = write(&prefix, "record_full.ron", &text);
    let run_name = format!("test_record_full_{}", prefix.0);
    let run = pliant_tests::pliant(
        &prefix,
        &[
            "run",
            file.to_str().unwrap(),
            "--ticks",
            "2500",
            "--var",
            &format!("run_name={run_name}"),
            "--record",
            "/dev/full",
        ],
    );
    let said = String::from_utf8_lossy(&run.stderr).into_owned();
    let summary = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(
        said.contains("cannot write the recording /dev/full") && said.contains("No space left"),
        "{said}"
    );
    assert!(
        summary.contains("stopped: ran 2500 ticks"),
        "the run did not go on: {summary}{said}"
    );
    assert_eq!(
        run.status.code(),
        Some(1),
        "a failed recording fails the command"
    );
    let bad = pliant_tests::pliant(
        &prefix,
        &[
            "run",
            "pipeline.ron",
            "--ticks",
            "10",
            "--record",
            "/nonexistent/dir/r.mcap",
        ],
    );
    let said = String::from_utf8_lossy(&bad.stderr).into_owned();
    assert!(
        bad.status.code() == Some(1)
            && said.contains("cannot create the recording /nonexistent/dir/r.mcap"),
        "{said}"
    );
    std::fs::remove_dir_all(file.parent().unwrap()).ok();
    std::fs::remove_dir_all(workspace_root().join("runs").join(&run_name)).ok();
}

#[test]
fn on_the_simulated_clock_the_recording_reaches_the_disk_chunk_by_chunk() {
    // Frames never stop coming on the simulated clock; the chunks must close all the same
    // (by size and by time), so a recorder killed outright loses at most its last second.
    let prefix = IpcPrefix::new();
    let dir = std::env::temp_dir().join(format!("pliant-record-sim-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("long.mcap");
    let run_name = format!("test_record_sim_{}", prefix.0);
    let run = spawn(
        &prefix,
        &[
            "run",
            "--ticks",
            "5000000",
            "--var",
            &format!("run_name={run_name}"),
            "--record",
            out.to_str().unwrap(),
        ],
    );
    let size = || std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
    wait_for("the first chunks on disk", Duration::from_secs(30), || {
        size() > 0
    });
    let first = size();
    wait_for(
        "more chunks on disk while the run goes on",
        Duration::from_secs(10),
        || size() > first,
    );
    let output = run.finish();
    let _ = output;
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(workspace_root().join("runs").join(run_name)).ok();
}

#[test]
fn a_stages_named_values_are_channels_of_the_recording_and_echo_shows_them() {
    // Live: `pliant echo STAGE.values` prints them by name.
    {
        let prefix = IpcPrefix::new();
        let text = std::fs::read_to_string(workspace_root().join("pipeline.ron"))
            .unwrap()
            .replace("clock: Simulated", "clock: RealTime");
        let (run, file, run_name) = start_in_standby(&prefix, "values_echo", &text);
        let said = echo(&prefix, "admittance.values");
        let values = pliant_tests::echoed(&said).unwrap_or_else(|| panic!("{said}"));
        assert_eq!(values.numbers("damping_n_s_per_m"), [20.0], "{said}");
        assert!(values.value["speed_m_s"].is_number(), "{said}");
        stop(prefix, run, &file, &run_name);
    }
    let prefix = IpcPrefix::new();
    let dir = std::env::temp_dir().join(format!("pliant-record-values-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("values.mcap");
    let run_name = format!("test_record_values_{}", prefix.0);
    let done = pliant_tests::pliant(
        &prefix,
        &[
            "run",
            "--ticks",
            "3000",
            "--var",
            &format!("run_name={run_name}"),
            "--record",
            out.to_str().unwrap(),
        ],
    );
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    // The MCAP project's reader: a json channel per stage that names values, each value a field.
    let read = python_mcap(
        r#"
import sys, json
from mcap.reader import make_reader
with open(sys.argv[1], 'rb') as f:
    r = make_reader(f)
    seen = {}
    for schema, ch, msg in r.iter_messages(topics=['/admittance/values', '/safety/values']):
        v = json.loads(msg.data)
        seen.setdefault(ch.topic, (schema.encoding, sorted(k for k in v if k != 'header'), v))
        last = (ch.topic, v)
    for t, (enc, names, v) in sorted(seen.items()):
        print(t, enc, ','.join(names), v['header']['seq'] > 0)
    print('damping', [v for t, (e, n, v) in seen.items() if t == '/admittance/values'][0]['damping_n_s_per_m'])
"#,
        &out,
    );
    assert!(
        read.contains("/admittance/values jsonschema damping_n_s_per_m,speed_m_s True")
            && read.contains("/safety/values jsonschema contact_force_n,distance_to_target_m True")
            && read.contains("damping 20.0"),
        "{read}"
    );
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(workspace_root().join("runs").join(run_name)).ok();
}
