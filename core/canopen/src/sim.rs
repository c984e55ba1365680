//! A simulated CiA 402 position drive on a virtual bus: the NMT and SDO server, the power
//! state machine, RPDO1 (target position) applied at SYNC, TPDO1 (statusword, position actual)
//! sent at SYNC, boot-up and heartbeats on the drive's own clock, a position loop with a speed
//! limit, following error and faults on command. What it answers is what a real drive answers, so the stage's code is the same.

use std::collections::VecDeque;

use crate::{
    Bus, DriveState, Frame, Nmt, NmtState, STATUS_FOLLOWING_ERROR, Sdo, cob, control, heartbeat,
    object,
};

/// Settings of a simulated drive.
#[derive(Clone, Copy, Debug)]
pub struct DriveSpec {
    /// Node id (1…127).
    pub node: u8,
    /// Period of SYNC [s] (the loop's).
    pub sync_period_s: f64,
    /// Position-loop time constant [s].
    pub time_constant_s: f64,
    /// Largest speed [increments/s].
    pub max_speed: f64,
    /// Following error window [increments]: further behind the target is a fault.
    pub following_window: f64,
    /// Starting position [increments].
    pub start: f64,
}

impl DriveSpec {
    /// A joint's drive: `counts_per_rad` increments per joint radian (encoder × gear / 2π),
    /// its speed limit [rad/s] and starting angle [rad]; a 20 ms position loop and a following
    /// window of 0.2 rad of the joint.
    pub fn for_joint(
        node: u8,
        sync_period_s: f64,
        counts_per_rad: f64,
        max_speed_rad_s: f64,
        start_rad: f64,
    ) -> DriveSpec {
        DriveSpec {
            node,
            sync_period_s,
            time_constant_s: 0.02,
            max_speed: max_speed_rad_s * counts_per_rad,
            following_window: 0.2 * counts_per_rad,
            start: start_rad * counts_per_rad,
        }
    }
}

/// One simulated drive.
#[derive(Debug)]
pub struct Cia402Drive {
    spec: DriveSpec,
    nmt: NmtState,
    state: DriveState,
    mode: i8,
    controlword: u16,
    heartbeat_ms: u16,
    since_heartbeat_s: f64,
    /// The PDOs' COB-IDs as written (bit 31: invalid) and transmission types (CiA 301).
    rpdo_cob: u32,
    tpdo_cob: u32,
    rpdo_type: u8,
    tpdo_type: u8,
    /// Interpolation period (value, exponent of 10 s), for CSP.
    interpolation: (u8, i8),
    target: f64,
    position: f64,
    following_error: bool,
    /// A fault arrives at this SYNC count (0: never).
    fault_at_sync: u64,
    syncs: u64,
}

impl Cia402Drive {
    /// A drive at `spec.start`, pre-operational, switch on disabled.
    pub fn new(spec: DriveSpec) -> Cia402Drive {
        Cia402Drive {
            spec,
            nmt: NmtState::PreOperational,
            state: DriveState::SwitchOnDisabled,
            mode: 0,
            controlword: 0,
            heartbeat_ms: 0,
            since_heartbeat_s: 0.0,
            // CiA 301's pre-defined connection set: valid, the default COB-IDs; a drive's
            // default transmission type is asynchronous (0xFF) until told otherwise.
            rpdo_cob: u32::from(cob::RPDO1 + spec.node as u16),
            tpdo_cob: u32::from(cob::TPDO1 + spec.node as u16),
            rpdo_type: 0xFF,
            tpdo_type: 0xFF,
            interpolation: (0, 0),
            target: spec.start,
            position: spec.start,
            following_error: false,
            fault_at_sync: 0,
            syncs: 0,
        }
    }

    /// Makes the drive fault (as on an over-current) after `syncs` more SYNCs.
    pub fn fault_after(&mut self, syncs: u64) {
        self.fault_at_sync = self.syncs + syncs.max(1);
    }

    fn statusword(&self) -> u16 {
        self.state.statusword()
            | if self.following_error {
                STATUS_FOLLOWING_ERROR
            } else {
                0
            }
    }

    fn write(&mut self, index: u16, sub: u8, value: u32) -> Result<(), u32> {
        match (index, sub) {
            (object::CONTROLWORD, 0) => {
                let cw = value as u16;
                let rising_reset =
                    cw & control::FAULT_RESET != 0 && self.controlword & control::FAULT_RESET == 0;
                self.controlword = cw;
                self.state = match (self.state, cw & 0x008F) {
                    (DriveState::Fault, _) if rising_reset => {
                        self.following_error = false;
                        DriveState::SwitchOnDisabled
                    }
                    (DriveState::Fault, _) => DriveState::Fault,
                    (_, control::DISABLE_VOLTAGE) => DriveState::SwitchOnDisabled,
                    (DriveState::OperationEnabled, control::QUICK_STOP) => {
                        DriveState::QuickStopActive
                    }
                    (_, control::QUICK_STOP) => DriveState::SwitchOnDisabled,
                    (_, control::SHUTDOWN) => DriveState::ReadyToSwitchOn,
                    (
                        DriveState::ReadyToSwitchOn | DriveState::OperationEnabled,
                        control::SWITCH_ON,
                    ) => DriveState::SwitchedOn,
                    (
                        DriveState::SwitchedOn
                        | DriveState::OperationEnabled
                        | DriveState::QuickStopActive,
                        control::ENABLE_OPERATION,
                    ) => {
                        self.target = self.position; // enabled where it stands: no jump
                        DriveState::OperationEnabled
                    }
                    (s, _) => s,
                };
                Ok(())
            }
            (object::MODES_OF_OPERATION, 0) => {
                // A mode the drive does not have is refused (value range exceeded).
                let mode = value as u8 as i8;
                if ![
                    object::MODE_CSP,
                    object::MODE_PROFILE_POSITION,
                    object::MODE_EPOS_POSITION,
                ]
                .contains(&mode)
                {
                    return Err(ABORT_VALUE_RANGE);
                }
                self.mode = mode;
                Ok(())
            }
            (object::RPDO1_COMM, 1) => {
                self.rpdo_cob = value;
                Ok(())
            }
            (object::TPDO1_COMM, 1) => {
                self.tpdo_cob = value;
                Ok(())
            }
            (object::RPDO1_COMM, 2) => {
                self.rpdo_type = value as u8;
                Ok(())
            }
            (object::TPDO1_COMM, 2) => {
                self.tpdo_type = value as u8;
                Ok(())
            }
            (object::INTERPOLATION_PERIOD, 1) => {
                self.interpolation.0 = value as u8;
                Ok(())
            }
            (object::INTERPOLATION_PERIOD, 2) => {
                self.interpolation.1 = value as u8 as i8;
                Ok(())
            }
            (object::HEARTBEAT_TIME, 0) => {
                self.heartbeat_ms = value as u16;
                self.since_heartbeat_s = 0.0;
                Ok(())
            }
            // CiA 301 §7.5.2.36: a mapping changes only while its PDO is invalid.
            (object::RPDO1_MAPPING, 0..=8) if self.rpdo_cob & object::PDO_INVALID == 0 => {
                Err(ABORT_DEVICE_STATE)
            }
            (object::TPDO1_MAPPING, 0..=8) if self.tpdo_cob & object::PDO_INVALID == 0 => {
                Err(ABORT_DEVICE_STATE)
            }
            (object::RPDO1_MAPPING | object::TPDO1_MAPPING, 0..=8) => Ok(()),
            _ => Err(0x0602_0000), // object does not exist
        }
    }

    fn read(&self, index: u16, sub: u8) -> Result<(u32, u8), u32> {
        match (index, sub) {
            (object::STATUSWORD, 0) => Ok((u32::from(self.statusword()), 2)),
            (object::POSITION_ACTUAL, 0) => Ok((self.position.round() as i32 as u32, 4)),
            (object::MODES_OF_OPERATION | object::MODES_OF_OPERATION_DISPLAY, 0) => {
                Ok((self.mode as u8 as u32, 1))
            }
            (object::TPDO1_COMM, 2) => Ok((u32::from(self.tpdo_type), 1)),
            (object::RPDO1_COMM, 2) => Ok((u32::from(self.rpdo_type), 1)),
            _ => Err(0x0602_0000),
        }
    }

    /// Handles a frame from the bus; what the drive sends back goes into `out`.
    pub fn handle(&mut self, f: &Frame, out: &mut VecDeque<Frame>) {
        let node = self.spec.node;
        let (function, to) = cob::split(f.id);
        match f.id {
            cob::NMT if f.len == 2 && (f.data[1] == 0 || f.data[1] == node) => {
                self.nmt = match f.data[0] {
                    x if x == Nmt::Start as u8 => NmtState::Operational,
                    x if x == Nmt::Stop as u8 => NmtState::Stopped,
                    x if x == Nmt::PreOperational as u8 => NmtState::PreOperational,
                    _ => {
                        out.push_back(heartbeat(node, NmtState::BootUp));
                        NmtState::PreOperational
                    }
                };
            }
            cob::SYNC if self.nmt == NmtState::Operational => self.on_sync(out),
            _ if function == cob::SDO_RX && to == node => {
                let reply = match Sdo::decode(f.bytes()) {
                    Some(Sdo::Download {
                        index, sub, value, ..
                    }) => match self.write(index, sub, value) {
                        Ok(()) => Sdo::DownloadOk { index, sub },
                        Err(code) => Sdo::Abort { index, sub, code },
                    },
                    Some(Sdo::Upload { index, sub }) => match self.read(index, sub) {
                        Ok((value, size)) => Sdo::UploadOk {
                            index,
                            sub,
                            value,
                            size,
                        },
                        Err(code) => Sdo::Abort { index, sub, code },
                    },
                    _ => Sdo::Abort {
                        index: 0,
                        sub: 0,
                        code: 0x0504_0001,
                    }, // command specifier not valid
                };
                out.push_back(
                    Frame::new(cob::SDO_TX + node as u16, &reply.encode()).expect("8 bytes"),
                );
            }
            _ if function == cob::RPDO1
                && to == node
                && self.nmt == NmtState::Operational
                && f.len == 4 =>
            {
                if self.state == DriveState::OperationEnabled {
                    self.target = f64::from(i32::from_le_bytes([
                        f.data[0], f.data[1], f.data[2], f.data[3],
                    ]));
                }
            }
            _ => {}
        }
    }

    fn on_sync(&mut self, out: &mut VecDeque<Frame>) {
        let dt = self.spec.sync_period_s;
        self.syncs += 1;
        if self.fault_at_sync != 0 && self.syncs >= self.fault_at_sync {
            self.fault_at_sync = 0;
            self.state = DriveState::Fault;
            // EMCY: error code 0x2310 (continuous over-current), error register 0x01.
            out.push_back(
                Frame::new(
                    cob::EMCY + self.spec.node as u16,
                    &[0x10, 0x23, 0x01, 0, 0, 0, 0, 0],
                )
                .expect("8 bytes"),
            );
        }
        if self.state == DriveState::OperationEnabled {
            let want = (self.target - self.position) / self.spec.time_constant_s.max(dt);
            let v = want.clamp(-self.spec.max_speed, self.spec.max_speed);
            self.position += v * dt;
            if (self.target - self.position).abs() > self.spec.following_window {
                self.following_error = true;
                self.state = DriveState::Fault;
                out.push_back(
                    Frame::new(
                        cob::EMCY + self.spec.node as u16,
                        &[0x11, 0x86, 0x01, 0, 0, 0, 0, 0],
                    )
                    .expect("8 bytes"),
                ); // 0x8611: following error
            }
        }
        // A valid TPDO of a synchronous transmission type n (1…240) goes out every n-th SYNC;
        // asynchronous or invalid: not on SYNC.
        if self.tpdo_cob & object::PDO_INVALID == 0
            && (1..=240).contains(&self.tpdo_type)
            && self.syncs % u64::from(self.tpdo_type) == 0
        {
            let mut tpdo = [0u8; 6];
            tpdo[0..2].copy_from_slice(&self.statusword().to_le_bytes());
            tpdo[2..6].copy_from_slice(&(self.position.round() as i32).to_le_bytes());
            out.push_back(Frame::new(cob::TPDO1 + self.spec.node as u16, &tpdo).expect("6 bytes"));
        }
    }

    /// The drive's power-on: its boot-up message (CiA 301 §7.2.8.3.2.2), then pre-operational.
    pub fn boot(&mut self, out: &mut VecDeque<Frame>) {
        self.nmt = NmtState::PreOperational;
        self.since_heartbeat_s = 0.0;
        out.push_back(heartbeat(self.spec.node, NmtState::BootUp));
    }

    /// `dt_s` of the drive's own clock pass: the heartbeat producer (0x1017) runs on it, in
    /// every NMT state (pre-operational and stopped included, CiA 301 §7.2.8.3.2.2), whatever
    /// SYNC does. A late call sends one heartbeat, not a burst.
    pub fn elapse(&mut self, dt_s: f64, out: &mut VecDeque<Frame>) {
        if self.heartbeat_ms == 0 || !(dt_s > 0.0) {
            return;
        }
        let period = f64::from(self.heartbeat_ms) * 1e-3;
        self.since_heartbeat_s += dt_s;
        if self.since_heartbeat_s >= period {
            self.since_heartbeat_s = (self.since_heartbeat_s - period) % period;
            out.push_back(heartbeat(self.spec.node, self.nmt));
        }
    }
}

/// SDO abort: value range of parameter exceeded (CiA 301 Table 22).
pub const ABORT_VALUE_RANGE: u32 = 0x0609_0030;
/// SDO abort: data cannot be transferred or stored because of the present device state.
pub const ABORT_DEVICE_STATE: u32 = 0x0800_0022;

/// A bus with simulated drives on it: what is sent reaches every drive at once; what they
/// answer is received in order. Their clocks run on the time given to [`Bus::at`] (the
/// pipeline's), so a run faster or slower than real time sees the heartbeats it would see in
/// real time.
#[derive(Debug, Default)]
pub struct VirtualBus {
    /// The drives on the bus.
    pub drives: Vec<Cia402Drive>,
    received: VecDeque<Frame>,
    /// The last time given to [`Bus::at`].
    now_s: Option<f64>,
}

impl VirtualBus {
    /// A bus with these drives, just powered on (each has sent its boot-up message).
    pub fn new(mut drives: Vec<Cia402Drive>) -> VirtualBus {
        let mut received = VecDeque::new();
        for d in &mut drives {
            d.boot(&mut received);
        }
        VirtualBus {
            drives,
            received,
            now_s: None,
        }
    }
}

impl Bus for VirtualBus {
    fn send(&mut self, frame: &Frame) -> std::io::Result<()> {
        for d in &mut self.drives {
            d.handle(frame, &mut self.received);
        }
        Ok(())
    }

    fn recv(&mut self) -> Option<Frame> {
        self.received.pop_front()
    }

    fn at(&mut self, now_s: f64) {
        if let Some(before) = self.now_s.replace(now_s) {
            for d in &mut self.drives {
                d.elapse(now_s - before, &mut self.received);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The drive's answer to SDO `request` (CiA 301 expedited transfer).
    fn ask(d: &mut Cia402Drive, request: Sdo) -> Sdo {
        let mut out = VecDeque::new();
        let f = Frame::new(cob::SDO_RX + d.spec.node as u16, &request.encode()).unwrap();
        d.handle(&f, &mut out);
        Sdo::decode(out.pop_front().expect("an answer").bytes()).expect("an SDO")
    }

    fn write(d: &mut Cia402Drive, index: u16, sub: u8, value: u32, size: u8) -> Sdo {
        ask(
            d,
            Sdo::Download {
                index,
                sub,
                value,
                size,
            },
        )
    }

    fn drive() -> Cia402Drive {
        Cia402Drive::new(DriveSpec::for_joint(1, 0.002, 1000.0, 1.0, 0.0))
    }

    #[test]
    fn a_mapping_changes_only_while_its_pdo_is_invalid_as_cia_301_says() {
        let mut d = drive();
        // Valid (the pre-defined connection set): the mapping write is refused.
        assert_eq!(
            write(&mut d, object::TPDO1_MAPPING, 0, 0, 1),
            Sdo::Abort {
                index: object::TPDO1_MAPPING,
                sub: 0,
                code: ABORT_DEVICE_STATE
            }
        );
        // Invalidated (bit 31 of the COB-ID), remapped, validated.
        let cob_id = u32::from(cob::TPDO1) + 1;
        for (index, sub, value, size) in [
            (object::TPDO1_COMM, 1, object::PDO_INVALID | cob_id, 4),
            (object::TPDO1_MAPPING, 0, 0, 1),
            (
                object::TPDO1_MAPPING,
                1,
                object::mapping(object::STATUSWORD, 0, 16),
                4,
            ),
            (object::TPDO1_MAPPING, 0, 1, 1),
            (object::TPDO1_COMM, 1, cob_id, 4),
        ] {
            assert_eq!(
                write(&mut d, index, sub, value, size),
                Sdo::DownloadOk { index, sub }
            );
        }
        assert!(matches!(
            write(&mut d, object::TPDO1_MAPPING, 0, 0, 1),
            Sdo::Abort {
                code: ABORT_DEVICE_STATE,
                ..
            }
        ));
    }

    #[test]
    fn a_mode_it_does_not_have_is_refused_and_the_display_shows_the_mode_it_is_in() {
        let mut d = drive();
        assert!(matches!(
            write(&mut d, object::MODES_OF_OPERATION, 0, 42, 1),
            Sdo::Abort {
                code: ABORT_VALUE_RANGE,
                ..
            }
        ));
        write(&mut d, object::MODES_OF_OPERATION, 0, 8, 1);
        assert!(matches!(
            ask(
                &mut d,
                Sdo::Upload {
                    index: object::MODES_OF_OPERATION_DISPLAY,
                    sub: 0
                }
            ),
            Sdo::UploadOk { value: 8, .. }
        ));
    }

    #[test]
    fn heartbeats_run_on_their_own_timer_in_every_nmt_state_not_on_sync() {
        let mut d = drive();
        let mut out = VecDeque::new();
        d.boot(&mut out);
        assert_eq!(
            out.drain(..).collect::<Vec<_>>(),
            [heartbeat(1, NmtState::BootUp)]
        );
        // 0x1017 = 100 ms, pre-operational: no SYNC at all, 350 ms in 10 ms steps → three
        // heartbeats, state byte 0x7F.
        write(&mut d, object::HEARTBEAT_TIME, 0, 100, 2);
        for _ in 0..35 {
            d.elapse(0.01, &mut out);
        }
        let beats: Vec<Frame> = out.drain(..).collect();
        assert_eq!(beats.len(), 3, "{beats:?}");
        assert!(beats.iter().all(|f| f.id == 0x701 && f.bytes() == [0x7F]));
        // SYNC alone sends none, operational or not.
        d.handle(&crate::nmt(crate::Nmt::Start, 0), &mut out);
        for _ in 0..100 {
            d.handle(&crate::sync(), &mut out);
        }
        assert!(out.iter().all(|f| cob::split(f.id).0 != cob::HEARTBEAT));
        out.clear();
        // Operational (0x05) and stopped (0x04): still on the timer.
        d.elapse(0.06, &mut out);
        d.handle(&crate::nmt(crate::Nmt::Stop, 0), &mut out);
        d.elapse(0.1, &mut out);
        let states: Vec<&[u8]> = out.iter().map(Frame::bytes).collect();
        assert_eq!(states, [&[0x05][..], &[0x04][..]]);
        // A late call (a stalled host) sends one heartbeat, not a burst.
        out.clear();
        d.elapse(1.0, &mut out);
        assert_eq!(out.len(), 1);
    }

    #[test]
    fn an_enable_without_the_state_sequence_is_not_obeyed() {
        let mut d = drive();
        let mut out = VecDeque::new();
        d.handle(&crate::nmt(crate::Nmt::Start, 0), &mut out);
        // 0x0F straight from switch on disabled: CiA 402 has no such transition.
        write(
            &mut d,
            object::CONTROLWORD,
            0,
            u32::from(control::ENABLE_OPERATION),
            2,
        );
        let status = |d: &mut Cia402Drive| match ask(
            d,
            Sdo::Upload {
                index: object::STATUSWORD,
                sub: 0,
            },
        ) {
            Sdo::UploadOk { value, .. } => value,
            other => panic!("{other:?}"),
        };
        assert_eq!(status(&mut d), 0x40, "switch on disabled");
        // A target sent meanwhile is not followed.
        let rpdo = Frame::new(cob::RPDO1 + 1, &5000i32.to_le_bytes()).unwrap();
        d.handle(&rpdo, &mut out);
        d.handle(&crate::sync(), &mut out);
        assert_eq!(d.position, 0.0);
        // The sequence 06 → 07 → 0F: 0x21, 0x23, 0x27.
        let mut seen = Vec::new();
        for cw in [
            control::SHUTDOWN,
            control::SWITCH_ON,
            control::ENABLE_OPERATION,
        ] {
            write(&mut d, object::CONTROLWORD, 0, u32::from(cw), 2);
            seen.push(status(&mut d));
        }
        assert_eq!(seen, [0x21, 0x23, 0x27]);
    }

    #[test]
    fn the_tpdo_goes_out_on_sync_only_with_a_synchronous_transmission_type() {
        let mut d = drive();
        d.handle(&crate::nmt(crate::Nmt::Start, 0), &mut VecDeque::new());
        let tpdos = |d: &mut Cia402Drive| {
            let mut out = VecDeque::new();
            d.handle(&crate::sync(), &mut out);
            out.iter()
                .filter(|f| cob::split(f.id).0 == cob::TPDO1)
                .count()
        };
        assert_eq!(
            tpdos(&mut d),
            0,
            "asynchronous (0xFF) by default: not on SYNC"
        );
        write(&mut d, object::TPDO1_COMM, 2, 2, 1); // every second SYNC
        assert_eq!(tpdos(&mut d) + tpdos(&mut d), 1);
        write(&mut d, object::TPDO1_COMM, 2, 1, 1);
        assert_eq!(tpdos(&mut d), 1);
    }
}
