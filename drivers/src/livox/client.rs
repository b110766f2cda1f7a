//! The Livox HAP control client: sends the SDK2 command frames of [`super::control`] over UDP
//! and waits for their acknowledgements.
//!
//! Protocol (Livox SDK2 `command_handler.cpp`, HAP communication protocol): the host sends a
//! request to the LiDAR's command port (56000) and the LiDAR answers to the address the request
//! came from with a frame of the same `cmd_id` and `seq_num`, `cmd_type` ACK, `sender_type`
//! LiDAR. We accept an answer only when it decodes (both CRCs), comes from the LiDAR's IP, is
//! an ACK and carries our command and sequence number; anything else is counted and the wait
//! goes on until the timeout. A request without a valid answer is sent again with the same
//! sequence number (so a late ACK of an earlier attempt still counts), up to `attempts` times.

use super::control::{
    CMD_PARAM_CONFIG, CmdType, ControlFrame, HAP_CMD_PORT, ParamAck, Sender, WORK_MODE_NORMAL,
    configure_streaming, parse_param_ack, set_work_mode,
};
use anyhow::Context;
use serde::Deserialize;
use std::io::ErrorKind;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};
use std::time::{Duration, Instant};
use thiserror::Error;

/// `[livox.control]` settings.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    /// The LiDAR's command address, e.g. `192.168.1.100:56000`.
    pub lidar: SocketAddr,
    /// Local address to send from and receive ACKs on, e.g. `192.168.1.5:56000`.
    pub bind: SocketAddr,
    /// How long to wait for each attempt's ACK, ms.
    #[serde(default = "default_timeout_ms")]
    pub ack_timeout_ms: u64,
    /// Attempts per command before giving up.
    #[serde(default = "default_attempts")]
    pub attempts: u32,
}

fn default_timeout_ms() -> u64 {
    500
}
fn default_attempts() -> u32 {
    3
}

impl ControlConfig {
    /// Defaults for a LiDAR at `lidar_ip` on its standard command port.
    pub fn for_lidar(lidar_ip: Ipv4Addr, bind: SocketAddr) -> Self {
        Self {
            lidar: SocketAddr::new(IpAddr::V4(lidar_ip), HAP_CMD_PORT),
            bind,
            ack_timeout_ms: default_timeout_ms(),
            attempts: default_attempts(),
        }
    }
}

/// What went on on the command socket.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ControlStats {
    pub requests: u64,
    /// Sends (first attempts and retries).
    pub sends: u64,
    pub acks: u64,
    /// Attempts whose wait ended without a valid ACK.
    pub timeouts: u64,
    /// Datagrams that did not decode (bad start byte, length, CRC-16 or CRC-32).
    pub bad_frames: u64,
    /// Valid frames that were not our ACK: other sender, other command or sequence number.
    pub stray: u64,
    /// Commands that failed: no ACK after every attempt, or refused by the LiDAR.
    pub failures: u64,
}

#[derive(Debug, Error)]
pub enum ControlFailure {
    #[error(
        "no valid ACK from the LiDAR at {lidar} to command {cmd_id:#06x} after {attempts} attempts of {timeout_ms} ms"
    )]
    NoAck {
        lidar: SocketAddr,
        cmd_id: u16,
        attempts: u32,
        timeout_ms: u64,
    },
    #[error(
        "the LiDAR at {lidar} refused the configuration: return code {ret_code}, key {error_key:#06x}"
    )]
    Refused {
        lidar: SocketAddr,
        ret_code: u8,
        error_key: u16,
    },
    #[error("command socket: {0}")]
    Io(#[from] std::io::Error),
}

pub struct HapControl {
    socket: UdpSocket,
    lidar: SocketAddr,
    timeout: Duration,
    attempts: u32,
    seq: u32,
    stats: ControlStats,
    buf: Box<[u8]>,
}

impl HapControl {
    pub fn open(cfg: &ControlConfig) -> anyhow::Result<Self> {
        anyhow::ensure!(
            cfg.attempts >= 1 && cfg.ack_timeout_ms >= 1,
            "livox control: `attempts` and `ack_timeout_ms` must be at least 1"
        );
        let socket = UdpSocket::bind(cfg.bind)
            .with_context(|| format!("binding the Livox command socket to {}", cfg.bind))?;
        Ok(Self {
            socket,
            lidar: cfg.lidar,
            timeout: Duration::from_millis(cfg.ack_timeout_ms),
            attempts: cfg.attempts,
            seq: 1,
            stats: ControlStats::default(),
            buf: vec![0u8; 1500].into_boxed_slice(),
        })
    }

    pub fn stats(&self) -> ControlStats {
        self.stats
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Tells the LiDAR where to send points (this host's IP and port), the point type, where
    /// to send IMU samples (`None`: not at all), and to start sampling (work mode normal), in
    /// one configuration.
    pub fn configure_streaming(
        &mut self,
        host: Ipv4Addr,
        point_port: u16,
        imu_port: Option<u16>,
        high_resolution: bool,
    ) -> Result<ParamAck, ControlFailure> {
        let seq = self.next_seq();
        let req = configure_streaming(seq, host, point_port, imu_port, high_resolution);
        self.param_config(req)
    }

    /// Starts streaming on a LiDAR already configured (work mode normal).
    pub fn start_streaming(&mut self) -> Result<ParamAck, ControlFailure> {
        let seq = self.next_seq();
        self.param_config(set_work_mode(seq, WORK_MODE_NORMAL))
    }

    fn param_config(&mut self, req: ControlFrame) -> Result<ParamAck, ControlFailure> {
        debug_assert_eq!(req.cmd_id, CMD_PARAM_CONFIG);
        let ack = self.request(&req)?;
        let Ok(parsed) = parse_param_ack(&ack) else {
            // An ACK of our command and sequence number whose data is too short to say
            // whether it worked: as good as none.
            self.stats.bad_frames += 1;
            self.stats.failures += 1;
            return Err(self.no_ack(&req));
        };
        if parsed.ret_code != 0 {
            self.stats.failures += 1;
            return Err(ControlFailure::Refused {
                lidar: self.lidar,
                ret_code: parsed.ret_code,
                error_key: parsed.error_key,
            });
        }
        Ok(parsed)
    }

    /// Sends `req` and returns the LiDAR's ACK to it, retrying on timeout.
    pub fn request(&mut self, req: &ControlFrame) -> Result<ControlFrame, ControlFailure> {
        self.stats.requests += 1;
        let bytes = req.encode();
        for _ in 0..self.attempts {
            self.socket.send_to(&bytes, self.lidar)?;
            self.stats.sends += 1;
            if let Some(ack) = self.await_ack(req)? {
                self.stats.acks += 1;
                return Ok(ack);
            }
            self.stats.timeouts += 1;
            // The caller reports the command's failure; a HAP that is away for hours must
            // not log twice a second.
            tracing::debug!(
                "Livox {}: no ACK to command {:#06x} (seq {}) within {:?}",
                self.lidar,
                req.cmd_id,
                req.seq_num,
                self.timeout
            );
        }
        self.stats.failures += 1;
        Err(self.no_ack(req))
    }

    fn no_ack(&self, req: &ControlFrame) -> ControlFailure {
        ControlFailure::NoAck {
            lidar: self.lidar,
            cmd_id: req.cmd_id,
            attempts: self.attempts,
            timeout_ms: self.timeout.as_millis() as u64,
        }
    }

    /// Reads until our ACK arrives or the attempt's time is up.
    fn await_ack(&mut self, req: &ControlFrame) -> std::io::Result<Option<ControlFrame>> {
        let deadline = Instant::now() + self.timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            self.socket.set_read_timeout(Some(left))?;
            let (n, from) = match self.socket.recv_from(&mut self.buf) {
                Ok(x) => x,
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    return Ok(None);
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                // ICMP port unreachable from an earlier send shows up here on Linux: the
                // LiDAR is not listening (yet). Wait out the attempt as for silence.
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => continue,
                Err(e) => return Err(e),
            };
            match ControlFrame::decode(&self.buf[..n]) {
                Err(e) => {
                    tracing::debug!("Livox {from}: undecodable command frame: {e}");
                    self.stats.bad_frames += 1;
                }
                Ok(f) => {
                    let ours = from.ip() == self.lidar.ip()
                        && f.cmd_type == CmdType::Ack
                        && f.sender == Sender::Lidar
                        && f.cmd_id == req.cmd_id
                        && f.seq_num == req.seq_num;
                    if ours {
                        return Ok(Some(f));
                    }
                    self.stats.stray += 1;
                }
            }
        }
    }

    fn next_seq(&mut self) -> u32 {
        let s = self.seq;
        self.seq = self.seq.wrapping_add(1);
        s
    }
}
