//! Finding running pipelines: every group announces its layout (the [`frame`](super::frame)
//! module's layout service); a tool subscribes to all of them and picks the one it wants.

use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::{ServiceNode, TransportError};
use crate::frame::FrameLayout;

/// How long every running group must have been heard, over two listings, before a search
/// that wants none of them gives up (a group that is still starting is not missed).
const SETTLED: Duration = Duration::from_millis(450);

/// The layout services listened to, by name.
type LayoutReaders<S> = Vec<(String, Subscriber<S, [u8], ()>)>;

impl<S: Service + 'static> ServiceNode<S> {
    /// Finds the layout of the group that owns port `qualified` (`stage.port`), waiting up to
    /// `timeout` for a running pipeline to announce it.
    pub fn find_port(
        &self,
        qualified: &str,
        timeout: Duration,
    ) -> Result<FrameLayout, TransportError> {
        self.find_layout_among_running(|l| l.find(qualified).is_some(), timeout)
            .map_err(|seen| {
                if seen.is_empty() {
                    return self.nothing_running();
                }
                TransportError::NoSuchPort {
                    port: qualified.to_string(),
                    ports: seen
                        .iter()
                        .flat_map(|l| l.slots.iter().map(|s| s.qualified()))
                        .collect(),
                }
            })
    }

    /// The first announced layout for which `wanted` holds, waiting up to `timeout`.
    /// `Err(seen)`: every layout that was announced (empty: no pipeline runs; see
    /// [`ServiceNode::nothing_running`]).
    pub fn find_layout(
        &self,
        wanted: impl Fn(&FrameLayout) -> bool,
        timeout: Duration,
    ) -> Result<FrameLayout, Vec<FrameLayout>> {
        self.search_layouts(wanted, timeout, false)
    }

    /// [`ServiceNode::find_layout`] that gives up as soon as every running group has
    /// announced its layout and none is wanted (a wrong `--port` fails at once, not at the
    /// deadline); with nothing running it waits up to `timeout` for a pipeline to start. For a
    /// `wanted` that depends on one layout only.
    pub fn find_layout_among_running(
        &self,
        wanted: impl Fn(&FrameLayout) -> bool,
        timeout: Duration,
    ) -> Result<FrameLayout, Vec<FrameLayout>> {
        self.search_layouts(wanted, timeout, true)
    }

    /// Subscribes to the layout services not yet in `subscribers`.
    fn subscribe_to_new_layouts(&self, subscribers: &mut LayoutReaders<S>) {
        let layouts = self
            .service_names()
            .into_iter()
            .filter(|n| n.starts_with("pliant/") && n.ends_with("/layout"));
        for n in layouts {
            if subscribers.iter().any(|(m, _)| *m == n) {
                continue;
            }
            let Ok(name) = ServiceName::new(&n) else {
                continue;
            };
            let Ok(service) = self
                .node
                .service_builder(&name)
                .publish_subscribe::<[u8]>()
                .open()
            else {
                continue;
            };
            if let Ok(sub) = service.subscriber_builder().create() {
                subscribers.push((n, sub));
            }
        }
    }

    fn search_layouts(
        &self,
        wanted: impl Fn(&FrameLayout) -> bool,
        timeout: Duration,
        settle: bool,
    ) -> Result<FrameLayout, Vec<FrameLayout>> {
        let deadline = Instant::now() + timeout;
        let mut seen: Vec<FrameLayout> = Vec::new();
        // Subscribe to every layout service at once, then listen to all of them together.
        let mut subscribers: LayoutReaders<S> = Vec::new();
        let mut last_list: Option<Instant> = None;
        let mut complete_since: Option<Instant> = None;
        loop {
            if last_list.is_none_or(|t| t.elapsed() > Duration::from_millis(200)) {
                last_list = Some(Instant::now());
                self.subscribe_to_new_layouts(&mut subscribers);
            }
            for (_, sub) in &subscribers {
                while let Ok(Some(sample)) = sub.receive() {
                    let Ok(text) = core::str::from_utf8(sample.payload()) else {
                        continue;
                    };
                    let Ok(layout) = ron::from_str::<FrameLayout>(text) else {
                        continue;
                    };
                    if wanted(&layout) {
                        return Ok(layout);
                    }
                    seen.retain(|l| (&l.pipeline, &l.group) != (&layout.pipeline, &layout.group));
                    seen.push(layout);
                }
            }
            if Instant::now() >= deadline {
                return Err(seen);
            }
            // Every running group has announced its layout and none is wanted: waiting longer
            // would only repeat that (a wrong `--port` fails now, not at the deadline).
            if settle
                && !subscribers.is_empty()
                && seen.len() >= subscribers.len()
                && every_group_heard(&seen)
            {
                let since = *complete_since.get_or_insert_with(Instant::now);
                if since.elapsed() > SETTLED {
                    return Err(seen);
                }
            } else {
                complete_since = None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// Whether every group of every pipeline seen has announced its layout.
fn every_group_heard(seen: &[FrameLayout]) -> bool {
    seen.iter().all(|l| {
        l.pipeline_groups.iter().all(|g| {
            seen.iter()
                .any(|o| o.pipeline == l.pipeline && o.group == *g)
        })
    })
}
