//! Wake-ups between group processes: one futex word in shared memory per consumer group.
//!
//! A group that waits for its producers' frames blocks on its [`WakeListener`]; every producer
//! bumps the word's count after sending a frame and, when somebody sleeps on it, wakes them
//! with one `FUTEX_WAKE` ([`WakeNotifier::notify`]). The frames themselves travel through
//! iceoryx2; a wake-up carries nothing and only makes the listener look again, so a spurious or
//! foreign wake-up costs a look, never a wrong frame.
//!
//! Why not iceoryx2's event service: its default event is a datagram on a Unix socket (the
//! notifier's `sendto` preempts the producer inside the kernel; the listener's timed wait makes
//! six syscalls), and its semaphore event waits with a timeout by polling (iceoryx2 0.10's
//! `UnnamedSemaphore::timed_wait` on the monotonic clock spins and sleeps in steps). Both
//! measured against this in bench/results/thesis-profile.md §3.
//!
//! The word lives in a 64-byte file in /dev/shm under the pipeline's iceoryx2 prefix, so the
//! prefix's owner checks and its clean-up at the end of a run cover it. It is created
//! owner-only, opened without following links, and refused when another user owns it.

use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

/// The shared words: the count of notifications and the number of sleeping listeners.
#[repr(C, align(64))]
struct Words {
    count: AtomicU32,
    sleepers: AtomicU32,
}

/// One mapping of a group's wake word.
struct Mapped {
    words: *const Words,
}

// SAFETY: the mapping is shared memory accessed only through atomics.
unsafe impl Send for Mapped {}
// SAFETY: as above.
unsafe impl Sync for Mapped {}

impl Drop for Mapped {
    fn drop(&mut self) {
        // SAFETY: the mapping of `open`, of this size, unmapped once.
        unsafe { libc::munmap(self.words as *mut libc::c_void, size_of::<Words>()) };
    }
}

impl Mapped {
    fn words(&self) -> &Words {
        // SAFETY: mapped for the life of `self`, aligned (page), zero-initialised by ftruncate.
        unsafe { &*self.words }
    }
}

/// What follows the prefix in the name of every wake word's file.
pub const FILE_MARK: &str = "pliant_wake_";

/// The file of group `group`'s wake word under `prefix` (names outside `[A-Za-z0-9_-]` are
/// replaced, and a hash of the exact names keeps two such pairs apart).
pub fn path(prefix: &str, pipeline: &str, group: &str) -> std::path::PathBuf {
    let clean = |s: &str| -> String {
        s.chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect()
    };
    // FNV-1a of the exact pair.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in pipeline.bytes().chain([0]).chain(group.bytes()) {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    std::path::Path::new("/dev/shm").join(format!(
        "{prefix}{FILE_MARK}{}_{}_{h:016x}",
        clean(pipeline),
        clean(group)
    ))
}

fn open(prefix: &str, pipeline: &str, group: &str) -> std::io::Result<Mapped> {
    let path = path(prefix, pipeline, group);
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(&path)?;
    let meta = file.metadata()?;
    // SAFETY: geteuid has no preconditions.
    if meta.uid() != unsafe { libc::geteuid() } {
        return Err(std::io::Error::new(
            std::io::ErrorKind::PermissionDenied,
            format!(
                "{} belongs to user {}, not to this one: another user's file under this prefix; remove it or choose another PLIANT_IPC_PREFIX",
                path.display(),
                meta.uid()
            ),
        ));
    }
    let len = size_of::<Words>() as u64;
    if meta.len() < len {
        // Both sides may get here; extending to the same length twice is harmless.
        file.set_len(len)?;
    }
    use std::os::fd::AsRawFd;
    // SAFETY: a shared mapping of a file of at least `len` bytes; checked for failure below.
    let p = unsafe {
        libc::mmap(
            core::ptr::null_mut(),
            len as usize,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_SHARED,
            file.as_raw_fd(),
            0,
        )
    };
    if p == libc::MAP_FAILED {
        return Err(std::io::Error::last_os_error());
    }
    Ok(Mapped {
        words: p as *const Words,
    })
}

/// What a group blocks on until its inputs have arrived.
pub struct WakeListener {
    mapped: Mapped,
    /// The count at the last wait: a notification since then ends the next wait at once.
    seen: core::cell::Cell<u32>,
}

impl WakeListener {
    /// Opens (or creates) group `group`'s wake word under `prefix`.
    pub fn open(prefix: &str, pipeline: &str, group: &str) -> std::io::Result<WakeListener> {
        let mapped = open(prefix, pipeline, group)?;
        let seen = mapped.words().count.load(Ordering::SeqCst);
        Ok(WakeListener {
            mapped,
            seen: core::cell::Cell::new(seen),
        })
    }

    /// Returns when a producer has notified since the last wait (at once if one already did),
    /// or after `timeout`; `true` when notified. A signal may end it early (`false`).
    pub fn timed_wait(&self, timeout: Duration) -> bool {
        let w = self.mapped.words();
        let seen = self.seen.get();
        let now = w.count.load(Ordering::SeqCst);
        if now != seen {
            self.seen.set(now);
            return true;
        }
        // Say we sleep, then look again: a producer either sees us sleeping and wakes us, or
        // bumped the count before we looked (both SeqCst: one of the two always holds).
        w.sleepers.fetch_add(1, Ordering::SeqCst);
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        if w.count.load(Ordering::SeqCst) == seen {
            // SAFETY: a futex wait on a mapped, aligned word with a relative timeout; it
            // returns at once when the word no longer holds `seen`.
            unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    w.count.as_ptr(),
                    libc::FUTEX_WAIT,
                    seen,
                    &ts as *const libc::timespec,
                )
            };
        }
        w.sleepers.fetch_sub(1, Ordering::SeqCst);
        let now = w.count.load(Ordering::SeqCst);
        self.seen.set(now);
        now != seen
    }
}

/// What a producer wakes a consumer group with.
pub struct WakeNotifier {
    mapped: Mapped,
}

impl WakeNotifier {
    /// Opens (or creates) group `group`'s wake word under `prefix`.
    pub fn open(prefix: &str, pipeline: &str, group: &str) -> std::io::Result<WakeNotifier> {
        Ok(WakeNotifier {
            mapped: open(prefix, pipeline, group)?,
        })
    }

    /// Wakes the group: one atomic add, and one syscall only when it sleeps.
    pub fn notify(&self) {
        let w = self.mapped.words();
        w.count.fetch_add(1, Ordering::SeqCst);
        if w.sleepers.load(Ordering::SeqCst) != 0 {
            // SAFETY: a futex wake on a mapped, aligned word.
            unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    w.count.as_ptr(),
                    libc::FUTEX_WAKE,
                    i32::MAX,
                )
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    fn prefix(name: &str) -> String {
        format!("pliant_test_wake_{}_{name}_", std::process::id())
    }

    #[test]
    fn a_notification_wakes_a_sleeping_listener_and_one_sent_before_the_wait_is_not_lost() {
        let p = prefix("wakes");
        let listener = WakeListener::open(&p, "pipe", "consumer").unwrap();
        let notifier = WakeNotifier::open(&p, "pipe", "consumer").unwrap();
        // Sent before the wait: the wait ends at once.
        notifier.notify();
        assert!(listener.timed_wait(Duration::from_secs(10)));
        // Sent while it sleeps (from another thread): it wakes long before its timeout.
        let t0 = Instant::now();
        std::thread::scope(|s| {
            s.spawn(|| {
                std::thread::sleep(Duration::from_millis(50));
                notifier.notify();
            });
            assert!(listener.timed_wait(Duration::from_secs(10)));
        });
        assert!(t0.elapsed() < Duration::from_secs(5));
        // Nothing sent: the timeout ends it, not notified.
        assert!(!listener.timed_wait(Duration::from_millis(20)));
        let _ = std::fs::remove_file(path(&p, "pipe", "consumer"));
    }

    #[test]
    fn the_word_is_an_owner_only_file_under_the_prefix_and_names_do_not_collide() {
        use std::os::unix::fs::PermissionsExt;
        let p = prefix("file");
        let _l = WakeListener::open(&p, "pipe", "g").unwrap();
        let file = path(&p, "pipe", "g");
        assert!(file.file_name().unwrap().to_string_lossy().starts_with(&p));
        let mode = std::fs::metadata(&file).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        assert_ne!(path(&p, "a_b", "c"), path(&p, "a", "b_c"));
        assert_ne!(path(&p, "a/b", "c"), path(&p, "a_b", "c"));
        let _ = std::fs::remove_file(file);
    }
}

#[cfg(test)]
mod refusals {
    use super::*;
    use std::os::unix::ffi::OsStrExt;

    /// Another user's file, or a link, where a group's wake-up word belongs is refused with a
    /// reason, never opened (a wake-up carries no data, but a foreign word could keep a group
    /// from ever sleeping).
    #[test]
    fn another_users_file_or_a_link_in_the_words_place_is_refused() {
        let p = format!("pliant_test_wake_{}_refusals_", std::process::id());
        let link = path(&p, "pipe", "linked");
        std::os::unix::fs::symlink("/dev/null", &link).unwrap();
        assert!(WakeListener::open(&p, "pipe", "linked").is_err());
        let _ = std::fs::remove_file(&link);
        let foreign = path(&p, "pipe", "foreign");
        drop(WakeNotifier::open(&p, "pipe", "foreign").unwrap());
        let c = std::ffi::CString::new(foreign.as_os_str().as_bytes()).unwrap();
        // SAFETY: chown of a file this test made; fails without the privilege.
        if unsafe { libc::chown(c.as_ptr(), 54321, 54321) } != 0 {
            eprintln!("skipped: giving a file to another user needs root");
        } else {
            let e = WakeNotifier::open(&p, "pipe", "foreign")
                .err()
                .expect("refused");
            assert!(e.to_string().contains("belongs to user 54321"), "{e}");
        }
        let _ = std::fs::remove_file(&foreign);
    }
}

#[cfg(test)]
mod ping_pong {
    use super::*;

    /// A ping-pong between two threads over two words, each wait with a long timeout: a lost
    /// wake-up would show as a wait that timed out.
    #[test]
    fn no_wake_up_is_lost_in_twenty_thousand_round_trips() {
        let p = format!("pliant_test_wake_{}_pingpong_", std::process::id());
        let (ping_l, ping_n) = (
            WakeListener::open(&p, "pipe", "ping").unwrap(),
            WakeNotifier::open(&p, "pipe", "ping").unwrap(),
        );
        let (pong_l, pong_n) = (
            WakeListener::open(&p, "pipe", "pong").unwrap(),
            WakeNotifier::open(&p, "pipe", "pong").unwrap(),
        );
        let turn = AtomicU32::new(0);
        let n = 20_000;
        let mut lost = 0;
        let (turn_r, pong_r) = (&turn, &pong_n);
        std::thread::scope(|s| {
            s.spawn(move || {
                let (turn, pong_n) = (turn_r, pong_r);
                for i in 0..n {
                    while turn.load(Ordering::SeqCst) != 2 * i + 1 {
                        ping_l.timed_wait(Duration::from_secs(2));
                    }
                    turn.store(2 * i + 2, Ordering::SeqCst);
                    pong_n.notify();
                }
            });
            for i in 0..n {
                turn.store(2 * i + 1, Ordering::SeqCst);
                ping_n.notify();
                while turn.load(Ordering::SeqCst) != 2 * i + 2 {
                    // (A futex may return early without a notification: only a wait that ran
                    // to its timeout is a lost wake-up.)
                    let t0 = std::time::Instant::now();
                    pong_l.timed_wait(Duration::from_secs(2));
                    if t0.elapsed() >= Duration::from_secs(1) {
                        lost += 1;
                    }
                }
            }
        });
        assert_eq!(lost, 0);
        for g in ["ping", "pong"] {
            let _ = std::fs::remove_file(path(&p, "pipe", g));
        }
    }
}
