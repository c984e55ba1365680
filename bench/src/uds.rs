//! The peer "hand-rolled IPC": a chain of stages, one process each, passing a 64-byte probe
//! serialised with serde (postcard) over Unix domain sockets with blocking reads — what a
//! team writes when it has no middleware. The first process is the source and the sink: it
//! stamps each message, the relays pass it on, and it records the time until it comes back.

use pliant_runtime::scheduler::monotonic_ns;
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// The message: a header and six numbers (64 bytes in pliant's `Probe`).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, Default)]
pub struct ProbeMsg {
    /// Sequence number.
    pub seq: u64,
    /// Send time at the source [ns, CLOCK_MONOTONIC].
    pub stamp_ns: u64,
    /// Payload.
    pub value: [f64; 6],
}

fn send(stream: &mut UnixStream, msg: &ProbeMsg) -> std::io::Result<()> {
    let bytes = postcard::to_stdvec(msg).map_err(std::io::Error::other)?;
    let mut frame = Vec::with_capacity(4 + bytes.len());
    frame.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
    frame.extend_from_slice(&bytes);
    stream.write_all(&frame)
}

fn recv(stream: &mut UnixStream, buf: &mut Vec<u8>) -> std::io::Result<ProbeMsg> {
    let mut len = [0u8; 4];
    stream.read_exact(&mut len)?;
    buf.resize(u32::from_le_bytes(len) as usize, 0);
    stream.read_exact(buf)?;
    postcard::from_bytes(buf).map_err(std::io::Error::other)
}

fn socket(dir: &Path, k: usize) -> PathBuf {
    dir.join(format!("{k}.sock"))
}

/// Relay `k`: accept from k−1, connect to k+1, pass every message on until the input closes.
pub fn relay(dir: &Path, k: usize) -> std::io::Result<()> {
    let listener = UnixListener::bind(socket(dir, k))?;
    let mut downstream = connect_retry(&socket(dir, k + 1))?;
    let (mut upstream, _) = listener.accept()?;
    let mut buf = Vec::new();
    while let Ok(mut msg) = recv(&mut upstream, &mut buf) {
        for v in msg.value.iter_mut() {
            *v *= 1.0;
        }
        send(&mut downstream, &msg)?;
    }
    Ok(())
}

fn connect_retry(path: &Path) -> std::io::Result<UnixStream> {
    let t0 = Instant::now();
    loop {
        match UnixStream::connect(path) {
            Ok(s) => return Ok(s),
            Err(e) if t0.elapsed() > Duration::from_secs(10) => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

/// Runs a chain of `stages` (source + `stages − 1` relays, the source also being the sink) at
/// `rate_hz` for `duration_s`; `exe` is the binary that runs `relay` (`--relay K --dir D`).
/// With `cpu`, the source and every relay run on that one CPU (as pliant's default placement
/// puts blocking groups).
/// Returns the source → sink latency [ns].
pub fn run_chain(
    exe: &Path,
    stages: usize,
    rate_hz: f64,
    duration_s: f64,
    cpu: Option<usize>,
) -> std::io::Result<Histogram<u64>> {
    assert!(stages >= 2, "a chain needs a source and at least one relay");
    match cpu {
        None => run_chain_here(exe, stages, rate_hz, duration_s),
        // A thread of its own, pinned: the relays it starts inherit the pinning and the
        // caller's threads keep theirs.
        Some(cpu) => {
            let exe = exe.to_path_buf();
            std::thread::spawn(move || {
                pliant_runtime::scheduler::pin_current_thread(cpu)?;
                run_chain_here(&exe, stages, rate_hz, duration_s)
            })
            .join()
            .map_err(|_| std::io::Error::other("the UDS chain's thread panicked"))?
        }
    }
}

fn run_chain_here(
    exe: &Path,
    stages: usize,
    rate_hz: f64,
    duration_s: f64,
) -> std::io::Result<Histogram<u64>> {
    let dir = std::env::temp_dir().join(format!("pliant-uds-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    // The sink (stage `stages`) listens first; relays start from the end of the chain.
    let sink = UnixListener::bind(socket(&dir, stages))?;
    let mut children: Vec<Child> = Vec::new();
    for k in (1..stages).rev() {
        children.push(
            Command::new(exe)
                .args(["--relay", &k.to_string(), "--dir"])
                .arg(&dir)
                .spawn()?,
        );
        connect_probe(&dir, k)?;
    }
    let mut source = connect_retry(&socket(&dir, 1))?;
    let (mut back, _) = sink.accept()?;
    let mut hist = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("bounds");
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let ticks = (duration_s * rate_hz) as u64;
    let mut next = Instant::now();
    let mut buf = Vec::new();
    for seq in 1..=ticks {
        let msg = ProbeMsg {
            seq,
            stamp_ns: monotonic_ns(),
            value: [seq as f64; 6],
        };
        send(&mut source, &msg)?;
        let got = recv(&mut back, &mut buf)?;
        let _ = hist.record((monotonic_ns() - got.stamp_ns).max(1));
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
    drop(source);
    for mut c in children {
        let _ = c.wait();
    }
    std::fs::remove_dir_all(&dir).ok();
    Ok(hist)
}

/// Waits until relay `k` has bound its socket.
fn connect_probe(dir: &Path, k: usize) -> std::io::Result<()> {
    let t0 = Instant::now();
    while !socket(dir, k).exists() {
        if t0.elapsed() > Duration::from_secs(10) {
            return Err(std::io::Error::other(format!("relay {k} did not start")));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}
