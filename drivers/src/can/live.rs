//! The live wheel source: a SocketCAN raw socket, error frames enabled.
//!
//! Kept small on purpose (this machine has no `vcan` to test it on): open, read one frame with a
//! timeout, hand data frames to [`WheelDecoder`] and error frames to its error accounting.
//! Everything that can be wrong about the bytes is tested through the decoder and the candump
//! source, which share this code path from `classify` on.

use super::candump::{LoggedFrame, classify};
use super::wheels::WheelDecoder;
use crate::clock::{ClockMap, HostClock};
use crate::health::Health;
use crate::source::{Next, Source, Stamped, WheelTicks};
use anyhow::{Context, Result};
use socketcan::{CanAnyFrame, CanFrame, CanSocket, Socket, SocketOptions};
use std::io::ErrorKind;
use std::sync::Arc;
use std::time::Duration;

pub struct SocketCanSource {
    socket: CanSocket,
    decoder: WheelDecoder,
    clock: ClockMap,
    host: HostClock,
    interface: String,
    read_timeout: Duration,
}

impl SocketCanSource {
    pub fn open(
        interface: &str,
        read_timeout: Duration,
        decoder: WheelDecoder,
        clock: ClockMap,
    ) -> Result<Self> {
        let socket = CanSocket::open(interface)
            .with_context(|| format!("opening CAN interface {interface} (is it up? `ip link set {interface} up type can bitrate …`)"))?;
        socket
            .set_error_filter_accept_all()
            .with_context(|| format!("enabling error frames on {interface}"))?;
        socket
            .set_read_timeout(read_timeout)
            .with_context(|| format!("setting the read timeout on {interface}"))?;
        Ok(Self {
            socket,
            decoder,
            clock,
            host: HostClock::new()?,
            interface: interface.to_string(),
            read_timeout,
        })
    }

    pub fn bus_off(&self) -> bool {
        self.decoder.bus_off()
    }
}

impl Source for SocketCanSource {
    type Item = WheelTicks;

    fn next(&mut self) -> Result<Next<WheelTicks>> {
        // A busy bus with none of our frames must not hold the thread past its stop flag.
        let deadline = std::time::Instant::now() + self.read_timeout;
        loop {
            if std::time::Instant::now() >= deadline {
                return Ok(Next::Idle);
            }
            let frame = match self.socket.read_frame() {
                Ok(f) => f,
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    return Ok(Next::Idle);
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => {
                    return Err(e)
                        .with_context(|| format!("reading CAN interface {}", self.interface));
                }
            };
            let t_rx = self.host.now_ns();
            let any: CanAnyFrame = match frame {
                CanFrame::Data(d) => CanAnyFrame::Normal(d),
                CanFrame::Remote(r) => CanAnyFrame::Remote(r),
                CanFrame::Error(e) => CanAnyFrame::Error(e),
            };
            match classify(&any) {
                LoggedFrame::Data { id, extended, data } => {
                    if let Some(value) = self.decoder.data_frame(id, extended, &data) {
                        let t_ns = self.clock.map_arrival(t_rx).host_ns;
                        return Ok(Next::Item(Stamped { t_ns, value }));
                    }
                }
                LoggedFrame::Error { class } => self.decoder.error_frame(class),
                LoggedFrame::Remote => {}
            }
        }
    }

    fn health(&self) -> &Arc<Health> {
        self.decoder.health()
    }
}
