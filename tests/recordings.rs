//! Damaged, foreign and zstd recordings through `pliant diff` and `pliant replay`: every
//! damaged file is said to be damaged (which file, where, what) with exit 2, nothing crashes or
//! allocates without bound, and a recording recompressed by another writer (zstd, the mcap
//! CLI's default) reads as the same run.
//!
//! The mutation harness (`mutated_recordings_are_refused_or_read_never_crash`) runs
//! `PLIANT_FUZZ_CASES` cases (default 40); the long run documented in
//! docs/results/fuzz-recordings.md is
//! `cargo build --release --workspace && PLIANT_FUZZ_CASES=100000 cargo test --release --test recordings -- --nocapture mutated`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use pliant_tests::{IpcPrefix, pliant, pliant_bin, workspace_root};

struct Dir(PathBuf);
impl Drop for Dir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

/// A simulated run of the default pipeline recorded to `dir/a.mcap` (`ticks` ticks).
fn recorded(prefix: &IpcPrefix, dir: &Path, ticks: u32) -> PathBuf {
    let out = dir.join("a.mcap");
    let run_name = format!("test_recordings_{}", prefix.0);
    let done = pliant(
        prefix,
        &[
            "run",
            "--ticks",
            &ticks.to_string(),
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
    std::fs::remove_dir_all(workspace_root().join("runs").join(run_name)).ok();
    out
}

fn said(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Rewrites `from` into `to` with the MCAP project's Rust writer (another writer than
/// pliant's), compressed with `compression`, each message passed through `edit` (which may
/// change its bytes or drop it).
fn rewrite(
    from: &Path,
    to: &Path,
    compression: Option<mcap::Compression>,
    mut edit: impl FnMut(usize, &str, Vec<u8>) -> Option<Vec<u8>>,
) {
    let bytes = std::fs::read(from).unwrap();
    let mut writer = mcap::WriteOptions::new()
        .compression(compression)
        .create(std::io::BufWriter::new(std::fs::File::create(to).unwrap()))
        .unwrap();
    // The metadata record (pipeline text, layouts) as written.
    for record in mcap::read::LinearReader::new(&bytes).unwrap() {
        if let mcap::records::Record::Metadata(m) = record.unwrap() {
            writer.write_metadata(&m).unwrap();
        }
    }
    let mut channels = std::collections::HashMap::new();
    for (k, m) in mcap::MessageStream::new(&bytes).unwrap().enumerate() {
        let m = m.unwrap();
        let id = *channels.entry(m.channel.id).or_insert_with(|| {
            let schema = m
                .channel
                .schema
                .as_ref()
                .map(|s| writer.add_schema(&s.name, &s.encoding, &s.data).unwrap());
            writer
                .add_channel(
                    schema.unwrap_or(0),
                    &m.channel.topic,
                    &m.channel.message_encoding,
                    &m.channel.metadata,
                )
                .unwrap()
        });
        let Some(data) = edit(k, &m.channel.topic, m.data.into_owned()) else {
            continue;
        };
        writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: id,
                    sequence: m.sequence,
                    log_time: m.log_time,
                    publish_time: m.publish_time,
                },
                &data,
            )
            .unwrap();
    }
    writer.finish().unwrap();
}

/// The offset of the first chunk record (opcode 0x06), walking the file's records.
fn first_chunk(bytes: &[u8]) -> usize {
    let mut at = 8; // after the magic
    loop {
        let opcode = bytes[at];
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if opcode == 0x06 {
            return at;
        }
        at += 9 + len;
    }
}

#[test]
fn a_recording_recompressed_with_zstd_by_another_writer_is_the_same_run() {
    let prefix = IpcPrefix::new();
    let dir = Dir(std::env::temp_dir().join(format!("pliant-recordings-zstd-{}", prefix.0)));
    std::fs::create_dir_all(&dir.0).unwrap();
    let a = recorded(&prefix, &dir.0, 300);
    let z = dir.0.join("z.mcap");
    rewrite(&a, &z, Some(mcap::Compression::Zstd), |_, _, d| Some(d));
    let same = pliant(&prefix, &["diff", a.to_str().unwrap(), z.to_str().unwrap()]);
    let text = said(&same);
    assert!(
        same.status.success()
            && text.contains("identical:")
            && text.contains("byte-identical (300 frames)"),
        "{text}"
    );
    let replayed = pliant(&prefix, &["replay", z.to_str().unwrap()]);
    assert!(replayed.status.success(), "{}", said(&replayed));
}

#[test]
fn a_damaged_recording_is_said_to_be_damaged_where_and_what_with_exit_2() {
    let prefix = IpcPrefix::new();
    let dir = Dir(std::env::temp_dir().join(format!("pliant-recordings-bad-{}", prefix.0)));
    std::fs::create_dir_all(&dir.0).unwrap();
    let a = recorded(&prefix, &dir.0, 300);
    let bad = |name: &str| dir.0.join(name);
    // A frame shorter than its header.
    rewrite(&a, &bad("short_frame.mcap"), None, |k, topic, d| {
        Some(if topic == "/pliant/frame/main" && k > 100 {
            d[..10].to_vec()
        } else {
            d
        })
    });
    // A port message that is not JSON.
    rewrite(&a, &bad("not_json.mcap"), None, |k, topic, d| {
        Some(if topic == "/frame/wrench" && k > 200 {
            b"{\"force\": [1, 2".to_vec()
        } else {
            d
        })
    });
    // A forged frame that announces the last tick there is.
    rewrite(&a, &bad("forged_tick.mcap"), None, |k, topic, mut d| {
        if topic == "/pliant/frame/main" && k > 300 && k < 320 {
            d[16..24].copy_from_slice(&u64::MAX.to_ne_bytes());
        }
        Some(d)
    });
    // 64 bytes of garbage inside a chunk, and a chunk claiming 2⁶² bytes.
    let bytes = std::fs::read(&a).unwrap();
    let mut garbage = bytes.clone();
    let mid = garbage.len() / 2;
    for (i, b) in garbage[mid..mid + 64].iter_mut().enumerate() {
        *b = (i as u8).wrapping_mul(151).wrapping_add(7);
    }
    std::fs::write(bad("garbage.mcap"), &garbage).unwrap();
    let chunk = first_chunk(&bytes);
    let mut huge = bytes.clone();
    // Chunk record: opcode, u64 length, then start, end time and the uncompressed size.
    huge[chunk + 1 + 8 + 16..chunk + 1 + 8 + 24].copy_from_slice(&(1u64 << 62).to_le_bytes());
    std::fs::write(bad("huge_chunk.mcap"), &huge).unwrap();
    let mut huge_record = bytes.clone();
    huge_record[chunk + 1..chunk + 9].copy_from_slice(&(1u64 << 62).to_le_bytes());
    std::fs::write(bad("huge_record.mcap"), &huge_record).unwrap();

    for (name, expect) in [
        ("short_frame.mcap", "fewer than its header"),
        ("not_json.mcap", "is not JSON"),
        ("forged_tick.mcap", "claims tick 18446744073709551615"),
        ("garbage.mcap", "is damaged at or before byte"),
        ("huge_chunk.mcap", "is damaged at or before byte"),
        ("huge_record.mcap", "is damaged at or before byte"),
    ] {
        let path = bad(name);
        let path = path.to_str().unwrap();
        for args in [
            vec!["diff", a.to_str().unwrap(), path],
            vec!["replay", path],
        ] {
            if name == "forged_tick.mcap" && args[0] == "diff" {
                continue; // diff compares ticks as they are; the forged one differs there
            }
            let out = pliant(&prefix, &args);
            let text = said(&out);
            assert_eq!(out.status.code(), Some(2), "{name} {args:?}: {text}");
            assert!(
                text.contains(path) && text.contains(expect),
                "{name} {args:?}: {text}"
            );
            assert!(
                !text.contains("ports differ"),
                "{name}: compared past the damage: {text}"
            );
        }
    }
}

/// A small deterministic generator (xorshift64*), so a failing case can be run again.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// One mutation of `bytes`: garbage over a span, a cut, a duplicated span, a byte flipped, a
/// length-sized field set to a huge value.
fn mutate(rng: &mut Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for _ in 0..1 + rng.below(3) {
        let at = rng.below(b.len());
        match rng.below(5) {
            0 => {
                let n = 1 + rng.below(64);
                for x in b.iter_mut().skip(at).take(n) {
                    *x = rng.next() as u8;
                }
            }
            1 => b.truncate(at.max(1)),
            2 => {
                let n = rng.below(512).min(b.len() - at);
                let span = b[at..at + n].to_vec();
                let to = rng.below(b.len());
                b.splice(to..to, span);
            }
            3 => b[at] ^= 1 << rng.below(8),
            _ => {
                let huge = [u64::MAX, 1 << 62, u32::MAX as u64, 1 << 40][rng.below(4)];
                if at + 8 <= b.len() {
                    b[at..at + 8].copy_from_slice(&huge.to_le_bytes());
                }
            }
        }
        if b.is_empty() {
            b.push(0);
        }
    }
    b
}

/// `pliant ARGS` with its address space capped at 2 GiB: an unbounded allocation fails
/// (and shows as a crash) instead of taking the machine.
fn capped(prefix: &IpcPrefix, args: &[&str]) -> Output {
    let mut line = format!("ulimit -v 2097152; exec '{}'", pliant_bin().display());
    for a in args {
        line.push_str(&format!(" '{a}'"));
    }
    Command::new("bash")
        .args(["-c", &line])
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .output()
        .unwrap()
}

#[test]
fn mutated_recordings_are_refused_or_read_never_crash() {
    let cases: u64 = std::env::var("PLIANT_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40);
    let prefix = IpcPrefix::new();
    let dir = Dir(std::env::temp_dir().join(format!("pliant-recordings-fuzz-{}", prefix.0)));
    std::fs::create_dir_all(&dir.0).unwrap();
    let a = recorded(&prefix, &dir.0, 120);
    let bytes = std::fs::read(&a).unwrap();
    let t0 = std::time::Instant::now();
    let threads = 2u64;
    let tally = std::sync::Mutex::new([0u64; 3]);
    std::thread::scope(|s| {
        for t in 0..threads {
            let (bytes, a, dir, prefix, tally) = (&bytes, &a, &dir.0, &prefix, &tally);
            s.spawn(move || {
                let m = dir.join(format!("m{t}.mcap"));
                let m = m.to_str().unwrap();
                for case in (t..cases).step_by(threads as usize) {
                    let mut rng =
                        Rng(0x9e37_79b9_7f4a_7c15 ^ (case + 1).wrapping_mul(0x1234_5678_9abc_def1));
                    std::fs::write(m, mutate(&mut rng, bytes)).unwrap();
                    // Diff every case, replay every tenth (a replay runs the pipeline).
                    let mut runs = vec![capped(prefix, &["diff", a.to_str().unwrap(), m])];
                    if case % 10 == 0 {
                        runs.push(capped(prefix, &["replay", m]));
                    }
                    for out in runs {
                        let text = said(&out);
                        let code = out.status.code();
                        if !matches!(code, Some(0..=2)) {
                            // Kept to run again: target/fuzz-recordings/case-N.mcap.
                            let keep = pliant_tests::target_dir().join("fuzz-recordings");
                            std::fs::create_dir_all(&keep).unwrap();
                            std::fs::copy(m, keep.join(format!("case-{case}.mcap"))).unwrap();
                            std::fs::copy(a, keep.join("original.mcap")).unwrap();
                        }
                        assert!(
                            matches!(code, Some(0..=2)),
                            "case {case}: exit {:?} (a crash or abort): {text}",
                            out.status
                        );
                        if code == Some(2) {
                            assert!(
                                text.contains("error:") && text.contains(m),
                                "case {case}: {text}"
                            );
                        }
                        tally.lock().unwrap()[code.unwrap() as usize] += 1;
                    }
                }
            });
        }
    });
    let [same, differ, refused] = *tally.lock().unwrap();
    eprintln!(
        "{cases} mutated recordings in {:.1} s: exit 0 (same or replayed) {same}, exit 1 (differ) {differ}, exit 2 (damaged, said) {refused}; no crash",
        t0.elapsed().as_secs_f64()
    );
}
