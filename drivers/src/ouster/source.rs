//! The LiDAR frame sources, with two implementations that share all decoding: the live UDP
//! loop and the pcap replay. Both feed UDP payloads to a [`PacketAssembler`] (Ouster's or
//! Livox's), map the sensor clock to the host clock, and count health, so the same generic
//! test runs on both (`drivers/tests/ouster_source.rs`). Both are [`crate::source::Source`]s
//! like every other driver (items: assembled frames, stamped with their first column's host
//! time); [`LidarSource`] is the older frame-pulling interface the capture decoders still use.
//!
//! Live, only datagrams from the configured sensor address are read
//! ([`UdpLidarSource::accept_only`]): anything else on the port is counted (`foreign`) and
//! dropped unread, so a laptop on the LiDAR network cannot inject a scan.

use super::pcap::UdpPcapReader;
use crate::clock::{ClockConfig, ClockMap, HostClock};
use crate::health::{Health, HealthSnapshot};
use crate::source::{Next, PacketAssembler, Source, Stamped};
use anyhow::{Context, Result};
use std::io::{ErrorKind, Read};
use std::net::{IpAddr, SocketAddr, UdpSocket};
use std::sync::Arc;
use std::time::Duration;

/// A source of assembled LiDAR frames.
pub trait LidarSource {
    type Frame;
    /// The next frame. `Ok(None)`: end of a recording, or, live, no frame within the idle
    /// timeout (silence, or datagrams that finish none: a foreign flood, a sensor whose
    /// packets are refused); call again to keep waiting.
    fn next_frame(&mut self) -> Result<Option<Self::Frame>>;
    fn health(&self) -> HealthSnapshot;
    /// Gives a frame's buffers back so the next frame does not allocate.
    fn recycle(&mut self, _frame: Self::Frame) {}
}

/// Live: one UDP socket on the sensor's lidar port.
pub struct UdpLidarSource<A: PacketAssembler> {
    socket: UdpSocket,
    assembler: A,
    health: Arc<Health>,
    clock: ClockMap,
    host: HostClock,
    buf: Vec<u8>,
    /// Datagrams from any other source address are dropped (`None`: all are read).
    sensor: Option<IpAddr>,
    /// A call returns after this long without a frame, however many datagrams arrive, so the
    /// driver thread sees its stop flag whatever the network sends.
    idle_timeout: Duration,
}

/// Receive buffer asked of the kernel: ~0.5 s of an OS-128 at 2048×10 (the kernel caps it at
/// `net.core.rmem_max`).
const RECV_BUFFER_BYTES: usize = 16 << 20;

impl<A: PacketAssembler> UdpLidarSource<A> {
    pub fn bind(
        addr: SocketAddr,
        assembler: A,
        clock: ClockConfig,
        idle_timeout: Duration,
    ) -> Result<Self> {
        let socket =
            UdpSocket::bind(addr).with_context(|| format!("binding the LiDAR UDP port {addr}"))?;
        Self::from_socket(socket, assembler, clock, idle_timeout)
    }

    pub fn from_socket(
        socket: UdpSocket,
        assembler: A,
        clock: ClockConfig,
        idle_timeout: Duration,
    ) -> Result<Self> {
        socket
            .set_read_timeout(Some(idle_timeout))
            .context("setting the UDP read timeout")?;
        // Best effort: a small buffer only risks drops, which the assembler counts.
        let _ = socket2::SockRef::from(&socket).set_recv_buffer_size(RECV_BUFFER_BYTES);
        Ok(Self {
            socket,
            assembler,
            health: Arc::new(Health::new()),
            clock: ClockMap::new(clock)?,
            host: HostClock::new()?,
            buf: vec![0; 65_536],
            sensor: None,
            idle_timeout,
        })
    }

    /// Reads only datagrams sent from `sensor` (the LiDAR's configured address).
    pub fn accept_only(mut self, sensor: IpAddr) -> Self {
        self.sensor = Some(sensor);
        self
    }

    pub fn local_addr(&self) -> Result<SocketAddr> {
        Ok(self.socket.local_addr()?)
    }

    /// The shared counters (for the runtime's health publisher).
    pub fn health_handle(&self) -> Arc<Health> {
        Arc::clone(&self.health)
    }

    pub fn assembler(&self) -> &A {
        &self.assembler
    }
}

impl<A: PacketAssembler> LidarSource for UdpLidarSource<A> {
    type Frame = A::Frame;

    fn next_frame(&mut self) -> Result<Option<A::Frame>> {
        let deadline = std::time::Instant::now() + self.idle_timeout;
        loop {
            if let Some(mut f) = self.assembler.next_frame() {
                if self.assembler.stamp(&mut f, &mut self.clock) {
                    self.health.add_late(1);
                }
                return Ok(Some(f));
            }
            // Checked on every datagram: a stream that never completes a frame (a flood from
            // another host, a sensor whose packets are all refused) must not hold the thread.
            if std::time::Instant::now() >= deadline {
                return Ok(None);
            }
            match self.socket.recv_from(&mut self.buf) {
                Ok((_, from)) if self.sensor.is_some_and(|ip| ip != from.ip()) => {
                    self.health.add_foreign(1);
                }
                Ok((n, _)) => {
                    let now = self.host.now_ns();
                    self.assembler.push(&self.buf[..n], now);
                    self.health.add(&self.assembler.take_tally());
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    if !self.assembler.has_partial() {
                        return Ok(None);
                    }
                    self.assembler.flush();
                    self.health.add(&self.assembler.take_tally());
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => {
                    self.health.add_device_errors(1);
                    return Err(e).context("receiving from the LiDAR UDP socket");
                }
            }
        }
    }

    fn health(&self) -> HealthSnapshot {
        self.health.snapshot()
    }

    fn recycle(&mut self, frame: A::Frame) {
        self.assembler.recycle(frame);
    }
}

/// Replay: the UDP payloads of a capture, filtered by destination port.
pub struct PcapLidarSource<A: PacketAssembler, R: Read> {
    reader: UdpPcapReader<R>,
    port: Option<u16>,
    assembler: A,
    health: Arc<Health>,
    clock: ClockMap,
    buf: Vec<u8>,
    finished: bool,
}

impl<A: PacketAssembler> PcapLidarSource<A, std::io::BufReader<std::fs::File>> {
    pub fn open(
        path: &std::path::Path,
        port: Option<u16>,
        assembler: A,
        clock: ClockConfig,
    ) -> Result<Self> {
        let file = std::fs::File::open(path)
            .with_context(|| format!("opening capture {}", path.display()))?;
        Self::new(std::io::BufReader::new(file), port, assembler, clock)
            .with_context(|| format!("reading capture {}", path.display()))
    }
}

impl<A: PacketAssembler, R: Read> PcapLidarSource<A, R> {
    /// `port`: keep only datagrams to this UDP port (the lidar port; IMU packets go elsewhere).
    pub fn new(reader: R, port: Option<u16>, assembler: A, clock: ClockConfig) -> Result<Self> {
        Ok(Self {
            reader: UdpPcapReader::new(reader)?,
            port,
            assembler,
            health: Arc::new(Health::new()),
            clock: ClockMap::new(clock)?,
            buf: Vec::with_capacity(65_536),
            finished: false,
        })
    }

    pub fn pcap_stats(&self) -> super::pcap::PcapStats {
        self.reader.stats()
    }

    pub fn assembler(&self) -> &A {
        &self.assembler
    }
}

impl<A: PacketAssembler, R: Read> LidarSource for PcapLidarSource<A, R> {
    type Frame = A::Frame;

    fn next_frame(&mut self) -> Result<Option<A::Frame>> {
        loop {
            if let Some(mut f) = self.assembler.next_frame() {
                if self.assembler.stamp(&mut f, &mut self.clock) {
                    self.health.add_late(1);
                }
                return Ok(Some(f));
            }
            if self.finished {
                return Ok(None);
            }
            match self.reader.next_into(&mut self.buf)? {
                Some(meta) => {
                    if self.port.is_none_or(|p| p == meta.dst.port()) {
                        self.assembler.push(&self.buf, meta.ts_ns);
                        self.health.add(&self.assembler.take_tally());
                    }
                }
                None => {
                    self.finished = true;
                    self.assembler.flush();
                    self.health.add(&self.assembler.take_tally());
                }
            }
        }
    }

    fn health(&self) -> HealthSnapshot {
        self.health.snapshot()
    }

    fn recycle(&mut self, frame: A::Frame) {
        self.assembler.recycle(frame);
    }
}

/// A frame's host time for [`Stamped`]: the first column's, or its first packet's arrival.
fn frame_time<F: FrameTime>(f: &F) -> i64 {
    f.host_time()
}

/// Frames that know their host-clock time.
pub trait FrameTime {
    fn host_time(&self) -> i64;
}

impl FrameTime for super::LidarFrame {
    fn host_time(&self) -> i64 {
        if self.time_ns != 0 {
            self.time_ns
        } else {
            self.host_time_ns
        }
    }
}

impl FrameTime for crate::livox::assembler::LivoxFrame {
    fn host_time(&self) -> i64 {
        if self.time_ns != 0 {
            self.time_ns
        } else {
            self.host_time_ns
        }
    }
}

impl<A: PacketAssembler> Source for UdpLidarSource<A>
where
    A::Frame: FrameTime,
{
    type Item = A::Frame;
    fn next(&mut self) -> Result<Next<A::Frame>> {
        Ok(match LidarSource::next_frame(self)? {
            Some(f) => Next::Item(Stamped {
                t_ns: frame_time(&f),
                value: f,
            }),
            None => Next::Idle,
        })
    }
    fn health(&self) -> &Arc<Health> {
        &self.health
    }
}

impl<A: PacketAssembler, R: Read> Source for PcapLidarSource<A, R>
where
    A::Frame: FrameTime,
{
    type Item = A::Frame;
    fn next(&mut self) -> Result<Next<A::Frame>> {
        Ok(match LidarSource::next_frame(self)? {
            Some(f) => Next::Item(Stamped {
                t_ns: frame_time(&f),
                value: f,
            }),
            None => Next::End,
        })
    }
    fn health(&self) -> &Arc<Health> {
        &self.health
    }
}
