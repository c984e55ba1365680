//! A chain of stages over zenoh (the engine of ROS 2's rmw_zenoh), one process each, on
//! loopback TCP only (multicast scouting off): the source stamps a 64-byte probe, relays pass it
//! on serialised with serde (postcard), and the source, as the sink, records the time until it
//! returns. Prints one JSON line: {"p50_us":…, …}.
//!
//! `zenoh_chain --stages 9 --rate 1000 --duration 10 [--port 17447]`

use std::process::{Child, Command};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use zenoh::Wait;

#[derive(Serialize, Deserialize, Clone, Copy, Default)]
struct ProbeMsg {
    seq: u64,
    stamp_ns: u64,
    value: [f64; 6],
}

fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: valid out pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// A loopback-only peer: listens on `listen`, connects to `connect`.
fn session(listen: u16, connect: &[u16]) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", r#""peer""#).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c.insert_json5("scouting/gossip/enabled", "false").unwrap();
    c.insert_json5("listen/endpoints", &format!(r#"["tcp/127.0.0.1:{listen}"]"#)).unwrap();
    let eps: Vec<String> = connect.iter().map(|p| format!(r#""tcp/127.0.0.1:{p}""#)).collect();
    c.insert_json5("connect/endpoints", &format!("[{}]", eps.join(","))).unwrap();
    zenoh::open(c).wait().expect("zenoh session")
}

fn relay(k: usize, port: u16) {
    let s = session(port + k as u16, &[port + k as u16 - 1]);
    let publisher = s.declare_publisher(format!("pliant_chain/{k}")).wait().unwrap();
    let subscriber = s.declare_subscriber(format!("pliant_chain/{}", k - 1)).wait().unwrap();
    while let Ok(sample) = subscriber.recv() {
        let bytes = sample.payload().to_bytes();
        let Ok(msg) = postcard::from_bytes::<ProbeMsg>(&bytes) else { continue };
        if msg.seq == u64::MAX {
            let _ = publisher.put(postcard::to_stdvec(&msg).unwrap()).wait();
            break;
        }
        publisher.put(postcard::to_stdvec(&msg).unwrap()).wait().unwrap();
    }
    std::thread::sleep(Duration::from_millis(200));
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let port: u16 = arg(&args, "--port", 17447);
    if let Some(k) = args.iter().position(|a| a == "--relay").and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()) {
        return relay(k, port);
    }
    let stages: usize = arg(&args, "--stages", 9);
    let rate: f64 = arg(&args, "--rate", 1000.0);
    let duration: f64 = arg(&args, "--duration", 10.0);
    let exe = std::env::current_exe().unwrap();
    let mut children: Vec<Child> = (1..stages).map(|k| Command::new(&exe).args(["--relay", &k.to_string(), "--port", &port.to_string()]).spawn().unwrap()).collect();
    let s = session(port, &[port + stages as u16 - 1]);
    let publisher = s.declare_publisher("pliant_chain/0").wait().unwrap();
    let back = s.declare_subscriber(format!("pliant_chain/{}", stages - 1)).wait().unwrap();
    // Wait until the chain passes a message end to end.
    let t0 = Instant::now();
    loop {
        publisher.put(postcard::to_stdvec(&ProbeMsg::default()).unwrap()).wait().unwrap();
        if back.recv_timeout(Duration::from_millis(200)).ok().flatten().is_some() {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "the zenoh chain did not connect");
    }
    while back.try_recv().ok().flatten().is_some() {}
    let mut hist = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).unwrap();
    let period = Duration::from_secs_f64(1.0 / rate);
    let mut next = Instant::now();
    for seq in 1..=(duration * rate) as u64 {
        let msg = ProbeMsg { seq, stamp_ns: monotonic_ns(), value: [seq as f64; 6] };
        publisher.put(postcard::to_stdvec(&msg).unwrap()).wait().unwrap();
        loop {
            let Ok(Some(sample)) = back.recv_timeout(Duration::from_secs(1)) else { break };
            let got: ProbeMsg = postcard::from_bytes(&sample.payload().to_bytes()).unwrap();
            if got.seq == seq {
                let _ = hist.record((monotonic_ns() - got.stamp_ns).max(1));
                break;
            }
        }
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
    let _ = publisher.put(postcard::to_stdvec(&ProbeMsg { seq: u64::MAX, ..Default::default() }).unwrap()).wait();
    for c in children.iter_mut() {
        let _ = c.wait();
    }
    let q = |x: f64| hist.value_at_quantile(x) as f64 / 1e3;
    println!(
        "{{\"p50_us\": {:.2}, \"p90_us\": {:.2}, \"p99_us\": {:.2}, \"p999_us\": {:.2}, \"max_us\": {:.2}, \"count\": {}}}",
        q(0.5), q(0.9), q(0.99), q(0.999), hist.max() as f64 / 1e3, hist.len()
    );
}
