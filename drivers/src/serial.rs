//! Byte streams from a serial line, live or replayed, and the one adapter that turns any
//! streaming decoder into a [`Source`].
//!
//! * [`LiveSerial`]: a real tty through `serialport`, raw 8N1, each chunk stamped with the host
//!   monotonic clock when `read` returned.
//! * [`ReplayBytes`]: a recorded byte file (or any `Read`). Chunks are stamped as if the bytes
//!   came down a line at `baud` (10 bit times per byte, 8N1), so a replay has the same timing
//!   shape as the live line and is deterministic.
//! * [`StreamSource`]: pulls chunks from a [`ByteSource`] through a [`StreamDecoder`] (KVH,
//!   NMEA, tag lines, DWM1001 TLV) and hands out decoded items one by one.

use crate::clock::HostClock;
use crate::health::Health;
use crate::source::{Next, Source, Stamped};
use anyhow::{Context, Result};
use serde::Deserialize;
use std::collections::VecDeque;
use std::io::{ErrorKind, Read};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// Bytes that arrived together.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Chunk {
    pub len: usize,
    /// Host time the last byte of the chunk was there, ns.
    pub host_rx_ns: i64,
    /// True when `host_rx_ns` was measured; false for a replay, whose times are only the
    /// line-rate estimate (decoders with a sensor clock then follow that clock instead).
    pub live: bool,
}

/// A byte stream. `Ok(None)` is the end of the stream; a chunk of length 0 means nothing
/// arrived within the read timeout.
pub trait ByteSource {
    fn read_chunk(&mut self, buf: &mut [u8]) -> Result<Option<Chunk>>;
}

/// `[serial]` settings of one device.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SerialConfig {
    /// Device path, e.g. `/dev/ttyUSB0`.
    pub path: String,
    /// Line rate, bit/s (KVH 1750 default 921600).
    pub baud: u32,
    /// How long a read waits before reporting [`Next::Idle`], ms.
    #[serde(default = "default_read_timeout_ms")]
    pub read_timeout_ms: u64,
}

fn default_read_timeout_ms() -> u64 {
    100
}

/// A real serial port (or pseudo-terminal), raw mode.
pub struct LiveSerial {
    port: serialport::TTYPort,
    clock: HostClock,
    path: String,
    /// The device number the path named when opened: when the path goes or names another
    /// device (the adapter was unplugged and another took its name), this port is dead.
    rdev: Option<u64>,
}

impl LiveSerial {
    pub fn open(cfg: &SerialConfig) -> Result<Self> {
        let port = serialport::new(&cfg.path, cfg.baud)
            .timeout(Duration::from_millis(cfg.read_timeout_ms))
            .open_native()
            .with_context(|| {
                format!(
                    "opening serial port {} at {} baud (does it exist, and may this user open it?)",
                    cfg.path, cfg.baud
                )
            })?;
        // Bytes the kernel kept from before this open (a pty, a USB adapter's buffer) have no
        // arrival time worth the name: stamped now they would be off by as long as they
        // waited. The stream starts at the open.
        let _ = serialport::SerialPort::clear(&port, serialport::ClearBuffer::Input);
        Ok(Self {
            port,
            clock: HostClock::new()?,
            path: cfg.path.clone(),
            rdev: device_number(&cfg.path),
        })
    }

    /// For commands to the device (KVH configuration, the DWM1001 `dwm_loc_get` request).
    pub fn write_all(&mut self, bytes: &[u8]) -> Result<()> {
        use std::io::Write;
        self.port
            .write_all(bytes)
            .with_context(|| format!("writing {} bytes to {}", bytes.len(), self.path))
    }
}

impl ByteSource for LiveSerial {
    fn read_chunk(&mut self, buf: &mut [u8]) -> Result<Option<Chunk>> {
        loop {
            match self.port.read(buf) {
                Ok(0) => return Ok(None),
                Ok(len) => {
                    return Ok(Some(Chunk {
                        len,
                        host_rx_ns: self.clock.now_ns(),
                        live: true,
                    }));
                }
                Err(e) if e.kind() == ErrorKind::TimedOut || e.kind() == ErrorKind::WouldBlock => {
                    if device_number(&self.path) != self.rdev {
                        anyhow::bail!("serial port {} is gone", self.path);
                    }
                    return Ok(Some(Chunk {
                        len: 0,
                        host_rx_ns: self.clock.now_ns(),
                        live: true,
                    }));
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => {
                    return Err(e).with_context(|| format!("reading serial port {}", self.path));
                }
            }
        }
    }
}

/// The device number (`st_rdev`) a path names now, following symlinks.
fn device_number(path: &str) -> Option<u64> {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(path).ok().map(|m| m.rdev())
}

/// Recorded bytes replayed with the timing of a serial line.
pub struct ReplayBytes<R> {
    reader: R,
    t0_ns: i64,
    baud: u32,
    bytes_so_far: u64,
    /// Bytes per chunk: a UART FIFO's worth, so frames straddle chunk borders as they do live.
    chunk: usize,
}

impl ReplayBytes<std::io::BufReader<std::fs::File>> {
    pub fn open(path: &Path, t0_ns: i64, baud: u32) -> Result<Self> {
        let f = std::fs::File::open(path)
            .with_context(|| format!("opening recorded bytes {}", path.display()))?;
        Self::new(std::io::BufReader::new(f), t0_ns, baud)
    }
}

impl<R: Read> ReplayBytes<R> {
    pub fn new(reader: R, t0_ns: i64, baud: u32) -> Result<Self> {
        anyhow::ensure!(baud > 0, "replay baud must be > 0");
        Ok(Self {
            reader,
            t0_ns,
            baud,
            bytes_so_far: 0,
            chunk: 64,
        })
    }
}

impl<R: Read> ByteSource for ReplayBytes<R> {
    fn read_chunk(&mut self, buf: &mut [u8]) -> Result<Option<Chunk>> {
        let want = buf.len().min(self.chunk);
        let len = loop {
            match self.reader.read(&mut buf[..want]) {
                Ok(n) => break n,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(e).context("reading recorded bytes"),
            }
        };
        if len == 0 {
            return Ok(None);
        }
        self.bytes_so_far += len as u64;
        let elapsed = (u128::from(self.bytes_so_far) * 10_000_000_000) / u128::from(self.baud);
        Ok(Some(Chunk {
            len,
            host_rx_ns: self
                .t0_ns
                .saturating_add(i64::try_from(elapsed).unwrap_or(i64::MAX)),
            live: false,
        }))
    }
}

/// A decoder of a byte stream: pure, keeps its own framing state, never fails on bad bytes
/// (it counts them in its [`Health`]).
pub trait StreamDecoder {
    type Item;
    /// Consumes `bytes` that arrived together, appending decoded items to `out`.
    fn push(&mut self, bytes: &[u8], rx: Chunk, out: &mut VecDeque<Stamped<Self::Item>>);
    /// The stream ended: flush what is complete, count what is not.
    fn finish(&mut self, _out: &mut VecDeque<Stamped<Self::Item>>) {}
    fn health(&self) -> &Arc<Health>;
}

/// Splits a byte stream into `$…` lines (NMEA 0183 and the tag line protocol).
///
/// A line starts at `$` and ends at LF (a CR before it is dropped). Bytes outside a line are
/// skipped and counted as one resync per run; a `$` inside a line cuts the old one short (bad
/// frame); a line longer than `max_len` is dropped (bad frame). Allocation-free after `new`.
pub struct LineFramer {
    line: Vec<u8>,
    max_len: usize,
    in_line: bool,
    skipping: bool,
}

impl LineFramer {
    pub fn new(max_len: usize) -> Self {
        Self {
            line: Vec::with_capacity(max_len),
            max_len,
            in_line: false,
            skipping: false,
        }
    }

    /// Feeds bytes; calls `on_line` with each complete line (from `$`, without CR LF).
    pub fn feed(
        &mut self,
        bytes: &[u8],
        tally: &mut crate::health::HealthSnapshot,
        mut on_line: impl FnMut(&[u8], &mut crate::health::HealthSnapshot),
    ) {
        for &b in bytes {
            if b == b'$' {
                if self.in_line {
                    tally.bad_frame += 1;
                }
                self.line.clear();
                self.line.push(b);
                self.in_line = true;
                self.skipping = false;
            } else if !self.in_line {
                if !self.skipping && b != b'\n' && b != b'\r' {
                    self.skipping = true;
                    tally.resyncs += 1;
                }
            } else if b == b'\n' {
                self.in_line = false;
                let end = if self.line.last() == Some(&b'\r') {
                    self.line.len() - 1
                } else {
                    self.line.len()
                };
                on_line(&self.line[..end], tally);
            } else if self.line.len() >= self.max_len {
                self.in_line = false;
                tally.bad_frame += 1;
            } else {
                self.line.push(b);
            }
        }
    }

    /// The stream ended: a line without its LF is handed on if it is there.
    pub fn finish(
        &mut self,
        tally: &mut crate::health::HealthSnapshot,
        mut on_line: impl FnMut(&[u8], &mut crate::health::HealthSnapshot),
    ) {
        if self.in_line {
            self.in_line = false;
            on_line(&self.line, tally);
        }
    }
}

/// The checksum of NMEA 0183 (and of the tag line protocol): XOR of the bytes between `$`
/// and `*`.
pub fn nmea_checksum(body: &[u8]) -> u8 {
    body.iter().fold(0u8, |a, &b| a ^ b)
}

/// A pseudo-terminal pair: a real tty whose slave end a driver opens like a device, and whose
/// master end a simulator (or a test) writes the device's bytes into.
pub struct PtyPair {
    pub master: std::fs::File,
    /// Held open so the slave side stays valid while nobody else has it open.
    _slave: std::os::fd::OwnedFd,
    pub slave_path: std::path::PathBuf,
}

impl PtyPair {
    pub fn open() -> Result<Self> {
        use std::os::fd::AsFd;
        let pty = nix::pty::openpty(None, None).context("openpty")?;
        // openpty(3) leaves the descriptors inheritable: a child process (a daemon the test
        // starts) would hold the master open, and closing it here would not hang up the line.
        for fd in [pty.master.as_fd(), pty.slave.as_fd()] {
            nix::fcntl::fcntl(
                fd,
                nix::fcntl::FcntlArg::F_SETFD(nix::fcntl::FdFlag::FD_CLOEXEC),
            )
            .context("FD_CLOEXEC on the pty")?;
        }
        let slave_path = nix::unistd::ttyname(pty.slave.as_fd()).context("ttyname of pty slave")?;
        Ok(Self {
            master: std::fs::File::from(pty.master),
            _slave: pty.slave,
            slave_path,
        })
    }
}

/// A [`Source`] made of a byte stream and a decoder.
pub struct StreamSource<D: StreamDecoder, B> {
    decoder: D,
    bytes: B,
    buf: Box<[u8]>,
    pending: VecDeque<Stamped<D::Item>>,
    ended: bool,
}

impl<D: StreamDecoder, B: ByteSource> StreamSource<D, B> {
    pub fn new(decoder: D, bytes: B) -> Self {
        Self {
            decoder,
            bytes,
            buf: vec![0u8; 4096].into_boxed_slice(),
            pending: VecDeque::with_capacity(64),
            ended: false,
        }
    }

    pub fn decoder(&self) -> &D {
        &self.decoder
    }

    pub fn bytes_mut(&mut self) -> &mut B {
        &mut self.bytes
    }
}

impl<D: StreamDecoder, B: ByteSource> Source for StreamSource<D, B> {
    type Item = D::Item;

    fn next(&mut self) -> Result<Next<D::Item>> {
        // Bytes that never make a message (line noise, a wrong baud rate) must not hold the
        // thread past its stop flag: after this long without an item, report idle.
        const IDLE_AFTER: std::time::Duration = std::time::Duration::from_millis(100);
        let deadline = std::time::Instant::now() + IDLE_AFTER;
        loop {
            if let Some(item) = self.pending.pop_front() {
                return Ok(Next::Item(item));
            }
            if self.ended {
                return Ok(Next::End);
            }
            if std::time::Instant::now() >= deadline {
                return Ok(Next::Idle);
            }
            match self.bytes.read_chunk(&mut self.buf)? {
                None => {
                    self.ended = true;
                    self.decoder.finish(&mut self.pending);
                }
                Some(Chunk { len: 0, .. }) => return Ok(Next::Idle),
                Some(c) => {
                    let n = c.len.min(self.buf.len());
                    self.decoder.push(&self.buf[..n], c, &mut self.pending);
                }
            }
        }
    }

    fn health(&self) -> &Arc<Health> {
        self.decoder.health()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replay_stamps_follow_the_line_rate() {
        let data = [0u8; 100];
        let mut r = ReplayBytes::new(&data[..], 1_000, 115_200).expect("baud > 0");
        let mut buf = [0u8; 4096];
        let c1 = r.read_chunk(&mut buf).expect("read").expect("not at end");
        assert_eq!(c1.len, 64);
        // 64 bytes × 10 bits at 115200 bit/s = 5.5556 ms.
        assert_eq!(c1.host_rx_ns, 1_000 + 5_555_555);
        assert!(!c1.live);
        let c2 = r.read_chunk(&mut buf).expect("read").expect("not at end");
        assert_eq!(c2.len, 36);
        assert_eq!(c2.host_rx_ns, 1_000 + 8_680_555);
        assert_eq!(r.read_chunk(&mut buf).expect("read"), None);
    }
}
