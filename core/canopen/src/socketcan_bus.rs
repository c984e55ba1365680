//! A SocketCAN interface as a [`Bus`], through the `socketcan` crate (feature `socketcan`):
//! what `canopen_drive` talks through on a robot, and what `pliant-canopen-sim` answers on
//! (a `vcan` interface).

use crate::{Bus, Frame};

/// A non-blocking SocketCAN socket on one interface.
pub struct SocketCanBus(socketcan::CanSocket);

impl SocketCanBus {
    /// Opens `interface` (`can0`, `vcan0`) non-blocking. The error says how to bring the
    /// interface up, at `bitrate` for a real one.
    pub fn open(interface: &str, bitrate: f64) -> Result<SocketCanBus, String> {
        use socketcan::Socket as _;
        let socket = socketcan::CanSocket::open(interface).map_err(|e| format!(
            "cannot open the CAN interface `{interface}`: {e}; is it there and up (`ip link set {interface} up type can bitrate {bitrate}`, or a virtual one: `ip link add dev {interface} type vcan && ip link set up {interface}`)?"
        ))?;
        socket
            .set_nonblocking(true)
            .map_err(|e| format!("cannot make `{interface}` non-blocking: {e}"))?;
        Ok(SocketCanBus(socket))
    }
}

impl Bus for SocketCanBus {
    fn send(&mut self, f: &Frame) -> std::io::Result<()> {
        use socketcan::Socket as _;
        let id = embedded_can::StandardId::new(f.id)
            .ok_or_else(|| std::io::Error::other("not an 11-bit id"))?;
        let frame = <socketcan::CanFrame as embedded_can::Frame>::new(id, f.bytes())
            .ok_or_else(|| std::io::Error::other("more than 8 bytes"))?;
        self.0.write_frame(&frame)
    }

    fn recv(&mut self) -> Option<Frame> {
        use embedded_can::Frame as _;
        use socketcan::Socket as _;
        loop {
            let frame = self.0.read_frame().ok()?;
            // Extended ids and remote frames are not CANopen's: skipped.
            if let embedded_can::Id::Standard(id) = frame.id()
                && !frame.is_remote_frame()
                && let Some(f) = Frame::new(id.as_raw(), frame.data())
            {
                return Some(f);
            }
        }
    }
}
