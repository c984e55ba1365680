//! A Net F/T of the test's own (an RDT/UDP peer on loopback) whose stream a test scripts —
//! extreme counts, a frozen sequence, a wrap-around, a flood, a forged record — and the
//! default pipeline with `netft_sensor` in place of the simulated sensor and calibration
//! (tests/netft.rs, tests/fault_matrix.rs).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::time::Duration;

use crate::workspace_root;

/// The default pipeline in real time with the Net F/T at `port` in place of the simulated
/// sensor and its calibration (the sensor is biased in hardware, not tared).
pub fn netft_pipeline(port: u16) -> String {
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron")).unwrap();
    let sensor = "        Stage(name: \"sensor\", plugin: \"sim_ft_sensor\", config: (scenario: \"${scenario}\", report_dir: Some(\"runs/${run_name}\")),\n              feedback: {\"joints\": \"drive.joint_state\"}),\n        Stage(name: \"calibration\", plugin: \"calibration\", config: (tare_s: 0.2),\n              inputs: {\"counts\": \"sensor.counts\"}),\n";
    assert!(
        text.contains(sensor),
        "pipeline.ron changed: update tests/support/netft.rs"
    );
    text.replace(sensor, &format!("        Stage(name: \"netft\", plugin: \"netft_sensor\", config: (address: \"127.0.0.1:{port}\", bind: \"127.0.0.1:0\"), injectable: [\"command\"]),\n"))
        .replace("inputs: {\"wrench\": \"calibration.wrench\"}", "inputs: {\"wrench\": \"netft.wrench\"}")
        .replace("clock: Simulated", "clock: RealTime")
}

/// [`netft_pipeline`] at 200 Hz: a staleness limit of 3 periods is 15 ms, so a test's own
/// sensor thread that a loaded machine delays is not what a row measures.
pub fn netft_pipeline_200_hz(port: u16) -> String {
    let text = netft_pipeline(port);
    assert!(
        text.contains("rate_hz: 1000.0"),
        "pipeline.ron changed: update tests/support/netft.rs"
    );
    text.replace("rate_hz: 1000.0", "rate_hz: 200.0")
}

/// A free UDP port on loopback (bound and released; the sensor takes it next).
pub fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// What the scripted sensor streams (set at any time with [`ScriptedSensor::set`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Stream {
    /// Records numbered one after another, reading 0 N.
    Normal = 0,
    /// Every count at i32::MIN, status 0 (~2147 N on every axis at 10⁶ counts/N).
    Extreme = 1,
    /// The same sequence number again and again.
    Frozen = 2,
    /// Each record among 20 datagrams of garbage.
    Flood = 3,
    /// One record numbered 2³¹ ahead of the stream beside the stream's own (then normal
    /// again).
    ForgeOnce = 4,
}

/// The sensor: a thread answering "start streaming" with records at 1 kHz (on an absolute
/// schedule: a late thread catches up, as a sensor's own clock would not fall behind).
pub struct ScriptedSensor {
    stream: Arc<AtomicU8>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ScriptedSensor {
    /// Listens on `port`; its first record is numbered `first_sequence`.
    pub fn start(port: u16, first_sequence: u32) -> ScriptedSensor {
        let stream = Arc::new(AtomicU8::new(Stream::Normal as u8));
        let stop = Arc::new(AtomicBool::new(false));
        let (s, halt) = (stream.clone(), stop.clone());
        let socket = std::net::UdpSocket::bind(("127.0.0.1", port)).unwrap();
        let thread = std::thread::spawn(move || {
            socket.set_nonblocking(true).unwrap();
            let mut peer = None;
            let mut seq = first_sequence.wrapping_sub(1);
            let mut buf = [0u8; 64];
            let mut noise = 0x2545_f491_u32;
            let period = Duration::from_millis(1);
            let mut next = std::time::Instant::now();
            while !halt.load(Ordering::Relaxed) {
                let now = std::time::Instant::now();
                if now < next {
                    std::thread::sleep(next - now);
                    continue;
                }
                next += period;
                while let Ok((_, from)) = socket.recv_from(&mut buf) {
                    peer = Some(from);
                }
                let Some(to) = peer else {
                    continue;
                };
                let mode = s.load(Ordering::Relaxed);
                if mode != Stream::Frozen as u8 {
                    seq = seq.wrapping_add(1);
                }
                let record = |seq: u32, counts: [i32; 6]| {
                    pliant_rdt::Record {
                        rdt_sequence: seq,
                        ft_sequence: seq,
                        status: 0,
                        counts,
                    }
                    .encode()
                };
                match mode {
                    m if m == Stream::Extreme as u8 => {
                        let _ = socket.send_to(&record(seq, [i32::MIN; 6]), to);
                    }
                    m if m == Stream::Flood as u8 => {
                        for k in 0..20 {
                            noise ^= noise << 13;
                            noise ^= noise >> 17;
                            noise ^= noise << 5;
                            let garbage: Vec<u8> = (0..(noise % 64) as usize)
                                .map(|i| (noise >> (i % 24)) as u8)
                                .collect();
                            let _ = socket.send_to(&garbage, to);
                            if k == 10 {
                                let _ = socket.send_to(&record(seq, [0; 6]), to);
                            }
                        }
                    }
                    m if m == Stream::ForgeOnce as u8 => {
                        let _ =
                            socket.send_to(&record(seq.wrapping_add(1 << 31), [9_000_000; 6]), to);
                        let _ = socket.send_to(&record(seq, [0; 6]), to);
                        s.store(Stream::Normal as u8, Ordering::Relaxed);
                    }
                    _ => {
                        let _ = socket.send_to(&record(seq, [0; 6]), to);
                    }
                }
            }
        });
        ScriptedSensor {
            stream,
            stop,
            thread: Some(thread),
        }
    }

    /// Streams `s` from now on.
    pub fn set(&self, s: Stream) {
        self.stream.store(s as u8, Ordering::Relaxed);
    }
}

impl Drop for ScriptedSensor {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
