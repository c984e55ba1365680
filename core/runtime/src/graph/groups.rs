//! What each process group does at run time, decided from the plan alone (no shared memory,
//! no OS calls): how it waits, where it runs, at what period, which groups' frames it reads
//! and of which kind each link is, whom it wakes, and where every input of every stage is
//! read. The runner only opens what this says ([`crate::scheduler::Runner::for_group`]).

use crate::config::{Clock, WaitStrategy};
use crate::graph::Plan;

/// Where an input's message lives in a tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputSource {
    /// This group's frame of this tick, at a byte offset.
    Frame(usize),
    /// This group's frame of the previous tick (a feedback edge), at a byte offset.
    Previous(usize),
    /// The frame received on link `link` ([`GroupRun::links`]), at a byte offset; `feedback`
    /// when the edge reads the previous tick.
    Link {
        /// Index into [`GroupRun::links`].
        link: usize,
        /// Byte offset in the producer's frame.
        offset: usize,
        /// Reads the producer's previous tick.
        feedback: bool,
    },
}

/// Why a group reads another group's frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkKind {
    /// It waits for the producer's frame of the same tick (a this-tick edge, or the clock
    /// group for a group that reads nothing of this tick). Its lateness counts as a deadline
    /// miss.
    ThisTick,
    /// It reads the producer's previous tick (feedback edges only): under the simulated clock
    /// it waits for that frame; in real time it takes what is there.
    Feedback,
    /// Under the simulated clock only: the other group consumes this one's frames, and this
    /// group waits until it has finished the previous tick, so no process runs ahead.
    Lockstep,
    /// The producer runs on another machine (its frames come over the bridge): never waited
    /// for; a tick reads its newest frame, which ages (stale outputs) when the link is slow or
    /// down. A frame older than the group's `deadline_s` counts as a deadline miss.
    Remote,
}

/// One link of a group to another group.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LinkPlan {
    /// The other group (index into [`Plan::groups`]).
    pub group: usize,
    /// Why it is read.
    pub kind: LinkKind,
}

/// Where one stage's ports are, in execution order of the group.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StageBinding {
    /// Per plugin input, where it is read.
    pub inputs: Vec<InputSource>,
    /// Per plugin output, (byte offset, size) in this group's frame.
    pub outputs: Vec<(usize, usize)>,
    /// Its named values: (byte offset of the slot, number of values), if it has any.
    pub values: Option<(usize, usize)>,
}

/// Everything a group's runner needs to know, resolved from the plan.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupRun {
    /// How it waits: for the next period (the clock group) or for its inputs (the others).
    pub wait: WaitStrategy,
    /// Where its thread runs ([`Plan::group_pinning`]; resolved where it is pinned).
    pub pinning: super::Pinning,
    /// Nominal period [ns].
    pub period_ns: u64,
    /// How long it waits for a this-tick frame before ticking on with stale inputs [ns]: the
    /// pipeline's `deadline_periods`, or a remote group's own `deadline_s`.
    pub link_deadline_ns: u64,
    /// Whether the clock is simulated (lockstep, deterministic).
    pub simulated: bool,
    /// The groups whose frames it reads, each once.
    pub links: Vec<LinkPlan>,
    /// The groups it wakes after each tick (those that wait for its frames and block;
    /// spinning groups poll and need no wake-up).
    pub wakes: Vec<usize>,
    /// How many other groups subscribe to its frames (its startup handshake waits for them).
    pub subscribers_expected: usize,
    /// Per stage of the group, where its ports are.
    pub stages: Vec<StageBinding>,
    /// Per slot of its frame layout, the stage (index in the group) that produces it:
    /// injected values land right after that stage steps.
    pub slot_owner: Vec<usize>,
}

impl GroupRun {
    /// Whether it runs on its own clock (waits for no group's frame of the same tick).
    pub fn clock_driven(&self) -> bool {
        !self.links.iter().any(|l| l.kind == LinkKind::ThisTick)
    }
}

impl Plan {
    /// Nominal tick period [ns].
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.file.config.rate_hz).round() as u64
    }

    /// Whether the clock is simulated.
    pub fn simulated(&self) -> bool {
        self.file.config.clock == Clock::Simulated
    }

    /// Ticks a run lasts: `max_ticks` if given, else the file's `duration_s` (a simulated
    /// run without one stops after 60 s of pipeline time); `None`: until stopped.
    pub fn planned_ticks(&self, max_ticks: Option<u64>) -> Option<u64> {
        let cfg = &self.file.config;
        max_ticks.or_else(|| {
            let d = cfg
                .duration_s
                .or(if self.simulated() { Some(60.0) } else { None })?;
            Some((d * cfg.rate_hz).round().max(1.0) as u64)
        })
    }

    /// How group `group` waits: its own `wait`, else `base` (default: the pipeline's).
    pub fn group_wait(&self, group: usize, base: Option<WaitStrategy>) -> WaitStrategy {
        let cfg = &self.file.config;
        let base = base.unwrap_or(cfg.wait);
        cfg.declared_group(&self.groups[group].name)
            .and_then(|g| g.wait)
            .unwrap_or(base)
    }

    /// Whether group `group`'s process serves live swaps (a swap server beside its tick):
    /// `main` always (a swap request is answered, if only with a refusal), every group under
    /// `--watch` (`watch`), and a group holding a stage marked `swappable`.
    pub fn serves_swaps(&self, group: usize, watch: bool) -> bool {
        let cfg = &self.file.config;
        group == 0
            || watch
            || self.groups[group]
                .stages
                .iter()
                .any(|&k| cfg.stages[self.stages[k].file_index].swappable)
    }

    /// What group `group` does at run time.
    pub fn group_run(&self, group: usize) -> GroupRun {
        let gp = &self.groups[group];
        let simulated = self.simulated();
        let mut links = LinkSet {
            local: gp.remote.is_none(),
            links: Vec::new(),
        };
        for &u in &gp.upstream {
            links.link(self, u, LinkKind::ThisTick);
        }
        if simulated {
            for &c in &gp.consumers {
                links.link(self, c, LinkKind::Lockstep);
            }
        }
        let mut slot_owner = vec![usize::MAX; gp.layout.slots.len()];
        let mut stages = Vec::new();
        for (k, &si) in gp.stages.iter().enumerate() {
            for &slot in &self.stages[si].outputs {
                slot_owner[slot] = k;
            }
            stages.push(self.stage_binding(group, si, &mut links));
        }
        let links = links.links;
        // It wakes every group that waits for its frames: its consumers, and under the
        // simulated clock also its producers (they wait for it to finish a tick).
        let mut waiting: Vec<usize> = gp.consumers.clone();
        if simulated {
            for l in &links {
                if !waiting.contains(&l.group) {
                    waiting.push(l.group);
                }
            }
        }
        let wakes = waiting
            .iter()
            .copied()
            .filter(|&g| self.group_wait(g, None) != WaitStrategy::Spin)
            .collect();
        // Every consumer across the bridge is one subscriber: the bridge process on this
        // side (for a remote group, all its consumers are across).
        let across = |g: &usize| gp.remote.is_some() || self.groups[*g].remote.is_some();
        let subscribers_expected =
            waiting.iter().filter(|g| !across(g)).count() + waiting.iter().any(across) as usize;
        let wait = self.group_wait(group, None);
        let link_deadline_ns = match gp.remote {
            Some(r) => (r.deadline_s() * 1e9) as u64,
            None => self.period_ns() * u64::from(self.file.config.deadline_periods.max(1)),
        };
        GroupRun {
            wait,
            pinning: self.group_pinning(group, wait),
            period_ns: self.period_ns(),
            link_deadline_ns,
            simulated,
            links,
            wakes,
            subscribers_expected,
            stages,
            slot_owner,
        }
    }

    /// Where stage `si` of group `group` reads each input (this frame, the previous one, or a
    /// link to another group, added to `links`) and writes its outputs and named values.
    fn stage_binding(&self, group: usize, si: usize, links: &mut LinkSet) -> StageBinding {
        let gp = &self.groups[group];
        let s = &self.stages[si];
        let inputs = s
            .inputs
            .iter()
            .map(|w| {
                let offset = self.groups[w.group].layout.slots[w.slot].offset;
                match (w.group == group, w.feedback) {
                    (true, false) => InputSource::Frame(offset),
                    (true, true) => InputSource::Previous(offset),
                    (false, feedback) => {
                        let kind = if feedback {
                            LinkKind::Feedback
                        } else {
                            LinkKind::ThisTick
                        };
                        InputSource::Link {
                            link: links.link(self, w.group, kind),
                            offset,
                            feedback,
                        }
                    }
                }
            })
            .collect();
        let outputs = s
            .outputs
            .iter()
            .map(|&k| (gp.layout.slots[k].offset, gp.layout.slots[k].size))
            .collect();
        let values = s.values.map(|k| {
            (
                gp.layout.slots[k].offset,
                gp.layout.slots[k].value_names.len(),
            )
        });
        StageBinding {
            inputs,
            outputs,
            values,
        }
    }
}

/// The links of one group as they are found: one per other group.
struct LinkSet {
    /// The group runs on this machine (it never waits for a remote one).
    local: bool,
    links: Vec<LinkPlan>,
}

impl LinkSet {
    /// The link to group `g` for a reason of `kind`: the strongest reason wins (remote > this
    /// tick > feedback > lockstep). Returns its index.
    fn link(&mut self, plan: &Plan, g: usize, kind: LinkKind) -> usize {
        let kind = if self.local && plan.groups[g].remote.is_some() {
            LinkKind::Remote
        } else {
            kind
        };
        let rank = |k: LinkKind| match k {
            LinkKind::Remote => 3,
            LinkKind::ThisTick => 2,
            LinkKind::Feedback => 1,
            LinkKind::Lockstep => 0,
        };
        if let Some(k) = self.links.iter().position(|l| l.group == g) {
            if rank(kind) > rank(self.links[k].kind) {
                self.links[k].kind = kind;
            }
            return k;
        }
        self.links.push(LinkPlan { group: g, kind });
        self.links.len() - 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{plan_of, stage};

    /// sensor → filter in group `a`, controller in group `b` reading the filter this tick and
    /// the drive's state as feedback, drive in `main`.
    fn three_groups(clock: &str) -> Plan {
        plan_of(&format!(
            r#"Pipeline(name: "topo", clock: {clock}, stages: [
                {}, {}, {}, {}
            ], groups: [
                Group(name: "a", stages: ["sensor", "filter"]),
                Group(name: "b", stages: ["controller"]),
            ])"#,
            stage("sensor", "source", &[], &[]),
            stage("filter", "relay", &[("input", "sensor.sample")], &[]),
            stage(
                "controller",
                "pair",
                &[("a", "filter.output")],
                &[("b", "drive.output")]
            ),
            stage("drive", "relay", &[("input", "controller.output")], &[]),
        ))
    }

    #[test]
    fn main_and_groups_with_a_swappable_stage_serve_swaps_and_under_watch_every_group() {
        let plan = plan_of(
            r#"Pipeline(name: "p", stages: [
                Stage(name: "s", plugin: "source"),
                Stage(name: "r", plugin: "relay", inputs: {"input": "s.sample"}, swappable: true),
                Stage(name: "t", plugin: "relay", inputs: {"input": "r.output"}),
            ], groups: [Group(name: "a", stages: ["r"]), Group(name: "b", stages: ["t"])])"#,
        );
        let g = |n: &str| plan.group_index(n).unwrap();
        assert!(plan.serves_swaps(g("main"), false));
        assert!(plan.serves_swaps(g("a"), false), "holds a swappable stage");
        assert!(!plan.serves_swaps(g("b"), false));
        assert!(plan.serves_swaps(g("b"), true), "--watch");
    }

    #[test]
    fn where_a_group_runs_is_decided_without_asking_the_machine() {
        use crate::graph::Pinning;
        let plan = three_groups("RealTime");
        let g = |n: &str| plan.group_index(n).unwrap();
        // OneCore (the default), blocking groups: the last allowed CPU, named, not looked up.
        assert_eq!(plan.group_run(g("b")).pinning, Pinning::LastAllowedCpu);
        assert_eq!(Pinning::LastAllowedCpu.resolve(Some(7)), Some(7));
        assert_eq!(
            plan.placement_summary(None, Some(3)),
            "main on CPU 3, a on CPU 3, b on CPU 3"
        );
        // A spinning group is left to the OS; a group's own cpu wins.
        let spin = plan_of(
            r#"Pipeline(name: "p", wait: Spin, stages: [
                Stage(name: "s", plugin: "source"), Stage(name: "r", plugin: "relay", inputs: {"input": "s.sample"}),
            ], groups: [Group(name: "a", stages: ["s"], cpu: Some(1))])"#,
        );
        assert_eq!(spin.group_run(1).pinning, Pinning::Cpu(1));
        assert_eq!(spin.group_run(0).pinning, Pinning::Unpinned);
        assert_eq!(
            spin.placement_summary(None, Some(3)),
            "main unpinned, a on CPU 1"
        );
    }

    #[test]
    fn real_time_links_say_who_waits_for_whom_and_who_is_woken() {
        let plan = three_groups("RealTime");
        let g = |n: &str| plan.group_index(n).unwrap();
        let a = plan.group_run(g("a"));
        assert!(a.clock_driven(), "the sensor's group is the clock");
        assert_eq!(a.links, vec![]);
        assert_eq!(a.wakes, vec![g("b")]);
        let b = plan.group_run(g("b"));
        assert!(!b.clock_driven());
        assert_eq!(
            b.links,
            vec![
                LinkPlan {
                    group: g("a"),
                    kind: LinkKind::ThisTick
                },
                LinkPlan {
                    group: g("main"),
                    kind: LinkKind::Feedback
                },
            ]
        );
        assert_eq!(b.wakes, vec![g("main")]);
        // The controller reads `a` this tick and `main` from the previous tick.
        let offset_of =
            |group: usize, port: &str| plan.groups[group].layout.find(port).unwrap().offset;
        assert_eq!(
            b.stages[0].inputs,
            vec![
                InputSource::Link {
                    link: 0,
                    offset: offset_of(g("a"), "filter.output"),
                    feedback: false
                },
                InputSource::Link {
                    link: 1,
                    offset: offset_of(g("main"), "drive.output"),
                    feedback: true
                },
            ]
        );
        let main = plan.group_run(g("main"));
        assert_eq!(
            main.links,
            vec![LinkPlan {
                group: g("b"),
                kind: LinkKind::ThisTick
            }]
        );
        assert_eq!(
            main.wakes,
            vec![g("b")],
            "the controller reads the drive (feedback)"
        );
    }

    #[test]
    fn under_the_simulated_clock_producers_wait_for_their_consumers_in_lockstep() {
        let plan = three_groups("Simulated");
        let g = |n: &str| plan.group_index(n).unwrap();
        let a = plan.group_run(g("a"));
        assert_eq!(
            a.links,
            vec![LinkPlan {
                group: g("b"),
                kind: LinkKind::Lockstep
            }]
        );
        assert!(a.clock_driven(), "lockstep is not a this-tick link");
        assert_eq!(a.wakes, vec![g("b")]);
        let main = plan.group_run(g("main"));
        assert_eq!(
            main.links,
            vec![LinkPlan {
                group: g("b"),
                kind: LinkKind::ThisTick
            }],
            "a this-tick link outranks lockstep"
        );
    }

    #[test]
    fn a_spinning_group_is_never_woken_and_its_own_wait_wins() {
        let text = three_groups("RealTime").file.text.replace(
            r#"Group(name: "b", stages: ["controller"])"#,
            r#"Group(name: "b", stages: ["controller"], wait: Some(Spin))"#,
        );
        let plan = plan_of(&text);
        let g = |n: &str| plan.group_index(n).unwrap();
        assert_eq!(plan.group_wait(g("b"), None), WaitStrategy::Spin);
        assert_eq!(
            plan.group_wait(g("a"), Some(WaitStrategy::Spin)),
            WaitStrategy::Spin
        );
        let a = plan.group_run(g("a"));
        assert_eq!(a.wakes, vec![], "b polls");
        assert_eq!(a.subscribers_expected, 1, "but still subscribes");
    }

    #[test]
    fn the_slot_owner_is_the_producing_stage() {
        let plan = three_groups("RealTime");
        let a = plan.group_run(plan.group_index("a").unwrap());
        let layout = &plan.groups[plan.group_index("a").unwrap()].layout;
        let k = layout
            .slots
            .iter()
            .position(|s| s.qualified() == "filter.output")
            .unwrap();
        assert_eq!(a.slot_owner[k], 1);
        assert_eq!(plan.period_ns(), 1_000_000);
        assert_eq!(plan.planned_ticks(Some(5)), Some(5));
        assert_eq!(
            plan.planned_ticks(None),
            None,
            "real time without duration runs until stopped"
        );
    }
}
