//! The two directions of a bridge, each a thread of its own with its own iceoryx2 node:
//!
//! * **in** (zenoh → shared memory): frames of groups that run elsewhere are checked (size,
//!   magic, layout hash) and published under this machine's prefix as if the group ran here,
//!   then the groups that wait for them are woken; values sent into ports from elsewhere are
//!   handed to the group's injection service (the runner then checks them as for `pliant
//!   send`: declared `injectable`, the layout's hash, the port's type).
//! * **out** (shared memory → zenoh): frames of groups that run here are read as a consumer
//!   group would (woken by their producers, or every millisecond) and put on their key.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender};
use std::time::{Duration, Instant};

use pliant_runtime::frame::{FRAME_MAGIC, FrameHeader, FrameLayout};
use pliant_runtime::transport::{
    FramePublisher, FrameSubscriber, InjectSubscriber, Injector, IpcNode, StatusPublisher,
    StatusSubscriber, WakeListener, WakeNotifier,
};
use zenoh::Wait;

/// What arrived from the network, by what it is for.
pub enum Arrival {
    /// A frame of inbound group `k`.
    Frame(usize, Vec<u8>),
    /// An injection for inbound-injection group `k`.
    Inject(usize, Vec<u8>),
    /// Status text of inbound status `k` (`pliant top`).
    Status(usize, Vec<u8>),
}

/// What may wait in the inbound queue at most; more is dropped (a peer that floods the bridge
/// costs it bounded memory, and the loop reads only the newest frame anyway).
pub const INBOUND_QUEUE: usize = 4096;

/// The inbound queue: zenoh's callbacks put into it, the inbound thread takes from it.
pub fn queue() -> (SyncSender<Arrival>, Receiver<Arrival>) {
    std::sync::mpsc::sync_channel(INBOUND_QUEUE)
}

/// Subscribes `key` on `session`, sending what arrives to `tx` as `make(bytes)` (dropped
/// when the queue is full).
pub fn subscribe(
    session: &zenoh::Session,
    key: String,
    tx: SyncSender<Arrival>,
    make: impl Fn(Vec<u8>) -> Arrival + Send + Sync + 'static,
) -> Result<(), String> {
    session
        .declare_subscriber(&key)
        .callback(move |sample| {
            let _ = tx.try_send(make(sample.payload().to_bytes().into_owned()));
        })
        .background()
        .wait()
        .map_err(|e| format!("cannot subscribe to {key}: {e}"))
}

/// The inbound side's setup.
pub struct Inbound {
    /// Groups whose frames arrive, each published here under its layout.
    pub frames: Vec<FrameLayout>,
    /// Groups here that take values sent from elsewhere.
    pub injections: Vec<FrameLayout>,
    /// Groups (of this pipeline) to wake after a frame arrives.
    pub wake: Vec<String>,
    /// (pipeline, group) whose status text arrives, published here for `pliant top`.
    pub statuses: Vec<(String, String)>,
    /// Who sends the frames, for messages ("the robot", "remote group `planner`").
    pub from: String,
}

/// Runs the inbound direction until `stop`.
pub fn inbound(
    prefix: &str,
    setup: Inbound,
    rx: Receiver<Arrival>,
    stop: Arc<AtomicBool>,
) -> Result<(), String> {
    let node = IpcNode::new(prefix, &format!("pliant-bridge-in-{}", std::process::id()))
        .map_err(|e| e.to_string())?;
    // The ports of a bridge that was killed (its group's process died) are taken over.
    node.clean_up_dead_nodes();
    let mut publishers: Vec<FramePublisher> = setup
        .frames
        .iter()
        .map(|l| node.frame_publisher(l))
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    // Made at the first value for the group and kept: a group with a sender looks for values
    // every tick, so none is held before anyone sends.
    let mut injectors: Vec<Option<Injector>> = setup.injections.iter().map(|_| None).collect();
    let pipeline = setup
        .frames
        .first()
        .or(setup.injections.first())
        .map(|l| l.pipeline.clone())
        .unwrap_or_default();
    let wakes: Vec<WakeNotifier> = setup
        .wake
        .iter()
        .map(|g| node.wake_notifier(&pipeline, g))
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    let statuses: Vec<StatusPublisher> = setup
        .statuses
        .iter()
        .map(|(p, g)| node.status_publisher(p, g))
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    let mut last_seq = vec![0u64; setup.frames.len()];
    let mut refused = vec![None::<u64>; setup.frames.len()];
    let said = crate::say::Say::default();
    let mut words: Vec<u64> = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        for p in publishers.iter_mut() {
            p.announce_layout();
        }
        let arrival = match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(a) => a,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        match arrival {
            Arrival::Frame(k, bytes) => {
                let layout = &setup.frames[k];
                if let Err(why) = check_frame(layout, &bytes, &mut words) {
                    if refused[k] != Some(why.0) {
                        refused[k] = Some(why.0);
                        said.say(
                            "frame refused",
                            &format!(
                                "refused a frame of group `{}` from {}: {}",
                                layout.group, setup.from, why.1
                            ),
                        );
                    }
                    continue;
                }
                let seq = FrameHeader::of_words(&words).seq;
                // The same frame twice (two routes) is passed on once; a lower tick is a
                // restarted producer and passes.
                if seq == last_seq[k] {
                    continue;
                }
                last_seq[k] = seq;
                if let Ok(sample) = publishers[k].loan(&words) {
                    let _ = sample.send();
                }
                for w in &wakes {
                    w.notify();
                }
            }
            Arrival::Status(k, bytes) => {
                if let Ok(text) = core::str::from_utf8(&bytes) {
                    statuses[k].send(text);
                }
            }
            Arrival::Inject(k, bytes) => {
                let layout = &setup.injections[k];
                if injectors[k].is_none() {
                    injectors[k] = Some(node.injector(layout).map_err(|e| e.to_string())?);
                }
                let injector = injectors[k].as_ref().expect("made above");
                if let Err(e) = inject(layout, injector, &bytes) {
                    said.say(
                        "value refused",
                        &format!(
                            "refused a value for group `{}` from {}: {e}",
                            layout.group, setup.from
                        ),
                    );
                }
            }
        }
    }
    Ok(())
}

/// Words as they travel: little-endian bytes (frames, injections).
fn to_wire(words: &[u64]) -> Vec<u8> {
    words.iter().flat_map(|w| w.to_le_bytes()).collect()
}

/// The words of `bytes` (a multiple of 8 long) into `words`.
fn from_wire(bytes: &[u8], words: &mut Vec<u64>) {
    words.clear();
    words.extend(
        bytes
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes"))),
    );
}

/// Checks a frame's size, magic and layout hash, leaving its words in `words`. Err: a key
/// for saying it once, and why.
fn check_frame(
    layout: &FrameLayout,
    bytes: &[u8],
    words: &mut Vec<u64>,
) -> Result<(), (u64, String)> {
    if bytes.len() != layout.words * 8 {
        return Err((
            u64::MAX,
            format!(
                "{} bytes where its layout has {}",
                bytes.len(),
                layout.words * 8
            ),
        ));
    }
    from_wire(bytes, words);
    let h = FrameHeader::of_words(words);
    if h.magic != FRAME_MAGIC {
        return Err((u64::MAX - 1, "not a pliant frame".into()));
    }
    if h.layout_hash != layout.hash {
        return Err((
            h.layout_hash,
            format!(
                "its layout hash is {:016x}, this pipeline's group `{}` has layout {:016x} [{}] (another build or file on the other end)",
                h.layout_hash,
                layout.group,
                layout.hash,
                crate::hello::describe(layout)
            ),
        ));
    }
    Ok(())
}

/// Hands an injection (words: the [`pliant_runtime::transport::InjectHeader`], then the
/// message) to the group's injection service, if it names a port of the layout.
fn inject(layout: &FrameLayout, injector: &Injector, bytes: &[u8]) -> Result<(), String> {
    if bytes.len() < 32 || bytes.len() % 8 != 0 {
        return Err(format!("{} bytes is no injection", bytes.len()));
    }
    let mut words = Vec::new();
    from_wire(&bytes[..32], &mut words);
    let (hash, type_id, offset) = (words[0], words[1], words[2] as usize);
    if hash != layout.hash {
        return Err(format!(
            "it was made for layout {hash:016x}, the group's is {:016x}",
            layout.hash
        ));
    }
    let slot = layout
        .slots
        .iter()
        .find(|s| s.offset == offset && s.type_id == type_id)
        .ok_or_else(|| format!("no port at offset {offset} with that type"))?;
    injector.send(slot, &bytes[32..]).map_err(|e| e.to_string())
}

/// The outbound side's setup.
pub struct Outbound {
    /// Groups here whose frames go out.
    pub frames: Vec<FrameLayout>,
    /// Groups elsewhere whose injection services here are read and sent on (a tool's mirror).
    pub injections: Vec<FrameLayout>,
    /// The group whose wake-up word announces new frames (one of their consumers), if any.
    pub woken_as: Option<String>,
    /// (pipeline, group) whose status text goes out, read only while someone elsewhere
    /// listens (a group publishes its status only while it is read).
    pub statuses: Vec<(String, String)>,
}

/// Runs the outbound direction until `stop`.
pub fn outbound(
    prefix: &str,
    setup: Outbound,
    session: zenoh::Session,
    stop: Arc<AtomicBool>,
) -> Result<(), String> {
    let node = IpcNode::new(prefix, &format!("pliant-bridge-out-{}", std::process::id()))
        .map_err(|e| e.to_string())?;
    let publisher = |key: String| {
        session
            .declare_publisher(key.clone())
            .express(true)
            .wait()
            .map_err(|e| format!("cannot publish {key}: {e}"))
    };
    let frame_out = setup
        .frames
        .iter()
        .map(|l| publisher(crate::hello::frame_key(&l.pipeline, &l.group)))
        .collect::<Result<Vec<_>, _>>()?;
    let inject_out = setup
        .injections
        .iter()
        .map(|l| publisher(crate::hello::inject_key(&l.pipeline, &l.group)))
        .collect::<Result<Vec<_>, _>>()?;
    let mut subscribers: Vec<Option<FrameSubscriber>> = setup.frames.iter().map(|_| None).collect();
    let injections: Vec<InjectSubscriber> = setup
        .injections
        .iter()
        .map(|l| node.inject_subscriber(l))
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    let wake: Option<WakeListener> = match (&setup.woken_as, setup.frames.first()) {
        (Some(g), Some(l)) => Some(
            node.wake_listener(&l.pipeline, g)
                .map_err(|e| e.to_string())?,
        ),
        _ => None,
    };
    let status_out = setup
        .statuses
        .iter()
        .map(|(p, g)| publisher(crate::hello::status_key(p, g)))
        .collect::<Result<Vec<_>, _>>()?;
    let mut status_in: Vec<Option<StatusSubscriber>> =
        setup.statuses.iter().map(|_| None).collect();
    let mut last_open = Instant::now() - Duration::from_secs(1);
    while !stop.load(Ordering::Relaxed) {
        match &wake {
            Some(w) => {
                w.timed_wait(Duration::from_millis(1));
            }
            None => std::thread::sleep(Duration::from_millis(1)),
        }
        // A group that is not up yet (or restarts) is looked for every 100 ms.
        if last_open.elapsed() > Duration::from_millis(100) {
            last_open = Instant::now();
            for (k, l) in setup.frames.iter().enumerate() {
                if subscribers[k].is_none() {
                    subscribers[k] = node.frame_subscriber_buffered(l, 64).ok();
                }
            }
            for (k, (p, g)) in setup.statuses.iter().enumerate() {
                let wanted = status_out[k]
                    .matching_status()
                    .wait()
                    .is_ok_and(|m| m.matching());
                match (wanted, status_in[k].is_some()) {
                    (true, false) => status_in[k] = node.status_subscriber(p, g).ok(),
                    (false, true) => status_in[k] = None,
                    _ => {}
                }
            }
        }
        for (k, sub) in subscribers.iter().enumerate() {
            let Some(sub) = sub else { continue };
            while let Ok(Some(sample)) = sub.receive() {
                let _ = frame_out[k].put(to_wire(sample.payload())).wait();
            }
        }
        for (k, sub) in status_in.iter().enumerate() {
            let Some(sub) = sub else { continue };
            while let Ok(Some(sample)) = sub.receive() {
                let _ = status_out[k].put(sample.payload().to_vec()).wait();
            }
        }
        for (k, inj) in injections.iter().enumerate() {
            while let Ok(Some(sample)) = inj.subscriber.receive() {
                let _ = inject_out[k].put(to_wire(sample.payload())).wait();
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> FrameLayout {
        FrameLayout::new("thesis", "planner", Vec::new())
    }

    fn frame(layout: &FrameLayout) -> Vec<u64> {
        let mut words = vec![0u64; layout.words];
        words[0] = FRAME_MAGIC;
        words[1] = layout.hash;
        words[2] = 7;
        words
    }

    #[test]
    fn a_frame_passes_only_whole_with_its_magic_and_its_layouts_hash() {
        let l = layout();
        let mut words = Vec::new();
        let good = to_wire(&frame(&l));
        assert!(check_frame(&l, &good, &mut words).is_ok());
        assert_eq!(FrameHeader::of_words(&words).seq, 7);
        let e = check_frame(&l, &good[..good.len() - 3], &mut words).unwrap_err();
        assert!(e.1.contains("bytes where its layout has"), "{}", e.1);
        assert!(check_frame(&l, &[], &mut words).is_err());
        let mut w = frame(&l);
        w[0] = 0;
        let e = check_frame(&l, &to_wire(&w), &mut words).unwrap_err();
        assert_eq!(e.1, "not a pliant frame");
        let mut w = frame(&l);
        w[1] ^= 1;
        let e = check_frame(&l, &to_wire(&w), &mut words).unwrap_err();
        assert!(
            e.1.contains("its layout hash is") && e.1.contains("another build"),
            "{}",
            e.1
        );
    }

    #[test]
    fn words_survive_the_wire() {
        let words = [0, 1, u64::MAX, 0x0102_0304_0506_0708];
        let mut back = Vec::new();
        from_wire(&to_wire(&words), &mut back);
        assert_eq!(back, words);
    }
}
