//! A live Livox HAP: the control handshake, then its point packets over UDP.
//!
//! A HAP streams only once told where to (the SDK2 parameter configuration, [`HapControl`]).
//! [`HapSource::open`] binds the point port, tells the LiDAR to send its points there (IMU
//! samples off: the vehicle's M-SINS is the IMU) and to sample, and waits for the ACK with the
//! client's retries; it fails if the LiDAR does not answer, and the caller opens again later.
//! From then on it is a [`UdpLidarSource`] that reads only the sensor's address.
//!
//! - Datagrams already queued on the point port when the ACK comes (a HAP still streaming
//!   from an earlier run) are discarded unread: one `resyncs` for the lot, and those from
//!   another sender count as `foreign`. The stream starts at the handshake.
//! - No frame for [`HapSource::silence`]: the LiDAR has stopped streaming (rebooted and back
//!   to its defaults, a cable); `next` fails, so that the caller's new session configures it
//!   again.

use super::assembler::{LivoxAssembler, LivoxFrame};
use super::client::{ControlConfig, HapControl};
use crate::clock::ClockConfig;
use crate::health::Health;
use crate::ouster::source::UdpLidarSource;
use crate::source::{Next, Source};
use anyhow::{Context, Result, bail};
use std::io::ErrorKind;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How long a read waits before the source reports idle (and hands on a partial frame).
const IDLE: Duration = Duration::from_millis(100);

/// One HAP on the network.
#[derive(Clone, Debug, PartialEq)]
pub struct HapConfig {
    /// Local address the points come to, e.g. `0.0.0.0:57000`. Its IP is the host address
    /// the HAP is told; when unspecified, the address the route to the sensor leaves from.
    pub address: SocketAddr,
    pub sensor: Ipv4Addr,
    /// The HAP's command port (56000).
    pub command_port: u16,
    /// Frame length, ns (100 ms at 10 Hz).
    pub period_ns: u64,
    pub ack_timeout_ms: u64,
    pub attempts: u32,
}

pub struct HapSource {
    udp: UdpLidarSource<LivoxAssembler>,
    last_frame: Instant,
    silence: Duration,
}

impl HapSource {
    /// Binds the point port and configures the HAP to stream to it.
    pub fn open(cfg: &HapConfig) -> Result<Self> {
        let socket = UdpSocket::bind(cfg.address)
            .with_context(|| format!("binding the Livox point port {}", cfg.address))?;
        let host = host_ip(cfg.address, cfg.sensor)?;
        let mut control = HapControl::open(&ControlConfig {
            lidar: SocketAddr::from((cfg.sensor, cfg.command_port)),
            bind: SocketAddr::from((host, 0)),
            ack_timeout_ms: cfg.ack_timeout_ms,
            attempts: cfg.attempts,
        })?;
        let port = socket.local_addr().context("the point port")?.port();
        control
            .configure_streaming(host, port, None, true)
            .with_context(|| {
                format!(
                    "configuring the Livox HAP at {} to stream to {host}:{port}",
                    cfg.sensor
                )
            })?;
        let (stale, foreign) = discard_queued(&socket, cfg.sensor)?;
        let udp = UdpLidarSource::from_socket(
            socket,
            LivoxAssembler::new(cfg.period_ns, true),
            ClockConfig::default(),
            IDLE,
        )?
        .accept_only(IpAddr::V4(cfg.sensor));
        let health = udp.health_handle();
        health.add_foreign(foreign);
        if stale > 0 {
            health.add_resyncs(1);
            tracing::info!(
                "Livox {}: {stale} datagrams from before the handshake discarded",
                cfg.sensor
            );
        }
        tracing::info!("Livox {}: streaming to {host}:{port}", cfg.sensor);
        let period = Duration::from_nanos(cfg.period_ns);
        Ok(Self {
            udp,
            last_frame: Instant::now(),
            silence: (3 * period).max(Duration::from_secs(2)),
        })
    }

    /// Without a frame for this long the HAP is taken to have stopped streaming.
    pub fn silence(&self) -> Duration {
        self.silence
    }
}

/// The host IP the HAP should send to: the bound one, or the source address of the route to
/// the sensor when bound to all interfaces (the HAP needs an address, not "any").
fn host_ip(address: SocketAddr, sensor: Ipv4Addr) -> Result<Ipv4Addr> {
    let IpAddr::V4(ip) = address.ip() else {
        bail!("the Livox HAP speaks IPv4: {address} is not an IPv4 address");
    };
    if !ip.is_unspecified() {
        return Ok(ip);
    }
    // connect(2) on UDP sends nothing: it only picks the route and its source address.
    let probe = UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0)).context("probing the route")?;
    probe
        .connect((sensor, 9))
        .with_context(|| format!("no route to the Livox HAP at {sensor}"))?;
    match probe.local_addr().context("probing the route")?.ip() {
        IpAddr::V4(ip) => Ok(ip),
        other => bail!("the route to {sensor} leaves from {other}, not an IPv4 address"),
    }
}

/// Reads away what is queued on `socket`: (datagrams from `sensor`, from anyone else).
fn discard_queued(socket: &UdpSocket, sensor: Ipv4Addr) -> Result<(u64, u64)> {
    socket.set_nonblocking(true).context("the point port")?;
    let mut buf = [0u8; 2048];
    let (mut stale, mut foreign) = (0, 0);
    loop {
        match socket.recv_from(&mut buf) {
            Ok((_, from)) if from.ip() == IpAddr::V4(sensor) => stale += 1,
            Ok(_) => foreign += 1,
            Err(e) if e.kind() == ErrorKind::WouldBlock => break,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(e).context("reading the Livox point port"),
        }
    }
    socket.set_nonblocking(false).context("the point port")?;
    Ok((stale, foreign))
}

impl Source for HapSource {
    type Item = LivoxFrame;

    fn next(&mut self) -> Result<Next<LivoxFrame>> {
        let next = Source::next(&mut self.udp)?;
        match next {
            Next::Item(_) => self.last_frame = Instant::now(),
            Next::Idle if self.last_frame.elapsed() > self.silence => {
                bail!(
                    "no points from the Livox HAP for {:?}: it has stopped streaming",
                    self.silence
                );
            }
            _ => {}
        }
        Ok(next)
    }

    fn health(&self) -> &Arc<Health> {
        Source::health(&self.udp)
    }
}
