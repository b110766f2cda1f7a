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
        Ok(Self {
            port,
            clock: HostClock::new()?,
            path: cfg.path.clone(),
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
        loop {
            if let Some(item) = self.pending.pop_front() {
                return Ok(Next::Item(item));
            }
            if self.ended {
                return Ok(Next::End);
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
        let data = vec![0u8; 100];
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
