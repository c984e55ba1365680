//! The thesis loop as a copper-rs application: pipeline.ron's ten stages as ten copper tasks,
//! each stepping the **same plugin library** pliant loads (`target/release/lib<plugin>.so`,
//! through the same C ABI: `create`, `start`, `step`, `stop`), so the comparison with
//! `pliant bench pipeline.ron` measures the two frameworks around identical stage code.
//!
//! What copper carries: one message per edge of the task graph (thesis.ron), each a pliant
//! message in a copper payload. Copper's graph is acyclic, so pliant's `feedback:` inputs (the
//! drive's joints of the last tick, read by the sensor, the frame rotation, the detour rule, the
//! safety machine and the IK; the safety mode, read by the detour rule) are the value the
//! producer wrote in the last cycle, kept in a cell of the loop's thread — what a copper user
//! writes for a loop. Staleness is computed as pliant's runtime computes it, from each message's
//! header against this tick (the last tick for feedback); produced outputs are stamped with the
//! tick, as the runtime stamps them.
//!
//! `--check N` runs N cycles unpaced on the simulated clock (tick k at k periods, as pliant's
//! `clock: Simulated`) and leaves the run log's `log.csv` in a folder it prints, to compare with
//! `pliant run`'s: the same stage code fed the same inputs writes the same rows.

use std::cell::Cell;
use std::ffi::c_void;
use std::sync::atomic::Ordering;

use bincode::de::read::Reader;
use bincode::enc::write::Writer;
use cu29::prelude::*;
use pliant_sdk::abi::{
    CreateContext, ErrorBuf, NEVER_WRITTEN, PluginHeader, STATUS_OK, StrRef, TickInfo,
};
use pliant_sdk::testing::PortMemory;
use pliant_sdk::{
    CartesianTarget, DetourProposal, JointCommand, JointState, Message, ModeReport, MotionLimits,
    RawCounts, Twist, Wrench, WristReference,
};

use super::{SINK_END_NS, SOURCE_START_NS, monotonic_ns};

/// A pliant message as a copper payload: encoded as its bytes (every pliant message is plain
/// numbers, `#[repr(C)]`, no padding: the SDK's `Message` contract).
macro_rules! payload {
    ($name:ident, $msg:ty) => {
        #[derive(Clone, Copy, Debug, Default)]
        pub struct $name(pub $msg);

        impl $name {
            fn bytes(&self) -> &[u8] {
                // SAFETY: a Message is plain numbers without padding.
                unsafe {
                    core::slice::from_raw_parts(
                        (&self.0 as *const $msg).cast::<u8>(),
                        core::mem::size_of::<$msg>(),
                    )
                }
            }
            fn from_bytes(b: &[u8]) -> Self {
                let mut v = <$msg>::default();
                let n = b.len().min(core::mem::size_of::<$msg>());
                // SAFETY: every bit pattern is a valid Message; n fits both.
                unsafe {
                    core::ptr::copy_nonoverlapping(
                        b.as_ptr(),
                        (&mut v as *mut $msg).cast::<u8>(),
                        n,
                    )
                };
                $name(v)
            }
        }
        impl bincode::Encode for $name {
            fn encode<E: bincode::enc::Encoder>(
                &self,
                e: &mut E,
            ) -> Result<(), bincode::error::EncodeError> {
                e.writer().write(self.bytes())
            }
        }
        impl<C> bincode::Decode<C> for $name {
            fn decode<D: bincode::de::Decoder<Context = C>>(
                d: &mut D,
            ) -> Result<Self, bincode::error::DecodeError> {
                let mut b = [0u8; core::mem::size_of::<$msg>()];
                d.reader().read(&mut b)?;
                Ok($name::from_bytes(&b))
            }
        }
        bincode::impl_borrow_decode!($name);
        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_bytes(self.bytes())
            }
        }
        impl<'de> serde::Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let b = <Vec<u8>>::deserialize(d)?;
                Ok($name::from_bytes(&b))
            }
        }
    };
}

payload!(TargetMsg, CartesianTarget);
payload!(CountsMsg, RawCounts);
payload!(WrenchMsg, Wrench);
payload!(TwistMsg, Twist);
payload!(DetourMsg, DetourProposal);
payload!(ReferenceMsg, WristReference);
payload!(ModeMsg, ModeReport);
payload!(CommandMsg, JointCommand);
payload!(JointsMsg, JointState);

/// What the loop's driver sets before each copper cycle: the tick every stage steps with.
pub struct Settings {
    pub plugin_dir: std::path::PathBuf,
    pub robot: String,
    pub run_dir: std::path::PathBuf,
    /// The scenario file (pipeline.ron's `scenario` variable).
    pub scenario: String,
    pub simulated: bool,
    pub period_ns: u64,
}

std::thread_local! {
    /// The tick of this cycle: (seq, stamp_ns).
    static TICK: Cell<(u64, u64)> = const { Cell::new((0, 0)) };
    /// The drive's joints as it wrote them last cycle (pliant's `feedback: drive.joint_state`).
    static LAST_JOINTS: Cell<JointState> = Cell::new(JointState::default());
    /// The safety mode as the machine wrote it last cycle (`feedback: safety.mode`).
    static LAST_MODE: Cell<ModeReport> = Cell::new(ModeReport::default());
    static SETTINGS: std::cell::RefCell<Option<Settings>> = const { std::cell::RefCell::new(None) };
}

/// Sets what the tasks are created with (before the application is built).
pub fn configure(s: Settings) {
    SETTINGS.with(|c| *c.borrow_mut() = Some(s));
    LAST_JOINTS.with(|c| c.set(JointState::default()));
    LAST_MODE.with(|c| c.set(ModeReport::default()));
}

/// Sets the tick of the next cycle.
pub fn set_tick(seq: u64, stamp_ns: u64) {
    TICK.with(|t| t.set((seq, stamp_ns)));
}

/// One plugin library, loaded and created as pliant's runtime does, with its own port memory.
pub struct Loaded {
    header: &'static PluginHeader,
    handle: *mut c_void,
    ports: PortMemory,
    tick: TickInfo,
    error: Box<[u8; 1024]>,
    name: String,
    // Last: the library outlives every call above.
    _library: libloading::Library,
}

fn err(e: impl std::fmt::Display) -> CuError {
    CuError::from(e.to_string())
}

impl Loaded {
    /// Loads `lib<plugin>.so` from the plugin folder and creates the stage from `config`.
    pub fn new(plugin: &str, config: &str) -> CuResult<Loaded> {
        SETTINGS.with(|s| {
            let s = s.borrow();
            let s = s
                .as_ref()
                .expect("configure() before building the application");
            let path = s.plugin_dir.join(format!("lib{plugin}.so"));
            // SAFETY: a pliant plugin; its initialisers are the SDK's.
            let library = unsafe { libloading::Library::new(&path) }.map_err(|e| {
                err(format!(
                    "{}: {e} (cargo build --release first)",
                    path.display()
                ))
            })?;
            // SAFETY: the SDK's entry point has this signature.
            let header: &'static PluginHeader = unsafe {
                let entry: libloading::Symbol<unsafe extern "C" fn() -> *const PluginHeader> =
                    library
                        .get(b"pliant_stage_entry")
                        .map_err(|e| err(format!("{plugin}: {e}")))?;
                &*entry()
            };
            if header.magic != pliant_sdk::abi::MAGIC
                || header.abi_version != pliant_sdk::abi::ABI_VERSION
            {
                return Err(err(format!(
                    "{plugin}: ABI {} where this peer is built for {}: rebuild both",
                    header.abi_version,
                    pliant_sdk::abi::ABI_VERSION
                )));
            }
            let mut error = Box::new([0u8; 1024]);
            let mut buf = ErrorBuf::over(&mut error[..]);
            let context = CreateContext {
                robot: StrRef::borrow(&s.robot),
                limits: MotionLimits::DEFAULT,
                rate_hz: 1e9 / s.period_ns as f64,
            };
            let mut handle = core::ptr::null_mut();
            // SAFETY: the ABI's create, with live arguments.
            let status =
                unsafe { (header.create)(StrRef::borrow(config), &context, &mut buf, &mut handle) };
            if status != STATUS_OK {
                // SAFETY: storage alive.
                return Err(err(format!("{plugin}: {}", unsafe { buf.message() })));
            }
            // SAFETY: desc points to the plugin's static descriptor.
            let desc = unsafe { &*header.desc };
            let tick = TickInfo::new(0, 0, s.period_ns, s.simulated);
            let mut loaded = Loaded {
                header,
                handle,
                ports: PortMemory::new(desc.n_inputs, desc.n_outputs, NEVER_WRITTEN),
                tick,
                error,
                name: plugin.to_string(),
                _library: library,
            };
            let mut buf = ErrorBuf::over(&mut loaded.error[..]);
            // SAFETY: handle from create.
            if unsafe { (header.start)(handle, &tick, &mut buf) } != STATUS_OK {
                // SAFETY: storage alive.
                return Err(err(format!("{plugin}: start: {}", unsafe {
                    buf.message()
                })));
            }
            Ok(loaded)
        })
    }

    fn port<T: Message>(&self, name: &str, inputs: bool) -> usize {
        // SAFETY: static descriptor.
        let desc = unsafe { &*self.header.desc };
        let ports = if inputs {
            // SAFETY: the descriptor's table of n ports.
            unsafe { core::slice::from_raw_parts(desc.inputs, desc.n_inputs) }
        } else {
            // SAFETY: as above.
            unsafe { core::slice::from_raw_parts(desc.outputs, desc.n_outputs) }
        };
        let k = ports
            // SAFETY: static strings.
            .iter()
            .position(|p| unsafe { p.name.to_string_lossy() } == name)
            .unwrap_or_else(|| panic!("{}: no port `{name}`", self.name));
        assert_eq!(
            ports[k].type_id,
            T::TYPE_ID,
            "{}.{name} is no {}",
            self.name,
            T::TYPE_NAME
        );
        k
    }

    /// Input `name`'s index, checked to carry `T`.
    pub fn input<T: Message>(&self, name: &str) -> usize {
        self.port::<T>(name, true)
    }

    /// Output `name`'s index, checked to carry `T`.
    pub fn output_port<T: Message>(&self, name: &str) -> usize {
        self.port::<T>(name, false)
    }

    /// Input `k` for this cycle: `value` when its producer wrote one, else what it held; its
    /// staleness from the header against this tick (the last tick for a feedback input).
    pub fn bind<T: Message>(&mut self, k: usize, value: Option<&T>, feedback: bool) {
        let (seq, _) = TICK.with(|t| t.get());
        let now = if feedback { seq - 1 } else { seq };
        if let Some(v) = value {
            self.ports.write_input(k, *v, 0);
        }
        // SAFETY: every message starts with its header's seq; the slot holds one.
        let written = unsafe { core::ptr::read(self.ports.inputs[k].data as *const u64) };
        self.ports.inputs[k].staleness = if written != 0 && written <= now {
            (now - written) as u32
        } else {
            NEVER_WRITTEN
        };
    }

    /// Feedback input `k`: the drive's joints as it wrote them last cycle.
    pub fn bind_last_joints(&mut self, k: usize) {
        self.bind(k, Some(&LAST_JOINTS.with(|c| c.get())), true);
    }

    /// One step with this cycle's tick; stamps what it produced with the tick.
    pub fn step(&mut self) -> CuResult<()> {
        let (seq, stamp_ns) = TICK.with(|t| t.get());
        self.tick.seq = seq;
        self.tick.stamp_ns = stamp_ns;
        for o in self.ports.outputs.iter_mut() {
            o.produced = 0;
        }
        let mut buf = ErrorBuf::over(&mut self.error[..]);
        // SAFETY: handle from create; the slots point into our memory.
        let status = unsafe {
            (self.header.step)(
                self.handle,
                &mut self.tick,
                self.ports.inputs.as_ptr(),
                self.ports.inputs.len(),
                self.ports.outputs.as_mut_ptr(),
                self.ports.outputs.len(),
                &mut buf,
            )
        };
        if status != STATUS_OK {
            // SAFETY: storage alive.
            return Err(err(format!("{}: {}", self.name, unsafe { buf.message() })));
        }
        for o in self.ports.outputs.iter() {
            if o.produced != 0 {
                // SAFETY: every message starts with a Header (seq, stamp_ns).
                unsafe {
                    let h = o.data.cast::<pliant_sdk::Header>();
                    (*h).seq = seq;
                    (*h).stamp_ns = stamp_ns;
                }
            }
        }
        Ok(())
    }

    /// Output `k` if this step produced it.
    pub fn output<T: Message>(&self, k: usize) -> Option<T> {
        let o = &self.ports.outputs[k];
        // SAFETY: the slot holds a T (checked by `output_port`).
        (o.produced != 0).then(|| unsafe { (o.data as *const T).read() })
    }

    /// The value output `k` holds, produced this step or before.
    pub fn held<T: Message>(&self, k: usize) -> T {
        // SAFETY: as above.
        unsafe { (self.ports.outputs[k].data as *const T).read() }
    }
}

impl Drop for Loaded {
    fn drop(&mut self) {
        let mut buf = ErrorBuf::over(&mut self.error[..]);
        // SAFETY: handle from create, started once, destroyed once.
        unsafe {
            (self.header.stop)(self.handle, &self.tick, &mut buf);
            (self.header.destroy)(self.handle);
        }
    }
}

fn run_dir() -> String {
    SETTINGS.with(|s| s.borrow().as_ref().unwrap().run_dir.display().to_string())
}

fn scenario() -> String {
    SETTINGS.with(|s| s.borrow().as_ref().unwrap().scenario.clone())
}

fn set<T: CuMsgPayload>(out: &mut CuMsg<T>, v: Option<T>) {
    match v {
        Some(v) => out.set_payload(v),
        None => out.clear_payload(),
    }
}

// The ten tasks, in pipeline.ron's order and with its configurations (its `vars` filled in).

#[derive(Reflect)]
#[reflect(from_reflect = false)]
pub struct Targets {
    #[reflect(ignore)]
    s: Loaded,
    target: usize,
}
impl Freezable for Targets {}
impl CuSrcTask for Targets {
    type Resources<'r> = ();
    type Output<'m> = output_msg!(TargetMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        let s = Loaded::new(
            "target_script",
            &format!("(scenario: \"{}\", speed_m_s: \"0.0\")", scenario()),
        )?;
        let target = s.output_port::<CartesianTarget>("target");
        Ok(Targets { s, target })
    }
    fn process(&mut self, _: &CuContext, out: &mut Self::Output<'_>) -> CuResult<()> {
        self.s.step()?;
        set(out, self.s.output(self.target).map(TargetMsg));
        Ok(())
    }
}

#[derive(Reflect)]
#[reflect(from_reflect = false)]
pub struct Sensor {
    #[reflect(ignore)]
    s: Loaded,
    joints: usize,
    counts: usize,
}
impl Freezable for Sensor {}
impl CuSrcTask for Sensor {
    type Resources<'r> = ();
    type Output<'m> = output_msg!(CountsMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        let s = Loaded::new(
            "sim_ft_sensor",
            &format!(
                "(scenario: \"{}\", report_dir: Some(\"{}\"))",
                scenario(),
                run_dir()
            ),
        )?;
        let (joints, counts) = (
            s.input::<JointState>("joints"),
            s.output_port::<RawCounts>("counts"),
        );
        Ok(Sensor { s, joints, counts })
    }
    fn process(&mut self, _: &CuContext, out: &mut Self::Output<'_>) -> CuResult<()> {
        SOURCE_START_NS.store(monotonic_ns(), Ordering::Relaxed);
        self.s.bind_last_joints(self.joints);
        self.s.step()?;
        set(out, self.s.output(self.counts).map(CountsMsg));
        Ok(())
    }
}

#[derive(Reflect)]
#[reflect(from_reflect = false)]
pub struct Calibration {
    #[reflect(ignore)]
    s: Loaded,
    counts: usize,
    wrench: usize,
}
impl Freezable for Calibration {}
impl CuTask for Calibration {
    type Resources<'r> = ();
    type Input<'m> = input_msg!(CountsMsg);
    type Output<'m> = output_msg!(WrenchMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        let s = Loaded::new("calibration", "(tare_s: 0.2)")?;
        let (counts, wrench) = (
            s.input::<RawCounts>("counts"),
            s.output_port::<Wrench>("wrench"),
        );
        Ok(Calibration { s, counts, wrench })
    }
    fn process(
        &mut self,
        _: &CuContext,
        input: &Self::Input<'_>,
        out: &mut Self::Output<'_>,
    ) -> CuResult<()> {
        self.s
            .bind(self.counts, input.payload().map(|m| &m.0), false);
        self.s.step()?;
        set(out, self.s.output(self.wrench).map(WrenchMsg));
        Ok(())
    }
}

#[derive(Reflect)]
#[reflect(from_reflect = false)]
pub struct Frame {
    #[reflect(ignore)]
    s: Loaded,
    wrench_in: usize,
    joints: usize,
    wrench: usize,
}
impl Freezable for Frame {}
impl CuTask for Frame {
    type Resources<'r> = ();
    type Input<'m> = input_msg!(WrenchMsg);
    type Output<'m> = output_msg!(WrenchMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        let s = Loaded::new("frame_rotation", "(rule: Exact)")?;
        Ok(Frame {
            wrench_in: s.input::<Wrench>("wrench"),
            joints: s.input::<JointState>("joints"),
            wrench: s.output_port::<Wrench>("wrench"),
            s,
        })
    }
    fn process(
        &mut self,
        _: &CuContext,
        input: &Self::Input<'_>,
        out: &mut Self::Output<'_>,
    ) -> CuResult<()> {
        self.s
            .bind(self.wrench_in, input.payload().map(|m| &m.0), false);
        self.s.bind_last_joints(self.joints);
        self.s.step()?;
        set(out, self.s.output(self.wrench).map(WrenchMsg));
        Ok(())
    }
}

#[derive(Reflect)]
#[reflect(from_reflect = false)]
pub struct Admittance {
    #[reflect(ignore)]
    s: Loaded,
    wrench: usize,
    twist: usize,
}
impl Freezable for Admittance {}
impl CuTask for Admittance {
    type Resources<'r> = ();
    type Input<'m> = input_msg!(WrenchMsg);
    type Output<'m> = output_msg!(TwistMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        let s = Loaded::new(
            "admittance",
            "(mass_kg: (2.0, 2.0, 2.0), damping_n_s_per_m: (20.0, 20.0, 20.0), max_speed_m_s: 0.25, dead_band_n: 0.3)",
        )?;
        Ok(Admittance {
            wrench: s.input::<Wrench>("wrench"),
            twist: s.output_port::<Twist>("twist"),
            s,
        })
    }
    fn process(
        &mut self,
        _: &CuContext,
        input: &Self::Input<'_>,
        out: &mut Self::Output<'_>,
    ) -> CuResult<()> {
        self.s
            .bind(self.wrench, input.payload().map(|m| &m.0), false);
        self.s.step()?;
        set(out, self.s.output(self.twist).map(TwistMsg));
        Ok(())
    }
}

#[derive(Reflect)]
#[reflect(from_reflect = false)]
pub struct Detour {
    #[reflect(ignore)]
    s: Loaded,
    wrench: usize,
    joints: usize,
    mode: usize,
    proposal: usize,
}
impl Freezable for Detour {}
impl CuTask for Detour {
    type Resources<'r> = ();
    type Input<'m> = input_msg!(WrenchMsg);
    type Output<'m> = output_msg!(DetourMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        let s = Loaded::new("detour_thesis", "(gain: 400.0)")?;
        Ok(Detour {
            wrench: s.input::<Wrench>("wrench"),
            joints: s.input::<JointState>("joints"),
            mode: s.input::<ModeReport>("mode"),
            proposal: s.output_port::<DetourProposal>("proposal"),
            s,
        })
    }
    fn process(
        &mut self,
        _: &CuContext,
        input: &Self::Input<'_>,
        out: &mut Self::Output<'_>,
    ) -> CuResult<()> {
        self.s
            .bind(self.wrench, input.payload().map(|m| &m.0), false);
        self.s.bind_last_joints(self.joints);
        self.s
            .bind(self.mode, Some(&LAST_MODE.with(|c| c.get())), true);
        self.s.step()?;
        set(out, self.s.output(self.proposal).map(DetourMsg));
        Ok(())
    }
}

#[derive(Reflect)]
#[reflect(from_reflect = false)]
pub struct Safety {
    #[reflect(ignore)]
    s: Loaded,
    wrench: usize,
    twist: usize,
    detour: usize,
    target: usize,
    joints: usize,
    reference: usize,
    mode: usize,
}
impl Freezable for Safety {}
impl CuTask for Safety {
    type Resources<'r> = ();
    type Input<'m> = input_msg!('m, WrenchMsg, TwistMsg, DetourMsg, TargetMsg);
    type Output<'m> = output_msg!(ReferenceMsg, ModeMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        let s = Loaded::new("safety", "(speed_m_s: 0.17)")?;
        Ok(Safety {
            wrench: s.input::<Wrench>("wrench"),
            twist: s.input::<Twist>("twist"),
            detour: s.input::<DetourProposal>("detour"),
            target: s.input::<CartesianTarget>("target"),
            joints: s.input::<JointState>("joints"),
            reference: s.output_port::<WristReference>("reference"),
            mode: s.output_port::<ModeReport>("mode"),
            s,
        })
    }
    fn process(
        &mut self,
        _: &CuContext,
        input: &Self::Input<'_>,
        out: &mut Self::Output<'_>,
    ) -> CuResult<()> {
        let (wrench, twist, detour, target) = *input;
        self.s
            .bind(self.wrench, wrench.payload().map(|m| &m.0), false);
        self.s
            .bind(self.twist, twist.payload().map(|m| &m.0), false);
        self.s
            .bind(self.detour, detour.payload().map(|m| &m.0), false);
        self.s
            .bind(self.target, target.payload().map(|m| &m.0), false);
        self.s.bind_last_joints(self.joints);
        self.s.step()?;
        set(&mut out.0, self.s.output(self.reference).map(ReferenceMsg));
        set(&mut out.1, self.s.output(self.mode).map(ModeMsg));
        let mode: ModeReport = self.s.held(self.mode);
        LAST_MODE.with(|c| c.set(mode));
        Ok(())
    }
}

#[derive(Reflect)]
#[reflect(from_reflect = false)]
pub struct Ik {
    #[reflect(ignore)]
    s: Loaded,
    reference: usize,
    joints: usize,
    command: usize,
}
impl Freezable for Ik {}
impl CuTask for Ik {
    type Resources<'r> = ();
    type Input<'m> = input_msg!(ReferenceMsg);
    type Output<'m> = output_msg!(CommandMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        let s = Loaded::new("ik", "()")?;
        Ok(Ik {
            reference: s.input::<WristReference>("reference"),
            joints: s.input::<JointState>("joints"),
            command: s.output_port::<JointCommand>("command"),
            s,
        })
    }
    fn process(
        &mut self,
        _: &CuContext,
        input: &Self::Input<'_>,
        out: &mut Self::Output<'_>,
    ) -> CuResult<()> {
        self.s
            .bind(self.reference, input.payload().map(|m| &m.0), false);
        self.s.bind_last_joints(self.joints);
        self.s.step()?;
        set(out, self.s.output(self.command).map(CommandMsg));
        Ok(())
    }
}

#[derive(Reflect)]
#[reflect(from_reflect = false)]
pub struct Drive {
    #[reflect(ignore)]
    s: Loaded,
    command: usize,
    joint_state: usize,
}
impl Freezable for Drive {}
impl CuTask for Drive {
    type Resources<'r> = ();
    type Input<'m> = input_msg!(CommandMsg);
    type Output<'m> = output_msg!(JointsMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        let s = Loaded::new(
            "sim_drive",
            &format!("(scenario: Some(\"{}\"))", scenario()),
        )?;
        Ok(Drive {
            command: s.input::<JointCommand>("command"),
            joint_state: s.output_port::<JointState>("joint_state"),
            s,
        })
    }
    fn process(
        &mut self,
        _: &CuContext,
        input: &Self::Input<'_>,
        out: &mut Self::Output<'_>,
    ) -> CuResult<()> {
        self.s
            .bind(self.command, input.payload().map(|m| &m.0), false);
        self.s.step()?;
        set(out, self.s.output(self.joint_state).map(JointsMsg));
        let joints: JointState = self.s.held(self.joint_state);
        LAST_JOINTS.with(|c| c.set(joints));
        SINK_END_NS.store(monotonic_ns(), Ordering::Relaxed);
        Ok(())
    }
}

#[derive(Reflect)]
#[reflect(from_reflect = false)]
pub struct Log {
    #[reflect(ignore)]
    s: Loaded,
    mode: usize,
    reference: usize,
    joints: usize,
    wrench: usize,
}
impl Freezable for Log {}
impl CuSinkTask for Log {
    type Resources<'r> = ();
    type Input<'m> = input_msg!('m, ModeMsg, ReferenceMsg, JointsMsg, WrenchMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        let s = Loaded::new(
            "run_log",
            &format!(
                "(out_dir: \"{}\", scenario: Some(\"{}\"))",
                run_dir(),
                scenario()
            ),
        )?;
        Ok(Log {
            mode: s.input::<ModeReport>("mode"),
            reference: s.input::<WristReference>("reference"),
            joints: s.input::<JointState>("joints"),
            wrench: s.input::<Wrench>("wrench"),
            s,
        })
    }
    fn process(&mut self, _: &CuContext, input: &Self::Input<'_>) -> CuResult<()> {
        let (mode, reference, joints, wrench) = *input;
        self.s.bind(self.mode, mode.payload().map(|m| &m.0), false);
        self.s
            .bind(self.reference, reference.payload().map(|m| &m.0), false);
        self.s
            .bind(self.joints, joints.payload().map(|m| &m.0), false);
        self.s
            .bind(self.wrench, wrench.payload().map(|m| &m.0), false);
        self.s.step()
    }
}
