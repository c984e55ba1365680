//! Remote groups over zenoh, on one machine: two "hosts" with separate iceoryx2 prefixes
//! linked only by their bridges over loopback TCP. The robot runs the thesis loop; the
//! planner (the target source) runs on the other host; tools reach the robot with `--remote`.

use std::time::Duration;

use pliant_sdk::SafetyMode;
use pliant_tests::processes::{Supervised, echo, joints, reach_target, spawn, wait_for, write};
use pliant_tests::{IpcPrefix, echoed_mode, kill, pliant, workspace_root};

/// A free loopback TCP port (closed again: the bridge takes it).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `remote.ron` (the thesis loop in real time, its target source `targets` in group
/// `planner` on another machine) with its bridge on loopback port `port`.
fn remote_pipeline(port: u16) -> String {
    let text = std::fs::read_to_string(workspace_root().join("remote.ron")).unwrap();
    assert!(text.contains("\"tcp/127.0.0.1:7447\""));
    text.replace(
        "\"tcp/127.0.0.1:7447\"",
        &format!("\"tcp/127.0.0.1:{port}\""),
    )
}

/// Two hosts: the robot (`pliant run FILE`) and the planner (`pliant run FILE --group
/// planner`), each under its own prefix; both stopped when dropped.
struct Hosts {
    robot: IpcPrefix,
    planner: IpcPrefix,
    robot_run: Option<Supervised>,
    planner_run: Option<Supervised>,
    file: std::path::PathBuf,
    endpoint: String,
    run_name: String,
}

fn run_args<'a>(file: &'a str, run_name: &'a str) -> Vec<String> {
    vec![
        "run".into(),
        file.into(),
        "--var".into(),
        "scenario=tests/scenarios/idle.ron".into(),
        "--var".into(),
        format!("run_name={run_name}"),
    ]
}

impl Hosts {
    /// Starts the robot and waits until its arm is in standby.
    fn robot() -> Hosts {
        Hosts::robot_running(remote_pipeline, "tcp")
    }

    /// Starts the robot on the pipeline `text(port)` (its bridge on loopback `port`, endpoint
    /// protocol `proto`) and waits until its arm is in standby.
    fn robot_running(text: impl FnOnce(u16) -> String, proto: &str) -> Hosts {
        let robot = IpcPrefix::new();
        let port = free_port();
        let file = write(&robot, "remote.ron", &text(port));
        let run_name = format!("test_remote_{}", robot.0);
        let args = run_args(file.to_str().unwrap(), &run_name);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let robot_run = spawn(&robot, &args);
        wait_for("the robot in standby", Duration::from_secs(30), || {
            echoed_mode(&echo(&robot, "safety.mode")) == Some(SafetyMode::STANDBY)
        });
        Hosts {
            robot,
            planner: IpcPrefix::new(),
            robot_run: Some(robot_run),
            planner_run: None,
            file,
            endpoint: format!("{proto}/127.0.0.1:{port}"),
            run_name,
        }
    }

    /// Starts the planner's host (its group and bridge) and waits until it has the robot's
    /// frames.
    fn start_planner(&mut self) {
        let name = format!("{}_planner", self.run_name);
        let mut args = run_args(self.file.to_str().unwrap(), &name);
        args.extend(["--group".into(), "planner".into()]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        self.planner_run = Some(spawn(&self.planner, &args));
        wait_for(
            "the robot's frames on the planner's host",
            Duration::from_secs(30),
            || echoed_mode(&echo(&self.planner, "safety.mode")) == Some(SafetyMode::STANDBY),
        );
    }

    /// What the robot's run has said so far.
    fn robot_said(&self) -> String {
        self.robot_run.as_ref().unwrap().said()
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        drop(self.planner_run.take());
        drop(self.robot_run.take());
        for n in [&self.run_name, &format!("{}_planner", self.run_name)] {
            std::fs::remove_dir_all(workspace_root().join("runs").join(n)).ok();
        }
        std::fs::remove_dir_all(self.file.parent().unwrap()).ok();
    }
}

/// `pliant echo drive.joint_state` once, through `--remote` (and `more` options), from a
/// process with a prefix of its own.
fn echo_joints_remotely(tool: &IpcPrefix, endpoint: &str, more: &[&str]) -> std::process::Output {
    let mut args = vec![
        "echo",
        "drive.joint_state",
        "-n",
        "1",
        "--timeout",
        "10",
        "--json",
        "--remote",
        endpoint,
    ];
    args.extend(more);
    pliant(tool, &args)
}

/// `pliant send target 0.3 -0.2 -0.2 --remote ENDPOINT`'s arguments.
fn send_target_to(endpoint: &str) -> Vec<&str> {
    vec![
        "send", "target", "0.3", "-0.2", "-0.2", "--remote", endpoint,
    ]
}

/// The tick `pliant echo --json` printed a value at.
fn tick_of(echoed: &str) -> u64 {
    pliant_tests::echoed(echoed).expect("an echoed value").tick
}

/// The pid of the process whose command line contains all of `parts`, in order.
fn pid_of(parts: &[&str]) -> Option<i32> {
    let want = parts.join("\0");
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: i32 = e.file_name().to_str()?.parse().ok()?;
        let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
        String::from_utf8_lossy(&cmd).contains(&want).then_some(pid)
    })
}

#[test]
fn a_target_sent_on_the_planners_host_moves_the_robots_arm_and_tools_reach_it_remotely() {
    let mut hosts = Hosts::robot();
    hosts.start_planner();
    let before = joints(&echo(&hosts.robot, "drive.joint_state"));
    // On the planner's host: into its own group's port, carried to the robot.
    reach_target(
        &hosts.planner,
        ["0.3", "-0.2", "-0.2"],
        Duration::from_secs(30),
    );
    let mode = echo(&hosts.robot, "safety.mode");
    assert!(
        pliant_tests::echoed_event(&mode) == Some(pliant_sdk::SafetyEvent::TARGET_REACHED),
        "the robot's own view: {mode}"
    );
    let after = joints(&echo(&hosts.robot, "drive.joint_state"));
    let moved = before
        .iter()
        .zip(&after)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        moved > 0.05,
        "the arm moved {moved} rad: {before:?} → {after:?}"
    );

    // A second copy of the planner (another machine) is refused while the first runs.
    let mut args = run_args(hosts.file.to_str().unwrap(), "unused");
    args.extend(["--group".into(), "planner".into()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = pliant(&IpcPrefix::new(), &args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("group `planner` of pipeline `thesis` already runs on another machine"),
        "{err}"
    );

    // A third process with a prefix of its own reaches the robot only through `--remote`.
    let tool = IpcPrefix::new();
    let ep = hosts.endpoint.clone();
    let out = echo_joints_remotely(&tool, &ep, &[]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success()
            && pliant_tests::echoed_fresh(&text)
            && text.contains(r#""type":"JointState""#),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = pliant(
        &tool,
        &["send", "target", "0.35", "0.05", "-0.15", "--remote", &ep],
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && said.contains("accepted by `safety`"),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // `top` and `record` over the same bridge: every group, the remote one included.
    let out = pliant(
        &tool,
        &[
            "top",
            "--once",
            "--json",
            "--timeout",
            "10",
            "--remote",
            &ep,
        ],
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("\"main\"") && text.contains("\"planner\""),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mcap = hosts.file.with_file_name("remote.mcap");
    let out = pliant(
        &tool,
        &[
            "record",
            "--duration",
            "1",
            "--timeout",
            "10",
            "-o",
            mcap.to_str().unwrap(),
            "--remote",
            &ep,
        ],
    );
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success()
            && (said.contains("2 groups: main, planner")
                || said.contains("2 groups: planner, main")),
        "{said}"
    );
    assert!(std::fs::metadata(&mcap).unwrap().len() > 10_000);
    assert!(
        hosts
            .robot_said()
            .contains("remote group `planner` connected"),
        "{}",
        hosts.robot_said()
    );
}

#[test]
fn a_killed_remote_group_goes_stale_the_loop_ticks_on_and_a_restart_resumes_as_does_a_killed_bridge()
 {
    let mut hosts = Hosts::robot();
    hosts.start_planner();
    let planner_pid = pid_of(&[hosts.file.to_str().unwrap(), "--group", "planner"])
        .expect("the planner's process");
    kill(planner_pid, 9);
    // Its bridge dies with it (PR_SET_PDEATHSIG).
    wait_for(
        "the planner's bridge to end",
        Duration::from_secs(10),
        || pid_of(&["pliant-bridge", "remote", hosts.file.to_str().unwrap()]).is_none(),
    );
    wait_for("the robot to notice", Duration::from_secs(10), || {
        hosts
            .robot_said()
            .matches("no frame from group `planner` (targets) within 0.3 s (remote link)")
            .count()
            >= 2
    });
    // The loop keeps ticking and the arm holds in standby.
    let first = echo(&hosts.robot, "safety.mode");
    let q0 = joints(&echo(&hosts.robot, "drive.joint_state"));
    std::thread::sleep(Duration::from_millis(500));
    let later = echo(&hosts.robot, "safety.mode");
    assert!(tick_of(&later) > tick_of(&first) + 100, "{first} → {later}");
    assert_eq!(echoed_mode(&later), Some(SafetyMode::STANDBY), "{later}");
    let q1 = joints(&echo(&hosts.robot, "drive.joint_state"));
    for (a, b) in q0.iter().zip(&q1) {
        assert!((a - b).abs() < 1e-3, "the arm holds: {q0:?} → {q1:?}");
    }
    // Started again, it resumes: a target from it moves the arm.
    drop(hosts.planner_run.take());
    hosts.start_planner();
    reach_target(
        &hosts.planner,
        ["0.3", "-0.2", "-0.2"],
        Duration::from_secs(30),
    );
    assert!(
        hosts
            .robot_said()
            .contains("receives group `planner` again"),
        "{}",
        hosts.robot_said()
    );
    // The robot's bridge killed: `pliant run` starts it again, the planner's side reconnects
    // by itself, and targets flow again.
    let bridge = pid_of(&["pliant-bridge", "robot", hosts.file.to_str().unwrap()])
        .expect("the robot's bridge");
    kill(bridge, 9);
    wait_for(
        "the robot's bridge to start again",
        Duration::from_secs(10),
        || {
            pid_of(&["pliant-bridge", "robot", hosts.file.to_str().unwrap()])
                .is_some_and(|p| p != bridge)
        },
    );
    assert!(
        hosts
            .robot_said()
            .contains("the robot's bridge ended (signal: 9"),
        "{}",
        hosts.robot_said()
    );
    reach_target(
        &hosts.planner,
        ["0.35", "0.05", "-0.15"],
        Duration::from_secs(30),
    );
}

#[test]
fn a_remote_group_of_another_layout_is_refused_on_connect_naming_both() {
    let hosts = Hosts::robot();
    // The planner's machine has another build: its group holds one more stage (other ports).
    let other = std::fs::read_to_string(&hosts.file).unwrap().replacen(
        "Group(name: \"planner\", stages: [\"targets\"]",
        "Group(name: \"planner\", stages: [\"targets\", \"extra\"]",
        1,
    );
    let other = other.replacen(
        "    stages: [",
        "    stages: [\n        Stage(name: \"extra\", plugin: \"probe_source\"),",
        1,
    );
    let other_file = hosts.file.with_file_name("other.ron");
    std::fs::write(&other_file, other).unwrap();
    let mut args = run_args(other_file.to_str().unwrap(), "unused");
    args.extend(["--group".into(), "planner".into()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = pliant(&hosts.planner, &args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("refused: pipeline `thesis` differs"), "{err}");
    assert!(
        err.contains("the robot has layout") && err.contains("[targets.target: CartesianTarget/1]"),
        "the robot's version: {err}"
    );
    assert!(
        err.contains("the remote group `planner` layout") && err.contains("extra.sample: Probe/1"),
        "this side's version: {err}"
    );
    // The robot never saw its frames and runs on.
    assert!(
        echoed_mode(&echo(&hosts.robot, "safety.mode")) == Some(SafetyMode::STANDBY),
        "{}",
        hosts.robot_said()
    );
}

/// The local addresses of the sockets process `pid` holds, per protocol (`tcp` listening
/// sockets only; every `udp` socket).
fn bound_addresses(pid: i32) -> Vec<(String, String)> {
    let inodes: Vec<String> = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .unwrap()
        .flatten()
        .filter_map(|e| {
            let l = std::fs::read_link(e.path()).ok()?;
            let l = l.to_string_lossy();
            Some(l.strip_prefix("socket:[")?.strip_suffix(']')?.to_string())
        })
        .collect();
    let mut out = Vec::new();
    for proto in ["tcp", "tcp6", "udp", "udp6"] {
        let table = std::fs::read_to_string(format!("/proc/{pid}/net/{proto}")).unwrap_or_default();
        for row in table.lines().skip(1) {
            let f: Vec<&str> = row.split_whitespace().collect();
            let (local, state, inode) = (f[1], f[3], f[9]);
            let listening = proto.starts_with("udp") || state == "0A";
            if listening && inodes.iter().any(|i| i == inode) {
                out.push((proto.to_string(), local.to_string()));
            }
        }
    }
    out
}

/// Whether a /proc/net address (`0100007F:1D27`, or 32 hex digits for IPv6) is loopback.
fn is_loopback(address: &str) -> bool {
    let ip = address.split(':').next().unwrap();
    match ip.len() {
        8 => ip.ends_with("7F"),                       // 127.x.x.x, little-endian
        _ => ip == "00000000000000000000000001000000", // ::1
    }
}

#[test]
fn without_tls_the_bridge_listens_on_loopback_only_and_refuses_a_peer_without_the_secret() {
    let mut hosts = Hosts::robot();
    // With the planner up, a target sent through the robot's bridge would be taken: what
    // stops a stranger's below is the bridge, nothing else.
    hosts.start_planner();
    let bridge = pid_of(&["pliant-bridge", "robot", hosts.file.to_str().unwrap()])
        .expect("the robot's bridge");
    let bound = bound_addresses(bridge);
    assert!(
        bound.iter().any(|(p, _)| p == "tcp"),
        "it listens: {bound:?}"
    );
    for (proto, address) in &bound {
        assert!(
            is_loopback(address),
            "{proto} socket on {address}: beyond loopback ({bound:?})"
        );
    }
    // The other side's bridge only connects: it listens nowhere.
    let remote = pid_of(&["pliant-bridge", "remote", hosts.file.to_str().unwrap()])
        .expect("the planner's bridge");
    assert_eq!(
        bound_addresses(remote),
        vec![],
        "the planner's bridge listens"
    );
    // A peer that does not hold this user's secret (another user's process) cannot connect:
    // its target never reaches the arm.
    let stranger = std::env::temp_dir().join(format!("pliant-stranger-{}", hosts.robot.0));
    std::fs::create_dir_all(stranger.join("pliant")).unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(
        stranger.join("pliant"),
        std::fs::Permissions::from_mode(0o700),
    )
    .unwrap();
    let port = hosts.endpoint.rsplit(':').next().unwrap();
    let secret = stranger.join(format!("pliant/bridge-loopback_{port}.secret"));
    std::fs::write(&secret, "not-the-secret").unwrap();
    std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o600)).unwrap();
    let out = std::process::Command::new(pliant_tests::pliant_bin())
        .args(send_target_to(&hosts.endpoint))
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &IpcPrefix::new().0)
        .env("XDG_RUNTIME_DIR", &stranger)
        .output()
        .unwrap();
    std::fs::remove_dir_all(&stranger).ok();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("cannot connect to zenoh endpoint"),
        "a stranger's secret: {}{err}",
        String::from_utf8_lossy(&out.stdout)
    );
    let mode = echo(&hosts.robot, "safety.mode");
    assert!(
        echoed_mode(&mode) == Some(SafetyMode::STANDBY)
            && pliant_tests::echoed_event(&mode) != Some(pliant_sdk::SafetyEvent::TARGET_ACCEPTED),
        "{mode}"
    );
}

/// Makes a certificate authority `name` in `dir` and, signed by it, a certificate and key
/// for each of `hosts` (valid for 127.0.0.1 and localhost), with the openssl command.
fn certificates(dir: &std::path::Path, name: &str, hosts: &[&str]) {
    let openssl = |args: &[&str]| {
        let out = std::process::Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .output()
            .expect("openssl (.ci/run installs it)");
        assert!(
            out.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let ca = format!("{name}.pem");
    let ca_key = format!("{name}.key");
    openssl(&[
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        &ca_key,
        "-out",
        &ca,
        "-days",
        "2",
        "-subj",
        &format!("/CN={name}"),
    ]);
    std::fs::write(
        dir.join("san.ext"),
        "subjectAltName=IP:127.0.0.1,DNS:localhost\n",
    )
    .unwrap();
    for h in hosts {
        let (key, csr, pem) = (format!("{h}.key"), format!("{h}.csr"), format!("{h}.pem"));
        openssl(&[
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            &key,
            "-out",
            &csr,
            "-subj",
            &format!("/CN={h}"),
        ]);
        openssl(&[
            "x509",
            "-req",
            "-in",
            &csr,
            "-CA",
            &ca,
            "-CAkey",
            &ca_key,
            "-CAcreateserial",
            "-out",
            &pem,
            "-days",
            "2",
            "-extfile",
            "san.ext",
        ]);
    }
}

#[test]
fn over_tls_only_a_peer_with_a_certificate_of_the_pipelines_authority_connects() {
    let dir = std::env::temp_dir().join(format!("pliant-tls-{}", IpcPrefix::new().0));
    std::fs::create_dir_all(&dir).unwrap();
    certificates(&dir, "ca", &["robot", "planner"]);
    certificates(&dir, "other_ca", &["stranger"]);
    let tls = |port: u16, host: &str, ca: &str| {
        format!(
            "bridge: Some(Bridge(endpoint: \"tls/127.0.0.1:{port}\", tls: Some(Tls(root_ca: \"{d}/{ca}.pem\", certificate: \"{d}/{host}.pem\", private_key: \"{d}/{host}.key\")))),",
            d = dir.display()
        )
    };
    let with_tls = |port: u16, host: &str, ca: &str| {
        remote_pipeline(port).replace(
            &format!("bridge: Some(Bridge(endpoint: \"tcp/127.0.0.1:{port}\")),"),
            &tls(port, host, ca),
        )
    };
    let hosts = Hosts::robot_running(|port| with_tls(port, "robot", "ca"), "tls");
    let port: u16 = hosts.endpoint.rsplit(':').next().unwrap().parse().unwrap();
    // What the planner's machine and a stranger's hold: the same file, their own certificates.
    let planner_file = hosts.file.with_file_name("tls_planner.ron");
    std::fs::write(&planner_file, with_tls(port, "planner", "ca")).unwrap();
    let stranger_file = hosts.file.with_file_name("tls_stranger.ron");
    std::fs::write(&stranger_file, with_tls(port, "stranger", "other_ca")).unwrap();
    let tool = IpcPrefix::new();
    let out = echo_joints_remotely(
        &tool,
        &hosts.endpoint,
        &["--tls-from", planner_file.to_str().unwrap()],
    );
    let text_out = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text_out.contains("JointState"),
        "{text_out}{}{}",
        String::from_utf8_lossy(&out.stderr),
        hosts.robot_said()
    );
    let out = pliant(
        &tool,
        &[
            send_target_to(&hosts.endpoint).as_slice(),
            &["--tls-from", stranger_file.to_str().unwrap()],
        ]
        .concat(),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("cannot connect to zenoh endpoint"),
        "a stranger's certificate: {}{err}",
        String::from_utf8_lossy(&out.stdout)
    );
    let mode = echo(&hosts.robot, "safety.mode");
    assert_ne!(
        pliant_tests::echoed_event(&mode),
        Some(pliant_sdk::SafetyEvent::TARGET_ACCEPTED),
        "{mode}"
    );
    drop(hosts);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_tool_pointed_at_no_robot_says_so_and_fails() {
    let tool = IpcPrefix::new();
    // No bridge ever listened here under this user: there is no secret to connect with.
    let port = free_port();
    let out = echo_joints_remotely(&tool, &format!("tcp/127.0.0.1:{port}"), &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("no bridge secret at")
            && err.contains("once it runs (`pliant run` starts it)"),
        "{err}"
    );
    // Beyond loopback without TLS, a tool refuses as the bridge does.
    let out = echo_joints_remotely(&tool, "tcp/10.0.0.1:7447", &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("reaches beyond this machine without TLS: refused"),
        "{err}"
    );
}

#[test]
fn a_force_loop_stage_goes_behind_a_remote_link_only_when_the_file_says_so() {
    let golden = workspace_root().join("tests/golden/config/remote_in_force_loop.ron");
    let text = std::fs::read_to_string(&golden).unwrap();
    let prefix = IpcPrefix::new();
    let refused = pliant(&prefix, &["check", golden.to_str().unwrap()]);
    assert!(!refused.status.success());
    let marked = write(
        &prefix,
        "force_loop.ron",
        &text.replace(
            "Zenoh(deadline_s: 0.3)",
            "Zenoh(deadline_s: 0.3, force_loop: true)",
        ),
    );
    let out = pliant(&prefix, &["check", marked.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_dir_all(marked.parent().unwrap()).ok();
}
