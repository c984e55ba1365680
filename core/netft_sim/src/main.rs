//! `pliant-netft-sim`: a simulated ATI Net F/T sensor. It listens for RDT requests on a UDP port
//! and streams 36-byte records to whoever asked, at its own rate, until told to stop — the same
//! protocol the `netft_sensor` stage speaks to a real sensor, so the same stage code runs here
//! and on the robot.
//!
//! The force is the scenario's (the same files as `sim_ft_sensor`: pushes, obstacles, bottles)
//! at the wrist of the running pipeline's arm: the simulator reads the joints from the pipeline
//! (`--joints drive.joint_state`, over shared memory, like `pliant echo`) and turns the base-frame
//! force into the sensor frame with the robot description. For tests of the transport it can
//! lose (`--loss`), reorder (`--reorder`) and delay (`--delay-ms`) records, report a status error
//! (`--status-error-at`, `--status-error-for`) and stop streaming (`--stop-after`).

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use clap::Parser;
use nalgebra::Vector3;
use pliant_arm::scenario::{Scenario, World};
use pliant_arm::{Robot, kinematics::mounting_rotation};
use pliant_rdt::{Command, Record, Request};
use pliant_runtime::transport::{self, IpcNode};
use pliant_sdk::{JointState, MotionLimits};

/// Options.
#[derive(Parser)]
#[command(
    version,
    about = "A simulated ATI Net F/T sensor speaking RDT over UDP"
)]
struct Options {
    /// Where to listen for RDT requests.
    #[arg(long, default_value = "127.0.0.1:49152")]
    listen: SocketAddr,
    /// The scenario whose pushes and obstacles the sensor feels.
    #[arg(long, default_value = "scenarios/compliance_circles.ron")]
    scenario: String,
    /// The robot description (geometry and sensor mounting).
    #[arg(long, default_value = "robots/thesis_arm.ron")]
    robot: String,
    /// The port of the running pipeline that carries the measured joints.
    #[arg(long, default_value = "drive.joint_state")]
    joints: String,
    /// Records per second.
    #[arg(long, default_value_t = 1000.0)]
    rate: f64,
    /// Counts per newton (and per newton-metre).
    #[arg(long, default_value_t = 1e6)]
    counts_per_force: f64,
    /// Fraction of records not sent (0…1).
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    /// Fraction of records sent after the next one (0…1).
    #[arg(long, default_value_t = 0.0)]
    reorder: f64,
    /// Extra delay of every record [ms] (0…1000).
    #[arg(long, default_value_t = 0.0)]
    delay_ms: f64,
    /// Report a non-zero status word from this many seconds of streaming on.
    #[arg(long)]
    status_error_at: Option<f64>,
    /// …for this long [s].
    #[arg(long, default_value_t = 0.5)]
    status_error_for: f64,
    /// Stop streaming (silently, as a failing sensor would) after this many seconds.
    #[arg(long)]
    stop_after: Option<f64>,
    /// What the unbiased sensor reads with nothing touching it, Fx,Fy,Fz [N] in the sensor
    /// frame (a real sensor's offset; a bias request zeroes it).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "0,0,0"
    )]
    offset: Vec<f64>,
    /// Seed of the loss and reordering draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// The status word of a simulated fault (the manual's top bit: "a fault is present").
const STATUS_ERROR: u32 = 0x8000_0000;

/// The pipeline's measured joints, read on a thread of their own (finding the port and
/// receiving frames never stalls the stream), newest first. The thread ends, its iceoryx2 node
/// with it, once `stop` is set: join it before exiting, so the simulator leaves no node behind.
type Joints = Arc<Mutex<Option<[f64; 4]>>>;

fn follow_joints(port: String, stop: Arc<AtomicBool>) -> (Joints, std::thread::JoinHandle<()>) {
    let latest = Arc::new(Mutex::new(None));
    let out = latest.clone();
    let running = move || !stop.load(Ordering::Relaxed);
    let thread = std::thread::spawn(move || {
        let Ok(ipc) = IpcNode::new(
            &transport::prefix_from_env(),
            &format!("pliant-netft-sim-{}", std::process::id()),
        ) else {
            eprintln!(
                "pliant-netft-sim: no shared memory: the wrist stays at the scenario's start"
            );
            return;
        };
        while running() {
            let Ok(layout) = ipc.find_port(&port, Duration::from_millis(200)) else {
                continue;
            };
            let Ok(sub) = ipc.frame_subscriber(&layout) else {
                continue;
            };
            let slot = layout.find(&port).expect("found").clone();
            eprintln!(
                "pliant-netft-sim: reading the joints from `{port}` of pipeline `{}`",
                layout.pipeline
            );
            let mut quiet = Instant::now();
            while quiet.elapsed() < Duration::from_secs(2) && running() {
                while let Ok(Some(sample)) = sub.receive() {
                    if let Some(j) = slot
                        .read::<JointState>(pliant_runtime::frame::words_as_bytes(sample.payload()))
                    {
                        *out.lock().unwrap_or_else(|p| p.into_inner()) = Some(j.position);
                        quiet = Instant::now();
                    }
                }
                std::thread::sleep(Duration::from_micros(500));
            }
            // The pipeline went away: look for it again.
        }
    });
    (latest, thread)
}

/// xorshift64*: a deterministic draw in [0, 1).
fn draw(state: &mut u64) -> f64 {
    *state ^= *state >> 12;
    *state ^= *state << 25;
    *state ^= *state >> 27;
    (state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
}

fn main() -> std::process::ExitCode {
    let o = Options::parse();
    match run(&o) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(o: &Options) -> Result<(), String> {
    check_options(o)?;
    let scenario = Scenario::load(&o.scenario)?;
    let robot_text = std::fs::read_to_string(&o.robot)
        .map_err(|e| format!("cannot read the robot description {}: {e}", o.robot))?;
    let robot = Robot::parse(&robot_text, &MotionLimits::OUTER)
        .map_err(|e| format!("{}: {}", o.robot, e.message))?;
    let mounting = mounting_rotation(robot.sensor.mounting_rpy);
    let start_q = robot.joints_at(scenario.start)?;
    let socket = UdpSocket::bind(o.listen).map_err(|e| {
        format!(
            "cannot listen on UDP {}: {e}{}",
            o.listen,
            if e.kind() == std::io::ErrorKind::AddrInUse {
                " — another simulator or program holds that port: choose another with `--listen` (in devices.ron: `--var netft_port=49153`)"
            } else {
                ""
            }
        )
    })?;
    socket.set_nonblocking(true).map_err(|e| e.to_string())?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, stop.clone());
    }
    eprintln!(
        "pliant-netft-sim: RDT on {} ({} Hz, scenario {})",
        o.listen, o.rate, o.scenario
    );
    let (joints, follower) = follow_joints(o.joints.clone(), stop.clone());
    // What the sensor reads at rest at time `t` (the push and the offset at the start pose):
    // the load a bias zeroes before any stream has run.
    let present = |t: f64| -> [i32; 6] {
        let (_, wrist) = robot.geometry.wrist_pose(&start_q);
        counts_of(
            o,
            &((wrist * mounting).transpose() * scenario.push_force(t)),
        )
    };
    let mut world = World::new(&scenario);
    let period = Duration::from_secs_f64(1.0 / o.rate);
    let dt = period.as_secs_f64();
    let mut stream = Stream::default();
    // `ft_seq` counts the sensor's own samples since power-up, streaming or not.
    let (mut ft_seq, mut t, mut rng) = (0u32, 0.0f64, o.seed.max(1));
    let mut last_p: Option<Vector3<f64>> = None;
    let mut next = Instant::now();
    let mut buf = [0u8; 64];
    while !stop.load(Ordering::Relaxed) {
        // Requests: start, stop, bias.
        while let Ok((n, from)) = socket.recv_from(&mut buf) {
            stream.on_request(&buf[..n], from, || present(t));
        }
        let now = Instant::now();
        if now < next {
            std::thread::sleep((next - now).min(Duration::from_millis(1)));
            continue;
        }
        next += period;
        ft_seq = ft_seq.wrapping_add(1);
        let Some(to) = stream.client else {
            continue;
        };
        t += dt;
        let q = joints
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .unwrap_or(start_q);
        let (p, wrist) = robot.geometry.wrist_pose(&q);
        let v = last_p.map_or(Vector3::zeros(), |l| (p - l) / dt);
        last_p = Some(p);
        let f_base = scenario.push_force(t) + world.contact_force(&scenario, &p, &v, t, dt);
        let raw = counts_of(o, &((wrist * mounting).transpose() * f_base));
        stream.last_raw = raw;
        stream.rdt_seq = stream.rdt_seq.wrapping_add(1);
        let status = match o.status_error_at {
            Some(at) if t >= at && t < at + o.status_error_for => STATUS_ERROR,
            _ => 0,
        };
        let record = Record {
            rdt_sequence: stream.rdt_seq,
            ft_sequence: ft_seq,
            status,
            counts: core::array::from_fn(|k| raw[k] - stream.bias[k]),
        };
        if o.stop_after.is_some_and(|s| t >= s) {
            continue; // a sensor that stopped sending
        }
        if draw(&mut rng) < o.loss {
            stream.lost += 1;
            continue;
        }
        let reorder = || draw(&mut rng) < o.reorder;
        stream.send(&socket, to, record, reorder, now, o.delay_ms);
    }
    eprintln!(
        "pliant-netft-sim: {} records sent, {} dropped on purpose",
        stream.sent, stream.lost
    );
    stop.store(true, Ordering::Relaxed);
    let _ = follower.join();
    Ok(())
}

/// Refuses an option outside what the simulator models.
fn check_options(o: &Options) -> Result<(), String> {
    if o.offset.len() != 3 {
        return Err("--offset takes three forces [N], e.g. --offset 0,0,2.5".into());
    }
    for (name, v, lo, hi) in [
        ("--loss", o.loss, 0.0, 1.0),
        ("--reorder", o.reorder, 0.0, 1.0),
        ("--delay-ms", o.delay_ms, 0.0, 1000.0),
        ("--rate", o.rate, 1.0, 100_000.0),
        ("--counts-per-force", o.counts_per_force, 1.0, 1e9),
        ("--offset", o.offset[0], -1e3, 1e3),
        ("--offset", o.offset[1], -1e3, 1e3),
        ("--offset", o.offset[2], -1e3, 1e3),
    ] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(format!("{name} {v}: give a number in {lo}…{hi}"));
        }
    }
    Ok(())
}

/// The sensor's raw counts for force `f_sensor` [N] in its frame, with the offset (no torque).
fn counts_of(o: &Options, f_sensor: &Vector3<f64>) -> [i32; 6] {
    core::array::from_fn(|k| {
        if k < 3 {
            ((f_sensor[k] + o.offset[k]) * o.counts_per_force).round() as i32
        } else {
            0
        }
    })
}

/// The stream as a Net F/T keeps it: one at a time, to the address of the latest start
/// request (a second client's start takes the stream).
#[derive(Default)]
struct Stream {
    client: Option<SocketAddr>,
    /// Records left of a counted request.
    remaining: Option<u64>,
    /// Numbers the records of a stream from 1.
    rdt_seq: u32,
    streamed_once: bool,
    bias: [i32; 6],
    last_raw: [i32; 6],
    /// A record held back to be sent after the one that follows it (`--reorder`).
    held_back: Option<Record>,
    /// Records waiting for their `--delay-ms`.
    delayed: std::collections::VecDeque<(Instant, Record)>,
    sent: u64,
    lost: u64,
}

impl Stream {
    /// A request from `from`: start (a new stream numbered from 1, exactly its count of
    /// records, 0: until stopped), stop, or bias (the present reading becomes zero, the load
    /// now from `present` when no stream has run). Anything else is said and ignored.
    fn on_request(&mut self, datagram: &[u8], from: SocketAddr, present: impl Fn() -> [i32; 6]) {
        let request = Request::decode(datagram);
        match request.map(|r| r.command) {
            Some(Command::StartRealTime) | Some(Command::StartBuffered) => {
                let count = request.map_or(0, |r| r.sample_count);
                if self.client != Some(from) {
                    eprintln!("pliant-netft-sim: streaming to {from}");
                }
                self.client = Some(from);
                self.rdt_seq = 0;
                self.remaining = (count > 0).then_some(u64::from(count));
                self.held_back = None;
                self.delayed.clear();
                self.streamed_once = true;
            }
            Some(Command::Stop) => {
                eprintln!(
                    "pliant-netft-sim: stopped by {from} ({} records sent, {} dropped on purpose)",
                    self.sent, self.lost
                );
                self.client = None;
            }
            Some(Command::SetBias) => {
                if !self.streamed_once {
                    self.last_raw = present();
                }
                self.bias = self.last_raw;
                eprintln!(
                    "pliant-netft-sim: bias set by {from}: {:?} counts",
                    self.bias
                );
            }
            None => eprintln!(
                "pliant-netft-sim: ignored a datagram of {} bytes from {from}: not an RDT request",
                datagram.len()
            ),
        }
    }

    /// Sends `record` to `to` after `delay_ms` (held back one record when `reorder` says so,
    /// asked only when none is held back already), and ends a counted stream after its last
    /// record.
    fn send(
        &mut self,
        socket: &UdpSocket,
        to: SocketAddr,
        record: Record,
        reorder: impl FnOnce() -> bool,
        now: Instant,
        delay_ms: f64,
    ) {
        let mut out = vec![record];
        if let Some(prev) = self.held_back.take() {
            out.push(prev); // sent after the one that followed it
        } else if reorder() {
            self.held_back = out.pop();
        }
        for r in out {
            self.delayed
                .push_back((now + Duration::from_secs_f64(delay_ms / 1e3), r));
        }
        while self.delayed.front().is_some_and(|(due, _)| *due <= now) {
            let (_, r) = self.delayed.pop_front().expect("front");
            if socket.send_to(&r.encode(), to).is_ok() {
                self.sent += 1;
            }
        }
        if let Some(left) = &mut self.remaining {
            *left -= 1;
            if *left == 0 {
                self.remaining = None;
                self.client = None;
                self.held_back = None;
                self.delayed.clear();
            }
        }
    }
}
