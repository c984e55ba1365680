//! Each service against itself within one process (`local::Service`): what a user of the
//! transport relies on — frames arrive whole, a second pipeline or another layout is refused
//! by name, tools never create a pipeline's services, a full service says "busy", and every
//! failure keeps iceoryx2's error as its source.

use std::error::Error as _;
use std::time::Duration;

use iceoryx2::prelude::*;

use super::*;
use crate::frame::{FrameLayout, PortSlot};

type LocalNode = ServiceNode<local::Service>;

fn node(prefix: &str) -> LocalNode {
    LocalNode::new(prefix, "transport-test").unwrap()
}

/// A layout with one slot of named values per name in `stages`.
fn layout(pipeline: &str, stages: &[&str]) -> FrameLayout {
    let slots = stages
        .iter()
        .map(|s| PortSlot::values(s, &["gain".to_string()]))
        .collect();
    FrameLayout::new(pipeline, "g0", slots)
}

#[test]
fn a_frame_arrives_as_it_was_sent() {
    let n = node("tt_frame_");
    let l = layout("arm", &["a", "b"]);
    let mut publisher = n.frame_publisher(&l).unwrap();
    let subscriber = n.frame_subscriber(&l).unwrap();
    assert_eq!(publisher.subscribers(), 1);
    let words: Vec<u64> = (0..l.words as u64).map(|w| w * 3 + 1).collect();
    publisher.loan(&words).unwrap().send().unwrap();
    let sample = subscriber.receive().unwrap().expect("a frame");
    assert_eq!(sample.payload(), &words[..]);
    assert_eq!(publisher.loans(), 1);
}

#[test]
fn a_second_publisher_of_a_group_is_told_the_pipeline_runs() {
    let n = node("tt_twice_");
    let l = layout("arm", &["a"]);
    let _first = n.frame_publisher(&l).unwrap();
    let err = n.frame_publisher(&l).err().expect("refused");
    assert!(
        matches!(err, TransportError::AlreadyRunning { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("PLIANT_IPC_PREFIX"), "{err}");
}

#[test]
fn another_layout_of_the_same_group_is_refused_by_publisher_and_subscriber() {
    let n = node("tt_layout_");
    let old = layout("arm", &["a"]);
    let new = layout("arm", &["a", "b"]);
    assert_ne!(old.hash, new.hash);
    let _p = n.frame_publisher(&old).unwrap();
    let err = n.frame_publisher(&new).err().expect("refused");
    assert!(matches!(err, TransportError::OtherLayout { .. }), "{err}");
    let err = n.frame_subscriber(&new).err().expect("refused");
    assert!(matches!(err, TransportError::OpenService { .. }), "{err}");
    assert!(err.source().is_some(), "iceoryx2's error is kept");
}

#[test]
fn a_port_is_found_by_name_and_a_wrong_one_lists_the_ports() {
    let n = node("tt_find_");
    let short = Duration::from_millis(50);
    let err = n.find_port("a.values", short).err().expect("nothing runs");
    assert!(matches!(err, TransportError::NotRunning { .. }), "{err}");

    // A group announces its layout every 100 ms, from its own thread and node.
    let l = layout("arm", &["a"]);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let group = {
        let (l, stop) = (l.clone(), stop.clone());
        std::thread::spawn(move || {
            let n = node("tt_find_");
            let mut publisher = n.frame_publisher(&l).unwrap();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                publisher.announce_layout();
                std::thread::sleep(Duration::from_millis(10));
            }
        })
    };
    let found = n.find_port("a.values", Duration::from_secs(5)).unwrap();
    assert_eq!(found.hash, l.hash);
    let err = n
        .find_port("b.values", Duration::from_secs(5))
        .err()
        .expect("no such port");
    match err {
        TransportError::NoSuchPort { port, ports } => {
            assert_eq!(port, "b.values");
            assert_eq!(ports, vec!["a.values".to_string()]);
        }
        e => panic!("{e}"),
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    group.join().unwrap();
}

#[test]
fn an_injection_carries_its_header_and_a_wrong_size_is_refused() {
    let n = node("tt_inject_");
    let l = layout("arm", &["a"]);
    let subscriber = n.inject_subscriber(&l).unwrap();
    assert!(!subscriber.has_senders());
    let injector = n.injector(&l).unwrap();
    assert!(subscriber.has_senders());
    let slot = &l.slots[0];
    let err = injector.send(slot, &[0; 8]).err().expect("too short");
    assert!(
        matches!(err, TransportError::DoesNotFit { size: 8, .. }),
        "{err}"
    );
    let message: Vec<u8> = (0..slot.size as u8).collect();
    injector.send(slot, &message).unwrap();
    let sample = subscriber
        .subscriber
        .receive()
        .unwrap()
        .expect("an injection");
    let words = sample.payload();
    assert_eq!(
        words[..4],
        [l.hash, slot.type_id, slot.offset as u64, slot.size as u64]
    );
    assert_eq!(crate::frame::words_as_bytes(&words[4..]), &message[..]);
}

#[test]
fn a_ninth_sender_is_told_the_pipeline_is_busy() {
    let n = node("tt_busy_");
    let l = layout("arm", &["a"]);
    let _s = n.inject_subscriber(&l).unwrap();
    let senders: Vec<_> = (0..8).map(|_| n.injector(&l).unwrap()).collect();
    let err = n.injector(&l).err().expect("busy");
    assert!(matches!(err, TransportError::Busy { .. }), "{err}");
    drop(senders);
    assert!(n.injector(&l).is_ok(), "room again once the others left");
}

#[test]
fn a_second_reader_of_injections_is_refused_with_iceoryx2s_reason() {
    let n = node("tt_reader_");
    let l = layout("arm", &["a"]);
    let _s = n.inject_subscriber(&l).unwrap();
    let err = n.inject_subscriber(&l).err().expect("one reader only");
    assert!(
        matches!(
            err,
            TransportError::Port {
                error: PortFailure::Subscriber(_),
                ..
            }
        ),
        "{err}"
    );
    assert!(
        err.to_string()
            .starts_with("cannot create a subscriber on `pliant/arm/g0/inject`")
    );
    assert!(err.source().is_some());
}

#[test]
fn a_tool_never_creates_a_pipelines_control_services() {
    let n = node("tt_control_");
    let err = n.swap_client("arm").err().expect("no pipeline");
    assert!(matches!(err, TransportError::OpenService { .. }), "{err}");
    assert!(
        n.pipelines_taking_swaps().is_empty(),
        "the tool created nothing"
    );

    let (requests_in, replies_out) = n.swap_server("arm").unwrap();
    let (requests_out, replies_in) = n.swap_client("arm").unwrap();
    assert_eq!(n.pipelines_taking_swaps(), vec!["arm".to_string()]);
    requests_out.send("(stage: \"detour\")").unwrap();
    assert_eq!(
        requests_in.receive().as_deref(),
        Some("(stage: \"detour\")")
    );
    replies_out.send("Done").unwrap();
    assert_eq!(replies_in.receive().as_deref(), Some("Done"));
    assert_eq!(replies_in.receive(), None);
    let too_long = "x".repeat(MAX_CONTROL_MESSAGE + 1);
    let err = requests_out.send(&too_long).err().expect("too long");
    assert!(matches!(err, TransportError::DoesNotFit { .. }), "{err}");
}

#[test]
fn a_slow_reader_of_a_status_gets_the_latest() {
    let n = node("tt_status_");
    let publisher = n.status_publisher("arm", "g0").unwrap();
    let reader = n.status_subscriber("arm", "g0").unwrap();
    publisher.send("first");
    publisher.send("second");
    let sample = reader.receive().unwrap().expect("the latest status");
    assert_eq!(sample.payload(), b"second");
    drop(sample);
    assert!(
        reader.receive().unwrap().is_none(),
        "the older one was dropped"
    );
    assert_eq!(publisher.subscribers(), 1);
    assert_eq!(
        n.status_services(),
        vec![("arm".to_string(), "g0".to_string())]
    );
}

#[test]
fn the_group_reads_the_recorders_latest_acknowledgement() {
    let n = node("tt_recorded_");
    let publisher = n.recorded_publisher("arm", "g0").unwrap();
    let subscriber = n.recorded_subscriber("arm", "g0").unwrap();
    publisher.send_copy(41).unwrap();
    publisher.send_copy(42).unwrap();
    assert_eq!(*subscriber.receive().unwrap().expect("kept").payload(), 42);
    let err = n
        .recorded_publisher("arm", "g0")
        .err()
        .expect("one recorder");
    assert!(matches!(err, TransportError::Busy { .. }), "{err}");
}

#[test]
fn a_name_iceoryx2_refuses_is_named() {
    let n = node("tt_names_");
    let err = n
        .status_publisher("arm", "bad name\0")
        .err()
        .expect("refused");
    assert!(matches!(err, TransportError::InvalidName { .. }), "{err}");
    let err = LocalNode::new("bad/prefix", "x").err().expect("refused");
    assert!(matches!(err, TransportError::InvalidPrefix { .. }), "{err}");
}
