//! `netft_sensor`: an ATI Net F/T (or Axia) wrist force/torque sensor over RDT/UDP (the codec:
//! `pliant-rdt`).
//!
//! `start` opens a UDP socket (a small receive buffer, so records cannot queue up for seconds),
//! sends "start real-time streaming" and waits for the first record, sending the command again
//! with a doubling back-off when it is lost (reported; after `start_attempts` the start fails
//! with what to check). Every tick drains the socket and keeps the newest record: lost records
//! (gaps in the RDT sequence) and records out of order (dropped) are counted; datagrams that are
//! not records, or that come from another address, are counted and ignored. A record with a
//! non-zero status word is published with `Wrench::INVALID`, so the safety stage holds; no new
//! record this tick publishes nothing, so the wrench goes stale and the safety stage holds
//! within its staleness limit. `stop` sends "stop streaming" and reports the counts.
//!
//! A record is never believed beyond what the sensor can measure: a channel beyond the
//! calibration's rated range (`rated_force_n`, `rated_torque_n_m`; the defaults are those of
//! ATI's common Gamma SI-130-10 calibration at 10⁶ counts per unit), a count at the ends of
//! the i32 range, or a change between two records larger than `max_step_fraction` of the rated
//! range per record interval, publishes the wrench marked `Wrench::SATURATED`: the safety stage
//! faults and holds, as on the simulated path.
//!
//! Sequence numbers are compared in modular arithmetic (`int32(seq − last)`, as RDT wraps at
//! 2³²): < 1 is out of order, > 1 counts the records between as lost. A jump of more than
//! `max_sequence_jump` records is believed only when the next record continues from it (a
//! sensor that renumbered); a single record out of the stream's numbering is dropped as an
//! outlier and counted.
//!
//! Output: the wrench in the sensor frame [N, N·m] (force = counts / `counts_per_force`), for
//! `frame_rotation` — the sensor replaces `sim_ft_sensor` and `calibration` of the simulated
//! pipeline.
//!
//! The sensor is never biased without being told: `pliant send bias` writes a
//! [`DeviceCommand`] into the stage's `command` port (list it in the stage's `injectable`), and
//! the stage sends RDT's "set software bias" (0x0042) on the next tick and answers in the same
//! port; `bias_at_start: true` biases once at start, and says so.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use pliant_rdt as rdt;
use pliant_sdk::{
    Context, DeviceCommand, DeviceCommandCode, DeviceCommandResult, Fields, FrameId, Stage,
    StageError, Tick, Wrench, inputs, outputs, parse_config,
};
use rdt::{Command, Record, Request};

/// A bias request fails when no record came for this long [s]: the sensor is not streaming.
const SILENT_FOR_BIAS_S: f64 = 0.1;

/// Configuration of `netft_sensor`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetFtConfig {
    /// The sensor's address, e.g. "192.168.1.1:49152"; records from any other address are
    /// ignored.
    pub address: String,
    /// The local address to bind, e.g. "0.0.0.0:0" (any interface, a free port).
    pub bind: String,
    /// Counts per newton of this sensor's calibration (1…10⁹; often 1 000 000).
    pub counts_per_force: f64,
    /// Counts per newton-metre (1…10⁹; often 1 000 000).
    pub counts_per_torque: f64,
    /// Start commands sent before `start` gives up (1…20).
    pub start_attempts: u32,
    /// Wait for the first record after the first start command [s] (0.001…10); doubles after
    /// each attempt.
    pub first_wait_s: f64,
    /// Socket receive buffer [bytes] (1 024…1 048 576): a few records, so a slow reader sees
    /// the newest one, not a queue.
    pub receive_buffer_bytes: u32,
    /// While no record arrives, the start command is sent again this often [s] (0.05…60), so a
    /// sensor that restarts streams again.
    pub restart_every_s: f64,
    /// Bias the sensor once its stream has started (said on stderr). Only with the arm still
    /// and nothing touching the tool; off by default (bias with `pliant send bias`).
    pub bias_at_start: bool,
    /// The calibration's rated force range per axis (x, y, z) [N] (0.01…10⁵): a reading beyond
    /// it is saturated. Default: ATI Gamma SI-130-10 (±130, ±130, ±400 N).
    pub rated_force_n: [f64; 3],
    /// The calibration's rated torque range per axis [N·m] (0.001…10⁴). Default: ATI Gamma
    /// SI-130-10 (±10 N·m).
    pub rated_torque_n_m: [f64; 3],
    /// The largest change of a channel between two consecutive records, as a fraction of its
    /// rated range (0.01…2); a larger step is not a load the sensor can see in one record
    /// interval, and the record is marked saturated.
    pub max_step_fraction: f64,
    /// Sequence jumps beyond this many records are believed only when the next record
    /// continues from them (1…2³⁰).
    pub max_sequence_jump: u32,
}

impl Default for NetFtConfig {
    fn default() -> Self {
        NetFtConfig {
            address: format!("192.168.1.1:{}", rdt::PORT),
            bind: "0.0.0.0:0".into(),
            counts_per_force: 1e6,
            counts_per_torque: 1e6,
            start_attempts: 5,
            first_wait_s: 0.05,
            receive_buffer_bytes: 4096,
            restart_every_s: 0.5,
            bias_at_start: false,
            rated_force_n: [130.0, 130.0, 400.0],
            rated_torque_n_m: [10.0, 10.0, 10.0],
            max_step_fraction: 1.0,
            max_sequence_jump: 1 << 16,
        }
    }
}

inputs! {
    /// No inputs.
    pub struct NetFtInputs {}
}
outputs! {
    /// The wrench in the sensor frame, and the answer to the last command sent from outside
    /// (`pliant send bias`).
    pub struct NetFtOutputs { wrench: Wrench, command: DeviceCommand }
}

/// What the stage counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// Records received and used (the newest of each tick) or superseded within a tick.
    pub records: u64,
    /// Records the sequence numbers say never arrived.
    pub lost: u64,
    /// Records older than one already seen: dropped.
    pub out_of_order: u64,
    /// Datagrams that were not a 36-byte record.
    pub malformed: u64,
    /// Datagrams from another address.
    pub foreign: u64,
    /// Records with a non-zero status word.
    pub status_errors: u64,
    /// Records beyond the rated range, or a step no load can make: published as saturated.
    pub saturated: u64,
    /// Single records numbered out of the stream (a jump the next record did not confirm).
    pub outliers: u64,
    /// Start commands sent.
    pub start_commands: u32,
    /// Bias commands sent.
    pub bias_commands: u32,
}

/// The stage.
pub struct NetFt {
    config: NetFtConfig,
    /// What reading the records found that `step` says (renumbering, a first saturation).
    news: News,
    sensor: SocketAddr,
    socket: Option<UdpSocket>,
    last_sequence: Option<u32>,
    /// A record whose number jumped beyond `max_sequence_jump`: believed only if the next one
    /// continues from it.
    jumped: Option<Record>,
    /// The counts of the last record used (for the step check), and its sequence number.
    last_counts: Option<(u32, [i32; 6])>,
    /// Which of the 64 sequence numbers below the last one were counted lost (bit k: last −
    /// 1 − k): a reordered record that arrives late is then counted out of order, not lost.
    missing: u64,
    counts: Counts,
    /// The status word last reported (so each change is said once).
    status: u32,
    /// The first record's sequence number and pipeline time: the stream's rate is measured
    /// from the sequence numbers, so lost records count too.
    window: Option<(u32, f64)>,
    rate_said: bool,
    /// Pipeline time of the last record, and of the last start command sent for lack of one.
    last_record_s: f64,
    last_restart_s: f64,
    /// The stream is missing (said once per outage).
    silent: bool,
}

impl NetFt {
    /// What it counted so far.
    pub fn counts(&self) -> Counts {
        self.counts
    }

    fn send(&self, command: Command) -> std::io::Result<()> {
        let socket = self.socket.as_ref().expect("started");
        socket
            .send_to(
                &Request {
                    command,
                    sample_count: 0,
                }
                .encode(),
                self.sensor,
            )
            .map(drop)
    }

    /// Every datagram waiting in the socket; the newest record, if any came.
    fn drain(&mut self) -> Option<Record> {
        self.socket.as_ref()?;
        let mut buf = [0u8; 64];
        let mut newest = None;
        loop {
            let socket = self.socket.as_ref().expect("checked above");
            let (n, from) = match socket.recv_from(&mut buf) {
                Ok(x) => x,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(_) => break,
            };
            if from != self.sensor {
                self.counts.foreign += 1;
                continue;
            }
            // A datagram longer than the buffer arrives cut to it: not 36 bytes, malformed.
            let Some(r) = Record::decode(&buf[..n]) else {
                self.counts.malformed += 1;
                continue;
            };
            if let Some(r) = self.sequenced(r) {
                self.counts.records += 1;
                newest = Some(r);
            }
        }
        newest
    }

    /// The record if its sequence number follows the stream (modular: RDT wraps at 2³²), with
    /// losses counted; `None` if it is out of order or a single outlier.
    fn sequenced(&mut self, r: Record) -> Option<Record> {
        let Some(last) = self.last_sequence else {
            self.last_sequence = Some(r.rdt_sequence);
            return Some(r);
        };
        let gap = r.rdt_sequence.wrapping_sub(last) as i32;
        if (1..=self.config.max_sequence_jump as i32).contains(&gap) {
            // The stream goes on: a jump held back is an outlier.
            if self.jumped.take().is_some() {
                self.counts.outliers += 1;
            }
            self.counts.lost += (gap - 1) as u64;
            self.note_skipped(gap as u32);
            self.last_sequence = Some(r.rdt_sequence);
            return Some(r);
        }
        // Out of order, or a jump: believed when the next record continues from it.
        if let Some(j) = self.jumped.take() {
            let from_jump = r.rdt_sequence.wrapping_sub(j.rdt_sequence) as i32;
            if (1..=self.config.max_sequence_jump as i32).contains(&from_jump) {
                self.news.renumbered = Some((last, j.rdt_sequence));
                self.counts.lost += (from_jump - 1) as u64;
                self.last_sequence = Some(r.rdt_sequence);
                self.last_counts = None;
                return Some(r);
            }
            self.counts.outliers += 1;
        }
        if gap < 1 {
            // Late: if its number was counted lost, it was not lost after all.
            let behind = (-i64::from(gap)) as u32;
            if (1..=64).contains(&behind) && self.missing & (1 << (behind - 1)) != 0 {
                self.missing &= !(1 << (behind - 1));
                self.counts.lost -= 1;
            }
            self.counts.out_of_order += 1;
        } else {
            self.jumped = Some(r);
        }
        None
    }

    /// The stream moved `gap` numbers on: the `gap − 1` numbers between are missing so far.
    fn note_skipped(&mut self, gap: u32) {
        let shifted = if gap >= 64 { 0 } else { self.missing << gap };
        let skipped = match gap.saturating_sub(1) {
            0 => 0,
            n if n >= 64 => u64::MAX,
            n => (1u64 << n) - 1,
        };
        self.missing = shifted | skipped;
    }

    /// Whether a record is beyond what the sensor can measure: a channel past its rated range
    /// or at the ends of the i32 range, or a step from the last record no load can make.
    fn beyond_range(&self, r: &Record) -> bool {
        let c = &self.config;
        let range = |k: usize| {
            if k < 3 {
                c.rated_force_n[k] * c.counts_per_force
            } else {
                c.rated_torque_n_m[k - 3] * c.counts_per_torque
            }
        };
        let out_of_range = (0..6).any(|k| {
            let v = r.counts[k];
            v == i32::MIN || v == i32::MAX || f64::from(v).abs() > range(k)
        });
        let jumped = self.last_counts.is_some_and(|(seq, before)| {
            let intervals = f64::from(r.rdt_sequence.wrapping_sub(seq).max(1));
            (0..6).any(|k| {
                (f64::from(r.counts[k]) - f64::from(before[k])).abs()
                    > c.max_step_fraction * range(k) * intervals
            })
        });
        out_of_range || jumped
    }

    /// Sends "set software bias": the sensor's present reading becomes zero.
    fn bias(&mut self) -> std::io::Result<()> {
        self.send(Command::SetBias)?;
        self.counts.bias_commands += 1;
        Ok(())
    }

    /// The wrench of a record: invalid with a status error, saturated beyond the sensor's
    /// range (the step check needs the record before it, so this remembers `r`).
    fn wrench_of(&mut self, r: &Record) -> Wrench {
        let f = |k: usize| r.counts[k] as f64 / self.config.counts_per_force;
        let t = |k: usize| r.counts[k] as f64 / self.config.counts_per_torque;
        let mut flags = if r.status != 0 { Wrench::INVALID } else { 0 };
        if self.beyond_range(r) {
            flags |= Wrench::SATURATED;
            if self.counts.saturated == 0 {
                self.news.saturated = r.counts.iter().copied().max_by_key(|c| c.unsigned_abs());
            }
            self.counts.saturated += 1;
        }
        self.last_counts = Some((r.rdt_sequence, r.counts));
        Wrench {
            force: [f(0), f(1), f(2)],
            torque: [t(3), t(4), t(5)],
            frame: FrameId::Sensor as u32,
            flags,
            ..Default::default()
        }
    }
}

/// What reading the records found, for `step` to say.
#[derive(Default)]
struct News {
    /// The sensor renumbered its records: (the last number, the new one).
    renumbered: Option<(u32, u32)>,
    /// The first record beyond the range: its largest channel [counts].
    saturated: Option<i32>,
}

/// What `step` says ([`NetFt::EVENTS`], by index).
mod said {
    pub const SILENT: usize = 0;
    pub const STREAMS_AGAIN: usize = 1;
    pub const STATUS_ERROR: usize = 2;
    pub const STATUS_CLEAR: usize = 3;
    pub const RATE_DIFFERS: usize = 4;
    pub const BIASED: usize = 5;
    pub const BIAS_REFUSED_SILENT: usize = 6;
    pub const BIAS_NOT_SENT: usize = 7;
    pub const SATURATED: usize = 8;
    pub const RENUMBERED: usize = 9;
}

impl Stage for NetFt {
    type Inputs<'a> = NetFtInputs<'a>;
    type Outputs<'a> = NetFtOutputs<'a>;
    const EVENTS: &'static [&'static str] = &[
        "no record from the Net F/T for {} s; asking it to stream again every {} s",
        "the Net F/T streams again",
        "the Net F/T reports status {x}: its wrench is marked invalid (the safety stage holds) until the status clears",
        "the Net F/T status is clear again",
        "the sensor streams at {} Hz and the loop runs at {} Hz; set the sensor's RDT output rate to the loop rate (only the newest record of each tick is used)",
        "biased the Net F/T by request #{}: its present reading is now zero",
        "bias request #{} not carried out: the Net F/T has sent no record for {} s",
        "bias request #{} not carried out: the command could not be sent (OS error {})",
        "a record of the Net F/T is beyond its rated range or changed faster than any load can (largest channel {} counts): marked saturated, the safety stage holds",
        "the Net F/T renumbered its records ({} → {}): following the new numbering",
    ];

    fn create(text: &str, _context: &Context<'_>) -> Result<Self, StageError> {
        let config: NetFtConfig = parse_config(text)?;
        let f = Fields::of(text);
        let sensor: SocketAddr = config.address.parse().map_err(|_| {
            f.error("address", format!("`address` = {:?} is not an address: write IP:PORT, for example \"192.168.1.1:49152\"", config.address))
        })?;
        config.bind.parse::<SocketAddr>().map_err(|_| {
            f.error(
                "bind",
                format!(
                    "`bind` = {:?} is not an address: write IP:PORT, for example \"0.0.0.0:0\"",
                    config.bind
                ),
            )
        })?;
        f.within(
            "counts_per_force",
            config.counts_per_force,
            1.0,
            1e9,
            "counts/N",
        )?;
        f.within(
            "counts_per_torque",
            config.counts_per_torque,
            1.0,
            1e9,
            "counts/(N·m)",
        )?;
        f.within(
            "start_attempts",
            config.start_attempts as f64,
            1.0,
            20.0,
            "",
        )?;
        f.within("first_wait_s", config.first_wait_s, 0.001, 10.0, "s")?;
        f.within("restart_every_s", config.restart_every_s, 0.05, 60.0, "s")?;
        f.within(
            "receive_buffer_bytes",
            config.receive_buffer_bytes as f64,
            1024.0,
            1048576.0,
            "bytes",
        )?;
        f.each_within("rated_force_n", &config.rated_force_n, 0.01, 1e5, "N")?;
        f.each_within(
            "rated_torque_n_m",
            &config.rated_torque_n_m,
            0.001,
            1e4,
            "N·m",
        )?;
        f.within("max_step_fraction", config.max_step_fraction, 0.01, 2.0, "")?;
        f.within(
            "max_sequence_jump",
            f64::from(config.max_sequence_jump),
            1.0,
            f64::from(1u32 << 30),
            "records",
        )?;
        Ok(NetFt {
            config,
            sensor,
            socket: None,
            last_sequence: None,
            jumped: None,
            last_counts: None,
            missing: 0,
            counts: Counts::default(),
            status: 0,
            window: None,
            rate_said: false,
            last_record_s: 0.0,
            last_restart_s: 0.0,
            silent: false,
            news: News::default(),
        })
    }

    /// Opens the socket, starts the stream and waits for its first record.
    fn start(&mut self, tick: &Tick) -> Result<(), StageError> {
        let socket = UdpSocket::bind(&self.config.bind).map_err(|e| {
            format!(
                "cannot bind UDP {}: {e}; set `bind` to an address of this machine",
                self.config.bind
            )
        })?;
        set_receive_buffer(&socket, self.config.receive_buffer_bytes);
        socket
            .set_nonblocking(true)
            .map_err(|e| format!("cannot make the socket non-blocking: {e}"))?;
        self.socket = Some(socket);
        let mut wait = Duration::from_secs_f64(self.config.first_wait_s);
        for attempt in 1..=self.config.start_attempts {
            self.send(Command::StartRealTime)
                .map_err(|e| format!("cannot send to the Net F/T at {}: {e}", self.sensor))?;
            self.counts.start_commands = attempt;
            let until = Instant::now() + wait;
            while Instant::now() < until {
                if self.drain().is_some() {
                    self.last_record_s = tick.time();
                    if attempt > 1 {
                        eprintln!(
                            "netft_sensor: the Net F/T at {} answered start command {attempt} (the earlier ones were lost)",
                            self.sensor
                        );
                    }
                    if self.config.bias_at_start {
                        self.bias().map_err(|e| {
                            format!(
                                "cannot send the bias command to the Net F/T at {}: {e}",
                                self.sensor
                            )
                        })?;
                        eprintln!(
                            "netft_sensor: biased the Net F/T at {} at start (`bias_at_start: true`): its present reading is now zero",
                            self.sensor
                        );
                    }
                    return Ok(());
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            wait *= 2;
        }
        Err(format!(
            "no record from the Net F/T at {} after {} start commands ({:.2} s): is it powered, at that address, with RDT output enabled, and does no firewall drop UDP port {}?",
            self.sensor,
            self.config.start_attempts,
            self.config.first_wait_s * ((1u64 << self.config.start_attempts) - 1) as f64,
            self.sensor.port()
        )
        .into())
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        _inputs: NetFtInputs<'_>,
        mut outputs: NetFtOutputs<'_>,
    ) -> Result<(), StageError> {
        let now = tick.time();
        let asked = *outputs.command.current();
        if let Some(code) = asked.pending() {
            // A sensor that sends nothing cannot be biased: saying "done" would be a lie.
            let quiet_s = now - self.last_record_s;
            let result = match code {
                DeviceCommandCode::BIAS if self.silent || quiet_s > SILENT_FOR_BIAS_S => {
                    let quiet_ms = (quiet_s * 1e3).round() / 1e3;
                    tick.event(said::BIAS_REFUSED_SILENT, &[f64::from(asked.id), quiet_ms]);
                    DeviceCommandResult::FAILED
                }
                DeviceCommandCode::BIAS => match self.bias() {
                    Ok(()) => {
                        tick.event(said::BIASED, &[f64::from(asked.id)]);
                        DeviceCommandResult::DONE
                    }
                    Err(e) => {
                        let os = e.raw_os_error().map_or(f64::NAN, f64::from);
                        tick.event(said::BIAS_NOT_SENT, &[f64::from(asked.id), os]);
                        DeviceCommandResult::FAILED
                    }
                },
                _ => DeviceCommandResult::UNKNOWN_COMMAND,
            };
            outputs.command.put(asked.answered(result));
        }
        let Some(r) = self.drain() else {
            // Nothing new: the wrench goes stale and the safety stage holds. A sensor silent
            // for a while is asked again, so one that restarted streams again.
            let every = self.config.restart_every_s;
            if now - self.last_record_s >= every && now - self.last_restart_s >= every {
                if !self.silent {
                    tick.event(said::SILENT, &[every, every]);
                    self.silent = true;
                }
                self.last_restart_s = now;
                self.counts.start_commands += 1;
                // A sensor that restarted numbers its records from 1 again.
                self.last_sequence = None;
                self.jumped = None;
                self.last_counts = None;
                self.missing = 0;
                let _ = self.send(Command::StartRealTime);
            }
            return Ok(());
        };
        self.last_record_s = now;
        if self.silent {
            tick.event(said::STREAMS_AGAIN, &[]);
            self.silent = false;
        }
        if r.status != self.status {
            if r.status != 0 {
                self.counts.status_errors += 1;
                tick.event(said::STATUS_ERROR, &[f64::from(r.status)]);
            } else {
                tick.event(said::STATUS_CLEAR, &[]);
            }
            self.status = r.status;
        }
        // Stream rate against loop rate, once, after the first second.
        let (first, since) = *self.window.get_or_insert((r.rdt_sequence, now));
        if !self.rate_said && now - since >= 1.0 {
            let rate = f64::from(r.rdt_sequence.wrapping_sub(first)) / (now - since);
            if (rate - tick.rate_hz()).abs() > 0.1 * tick.rate_hz() {
                let loop_hz = tick.rate_hz().round();
                tick.event(said::RATE_DIFFERS, &[rate.round(), loop_hz]);
            }
            self.rate_said = true;
        }
        let wrench = self.wrench_of(&r);
        let news = core::mem::take(&mut self.news);
        if let Some(largest) = news.saturated {
            tick.event(said::SATURATED, &[f64::from(largest)]);
        }
        if let Some((from, to)) = news.renumbered {
            tick.event(said::RENUMBERED, &[f64::from(from), f64::from(to)]);
        }
        outputs.wrench.put(wrench);
        Ok(())
    }

    /// Stops the stream and says what was counted.
    fn stop(&mut self, _tick: &Tick) -> Result<(), StageError> {
        if self.socket.is_some() {
            let _ = self.send(Command::Stop);
            let c = self.counts;
            eprintln!(
                "netft_sensor: {} records, {} lost, {} out of order (dropped), {} outliers (dropped), {} malformed, {} from other addresses, {} with a status error, {} beyond the rated range",
                c.records,
                c.lost,
                c.out_of_order,
                c.outliers,
                c.malformed,
                c.foreign,
                c.status_errors,
                c.saturated
            );
        }
        self.socket = None;
        Ok(())
    }
}

/// A small receive buffer: the kernel keeps a few records, not seconds of them.
fn set_receive_buffer(socket: &UdpSocket, bytes: u32) {
    use std::os::fd::AsRawFd;
    let value = bytes as libc::c_int;
    // SAFETY: a valid socket and a c_int option value of the stated size.
    unsafe {
        libc::setsockopt(
            socket.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&value as *const libc::c_int).cast(),
            core::mem::size_of::<libc::c_int>() as libc::socklen_t,
        );
    }
}

pliant_sdk::export_stage!(NetFt, "netft_sensor");

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::testing::TestStage;

    /// A fake sensor on loopback: answers a start command with `records`.
    fn sensor() -> UdpSocket {
        UdpSocket::bind("127.0.0.1:0").unwrap()
    }

    fn config(sensor: &UdpSocket) -> String {
        format!(
            "(address: \"{}\", bind: \"127.0.0.1:0\", first_wait_s: 0.02, start_attempts: 3)",
            sensor.local_addr().unwrap()
        )
    }

    fn record(seq: u32, fx: i32, status: u32) -> [u8; rdt::RECORD_LEN] {
        Record {
            rdt_sequence: seq,
            ft_sequence: seq,
            status,
            counts: [fx, 0, 0, 0, 0, 0],
        }
        .encode()
    }

    #[test]
    fn bad_settings_are_refused_where_written() {
        assert!(
            TestStage::<NetFt>::create("(address: \"somewhere\")")
                .err()
                .unwrap()
                .contains("not an address")
        );
        assert!(
            TestStage::<NetFt>::create("(counts_per_force: 0.0)")
                .err()
                .unwrap()
                .contains("counts_per_force")
        );
        assert!(TestStage::<NetFt>::create("(first_wait_s: NaN)").is_err());
    }

    #[test]
    fn no_answer_fails_the_start_with_what_to_check() {
        let s = sensor();
        let e = TestStage::<NetFt>::new(&config(&s))
            .err()
            .expect("no records");
        assert!(
            e.contains("after 3 start commands") && e.contains("RDT output enabled"),
            "{e}"
        );
        // All three start commands reached the sensor, each the manual's 8 bytes.
        let mut buf = [0u8; 16];
        s.set_nonblocking(true).unwrap();
        let mut starts = 0;
        while let Ok((n, _)) = s.recv_from(&mut buf) {
            assert_eq!(
                &buf[..n],
                &Request {
                    command: Command::StartRealTime,
                    sample_count: 0
                }
                .encode()
            );
            starts += 1;
        }
        assert_eq!(starts, 3);
    }

    #[test]
    fn the_newest_record_is_used_losses_counted_and_garbage_ignored() {
        let s = sensor();
        let cfg = config(&s);
        // Answer the first start command from another thread, as a sensor would.
        let answer = std::thread::spawn(move || {
            let mut buf = [0u8; 16];
            let (_, stage) = s.recv_from(&mut buf).unwrap();
            s.send_to(&record(1, 1_000_000, 0), stage).unwrap();
            (s, stage)
        });
        let mut t = TestStage::<NetFt>::new(&cfg).unwrap();
        let (s, stage) = answer.join().unwrap();
        // Records 2, 4 and 5 (3 lost), one replayed old one, a truncated datagram, an oversized one.
        for d in [
            &record(2, 2_000_000, 0)[..],
            &record(4, 4_000_000, 0)[..],
            &record(3, 3_000_000, 0)[..],
            &record(5, 5_000_000, 0)[..],
            &[1, 2, 3][..],
            &[0u8; 40][..],
        ] {
            s.send_to(d, stage).unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
        t.step().unwrap();
        let w = t.output::<Wrench>("wrench").expect("a wrench");
        assert_eq!(
            (w.force[0], w.flags, w.frame),
            (5.0, 0, FrameId::Sensor as u32)
        );
        // Nothing new: nothing published, the wrench goes stale.
        t.step().unwrap();
        assert!(t.output::<Wrench>("wrench").is_none());
        // A status error marks the wrench invalid.
        s.send_to(&record(6, 0, 0x8000_0000), stage).unwrap();
        std::thread::sleep(Duration::from_millis(20));
        t.step().unwrap();
        assert_eq!(t.output::<Wrench>("wrench").unwrap().flags, Wrench::INVALID);
        drop(t); // stop: sends "stop streaming"
        let mut buf = [0u8; 16];
        s.set_read_timeout(Some(Duration::from_secs(1))).unwrap();
        let (n, _) = s.recv_from(&mut buf).unwrap();
        assert_eq!(
            Request::decode(&buf[..n]).map(|r| r.command),
            Some(Command::Stop)
        );
    }

    #[test]
    fn a_bias_request_is_sent_once_and_answered_in_the_command_port() {
        let s = sensor();
        let cfg = config(&s);
        let answer = std::thread::spawn(move || {
            let mut buf = [0u8; 16];
            let (_, stage) = s.recv_from(&mut buf).unwrap();
            s.send_to(&record(1, 0, 0), stage).unwrap();
            (s, stage)
        });
        let mut t = TestStage::<NetFt>::new(&cfg).unwrap();
        let (s, _stage) = answer.join().unwrap();
        // Never biased on its own.
        t.step().unwrap();
        assert!(t.output::<DeviceCommand>("command").is_none());
        t.inject(
            "command",
            DeviceCommand::default().asking(7, DeviceCommandCode::BIAS),
        );
        t.step().unwrap();
        let answered = t.output::<DeviceCommand>("command").expect("an answer");
        assert_eq!(
            (answered.done, answered.result),
            (7, DeviceCommandResult::DONE)
        );
        // Answered once: the next steps send nothing more.
        t.step().unwrap();
        assert!(t.output::<DeviceCommand>("command").is_none());
        // An unknown command is answered as such.
        t.inject("command", answered.asking(8, DeviceCommandCode(99)));
        t.step().unwrap();
        assert_eq!(
            t.output::<DeviceCommand>("command").unwrap().result,
            DeviceCommandResult::UNKNOWN_COMMAND
        );
        s.set_read_timeout(Some(Duration::from_secs(1))).unwrap();
        let mut buf = [0u8; 16];
        // (A loaded machine may have let the stage repeat its start before our answer came.)
        let next = loop {
            let (n, _) = s.recv_from(&mut buf).unwrap();
            let command = Request::decode(&buf[..n]).map(|r| r.command);
            if command != Some(Command::StartRealTime) {
                break command;
            }
        };
        assert_eq!(next, Some(Command::SetBias));
    }

    #[test]
    fn records_from_another_address_or_older_than_the_newest_are_not_used() {
        let s = sensor();
        let cfg = config(&s);
        let answer = std::thread::spawn(move || {
            let mut buf = [0u8; 16];
            let (_, stage) = s.recv_from(&mut buf).unwrap();
            s.send_to(&record(10, 0, 0), stage).unwrap();
            (s, stage)
        });
        let mut t = TestStage::<NetFt>::new(&cfg).unwrap();
        let (s, stage) = answer.join().unwrap();
        let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
        stranger.send_to(&record(99, 9_000_000, 0), stage).unwrap();
        // 13 first, then the older 12: the newest by sequence (13, 1 N) is used.
        for d in [
            &record(13, 1_000_000, 0)[..],
            &record(12, 2_000_000, 0)[..],
            &[0u8; 35][..],
        ] {
            s.send_to(d, stage).unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
        t.step().unwrap();
        assert_eq!(t.output::<Wrench>("wrench").unwrap().force[0], 1.0);
    }

    /// A started stage and the fake sensor that answered its start with record `first`.
    fn streaming(first: u32) -> (TestStage<NetFt>, UdpSocket, std::net::SocketAddr) {
        streaming_with(first, |c| c)
    }

    /// [`streaming`] with the config text changed by `edit`.
    fn streaming_with(
        first: u32,
        edit: impl FnOnce(String) -> String,
    ) -> (TestStage<NetFt>, UdpSocket, std::net::SocketAddr) {
        let s = sensor();
        let cfg = edit(config(&s));
        let answer = std::thread::spawn(move || {
            let mut buf = [0u8; 16];
            let (_, stage) = s.recv_from(&mut buf).unwrap();
            s.send_to(&record(first, 0, 0), stage).unwrap();
            (s, stage)
        });
        let t = TestStage::<NetFt>::new(&cfg).unwrap();
        let (s, stage) = answer.join().unwrap();
        (t, s, stage)
    }

    /// Sends `records` and steps once: the wrench published, if any.
    fn step_with(
        t: &mut TestStage<NetFt>,
        s: &UdpSocket,
        stage: std::net::SocketAddr,
        records: &[Record],
    ) -> Option<Wrench> {
        for r in records {
            s.send_to(&r.encode(), stage).unwrap();
        }
        std::thread::sleep(Duration::from_millis(30));
        t.step().unwrap();
        t.output::<Wrench>("wrench")
    }

    fn counts(seq: u32, counts: [i32; 6]) -> Record {
        Record {
            rdt_sequence: seq,
            ft_sequence: seq,
            status: 0,
            counts,
        }
    }

    #[test]
    fn a_record_beyond_the_rated_range_is_saturated_never_a_push() {
        let (mut t, s, stage) = streaming(1);
        let mut seq = 1;
        let mut next = |c: [i32; 6]| {
            seq += 1;
            counts(seq, c)
        };
        // Within the Gamma's ±130 N: an ordinary reading.
        let w = step_with(&mut t, &s, stage, &[next([20_000_000, 0, 0, 0, 0, 0])]).unwrap();
        assert_eq!((w.force[0], w.flags), (20.0, 0));
        // Every count at i32::MIN (status 0): ~2147 N, saturated, as is i32::MAX. The first
        // is said, as an event (never printed from step), the next ones not again.
        for extreme in [i32::MIN, i32::MAX] {
            let w = step_with(&mut t, &s, stage, &[next([extreme; 6])]).unwrap();
            assert_ne!(w.flags & Wrench::SATURATED, 0, "{extreme}: {w:?}");
            let said = t.said();
            if extreme == i32::MIN {
                assert_eq!(
                    said,
                    [
                        "a record of the Net F/T is beyond its rated range or changed faster than any load can (largest channel -2147483648 counts): marked saturated, the safety stage holds"
                    ]
                );
            } else {
                assert!(said.is_empty(), "{said:?}");
            }
        }
        // Past the rated range of one axis only (Fz 400 N, Tz 10 N·m).
        let _ = step_with(&mut t, &s, stage, &[next([0; 6])]);
        for c in [[0, 0, 401_000_000, 0, 0, 0], [0, 0, 0, 0, 0, -10_500_000]] {
            let _ = step_with(&mut t, &s, stage, &[next([0; 6])]);
            let w = step_with(&mut t, &s, stage, &[next(c)]).unwrap();
            assert_ne!(w.flags & Wrench::SATURATED, 0, "{c:?}");
        }
        // A step no load makes in one record (−100 N → +100 N along x, both in range).
        let _ = step_with(&mut t, &s, stage, &[next([-100_000_000, 0, 0, 0, 0, 0])]);
        let w = step_with(&mut t, &s, stage, &[next([100_000_000, 0, 0, 0, 0, 0])]).unwrap();
        assert_ne!(w.flags & Wrench::SATURATED, 0, "{w:?}");
        // Held there, the reading is believed again.
        let w = step_with(&mut t, &s, stage, &[next([100_000_000, 0, 0, 0, 0, 0])]).unwrap();
        assert_eq!(w.flags, 0);
        // The five above, and the three records that stepped back from an extreme reading.
        assert_eq!(t.stage().counts().saturated, 8);
    }

    #[test]
    fn a_range_of_the_config_replaces_the_default() {
        let (mut t, s, stage) = streaming_with(1, |c| {
            c.replace(")", ", rated_force_n: (500.0, 500.0, 500.0))")
        });
        let w = step_with(
            &mut t,
            &s,
            stage,
            &[counts(2, [0, 0, 450_000_000, 0, 0, 0])],
        )
        .unwrap();
        assert_eq!(w.flags, 0, "450 N is within a 500 N calibration");
        assert!(TestStage::<NetFt>::create("(rated_force_n: (1.0, NaN, 1.0))").is_err());
        assert!(TestStage::<NetFt>::create("(max_step_fraction: 0.0)").is_err());
    }

    #[test]
    fn sequence_numbers_wrap_around_and_a_single_forged_number_is_dropped() {
        let (mut t, s, stage) = streaming(u32::MAX - 1);
        // Across the wrap: MAX, 0, 1 follow MAX − 1, nothing lost.
        let w = step_with(
            &mut t,
            &s,
            stage,
            &[
                counts(u32::MAX, [0; 6]),
                counts(0, [0; 6]),
                counts(1, [1_000_000, 0, 0, 0, 0, 0]),
            ],
        )
        .unwrap();
        assert_eq!(w.force[0], 1.0);
        assert_eq!(
            (t.stage().counts().lost, t.stage().counts().out_of_order),
            (0, 0)
        );
        // A forged record far ahead, then the stream goes on: the forged one is dropped, the
        // stream's records are used, no fault, nothing counted lost.
        let w = step_with(
            &mut t,
            &s,
            stage,
            &[
                counts(3_000_000_000, [9_000_000; 6]),
                counts(2, [2_000_000, 0, 0, 0, 0, 0]),
            ],
        )
        .unwrap();
        assert_eq!((w.force[0], w.flags), (2.0, 0));
        let w = step_with(&mut t, &s, stage, &[counts(3, [3_000_000, 0, 0, 0, 0, 0])]).unwrap();
        assert_eq!(w.force[0], 3.0);
        let c = t.stage().counts();
        assert_eq!((c.lost, c.outliers + c.out_of_order), (0, 1), "{c:?}");
        // One numbered u32::MAX (behind, modulo 2³²): dropped as out of order.
        let w = step_with(
            &mut t,
            &s,
            stage,
            &[counts(u32::MAX, [9_000_000; 6]), counts(4, [0; 6])],
        )
        .unwrap();
        assert_eq!(w.force[0], 0.0);
        // A sensor that renumbers: a jump the next record confirms is followed.
        let _ = step_with(&mut t, &s, stage, &[counts(1_000_000, [0; 6])]);
        let w = step_with(
            &mut t,
            &s,
            stage,
            &[counts(1_000_001, [5_000_000, 0, 0, 0, 0, 0])],
        )
        .unwrap();
        assert_eq!(w.force[0], 5.0);
        assert_eq!(t.stage().counts().lost, 0);
    }

    #[test]
    fn a_bias_request_to_a_silent_sensor_fails() {
        let (mut t, _s, _stage) = streaming(1);
        // 0.2 s of ticks without a record.
        for _ in 0..200 {
            t.step().unwrap();
        }
        t.inject(
            "command",
            DeviceCommand::default().asking(9, DeviceCommandCode::BIAS),
        );
        t.step().unwrap();
        let answered = t.output::<DeviceCommand>("command").expect("an answer");
        assert_eq!(
            (answered.done, answered.result),
            (9, DeviceCommandResult::FAILED)
        );
        assert_eq!(t.stage().counts().bias_commands, 0);
    }

    #[test]
    fn a_reordered_record_is_counted_out_of_order_not_also_lost() {
        let (mut t, s, stage) = streaming(1);
        // 2, then 4 (3 looks lost), then 3 late, then 6 (5 lost), then 5 late, then 9: 7, 8 lost.
        let _ = step_with(
            &mut t,
            &s,
            stage,
            &[
                counts(2, [0; 6]),
                counts(4, [0; 6]),
                counts(3, [0; 6]),
                counts(6, [0; 6]),
                counts(5, [0; 6]),
                counts(9, [0; 6]),
            ],
        );
        let c = t.stage().counts();
        assert_eq!((c.lost, c.out_of_order), (2, 2), "{c:?}");
    }
}
