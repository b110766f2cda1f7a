//! Replay of `candump -L` logs: `(1700000000.123456) can0 123#DEADBEEF`, one frame a line,
//! error frames as ids with `CAN_ERR_FLAG` (0x20000000) set. Parsed by `socketcan::dump`.
//!
//! The timestamp candump wrote is when the host received the frame, so it is the stamp here
//! too (through [`ClockMap::map_arrival`]: wheel encoders have no clock of their own).

use super::wheels::WheelDecoder;
use crate::clock::ClockMap;
use crate::health::Health;
use crate::source::{Next, Source, Stamped, WheelTicks};
use anyhow::{Context, Result};
use socketcan::{CanAnyFrame, EmbeddedFrame, Frame};
use std::io::BufRead;
use std::path::Path;
use std::sync::Arc;

/// One frame of a log, as the decoder sees it.
#[derive(Clone, Debug, PartialEq)]
pub enum LoggedFrame {
    Data {
        id: u32,
        extended: bool,
        data: Vec<u8>,
    },
    /// `CAN_ERR_*` class bits.
    Error { class: u32 },
    /// Remote frames carry no data.
    Remote,
}

/// Splits a socketcan frame into what the wheel decoder needs.
pub fn classify(f: &CanAnyFrame) -> LoggedFrame {
    match f {
        CanAnyFrame::Normal(d) => LoggedFrame::Data {
            id: d.raw_id(),
            extended: d.is_extended(),
            data: d.data().to_vec(),
        },
        CanAnyFrame::Fd(d) => LoggedFrame::Data {
            id: d.raw_id(),
            extended: d.is_extended(),
            data: d.data().to_vec(),
        },
        CanAnyFrame::Error(e) => LoggedFrame::Error {
            class: e.error_bits(),
        },
        CanAnyFrame::Remote(_) => LoggedFrame::Remote,
    }
}

/// A [`WheelSource`](crate::source::WheelSource) reading a candump log.
pub struct CandumpSource<R: BufRead> {
    reader: socketcan::dump::Reader<R>,
    decoder: WheelDecoder,
    clock: ClockMap,
    line: u64,
}

impl CandumpSource<std::io::BufReader<std::fs::File>> {
    pub fn open(path: &Path, decoder: WheelDecoder, clock: ClockMap) -> Result<Self> {
        let reader = socketcan::dump::Reader::from_file(path)
            .with_context(|| format!("opening candump log {}", path.display()))?;
        Ok(Self {
            reader,
            decoder,
            clock,
            line: 0,
        })
    }
}

impl<R: std::io::Read> CandumpSource<std::io::BufReader<R>> {
    pub fn from_reader(r: R, decoder: WheelDecoder, clock: ClockMap) -> Self {
        Self {
            reader: socketcan::dump::Reader::from_reader(r),
            decoder,
            clock,
            line: 0,
        }
    }
}

impl<R: BufRead> CandumpSource<R> {
    pub fn bus_off(&self) -> bool {
        self.decoder.bus_off()
    }
}

impl<R: BufRead> Source for CandumpSource<R> {
    type Item = WheelTicks;

    fn next(&mut self) -> Result<Next<WheelTicks>> {
        loop {
            self.line += 1;
            let rec = match self.reader.next_record() {
                Ok(Some(rec)) => rec,
                Ok(None) => return Ok(Next::End),
                // A line that is not UTF-8 (a corrupt log) is consumed by the read: skip it.
                Err(socketcan::dump::ParseError::Io(e))
                    if e.kind() == std::io::ErrorKind::InvalidData =>
                {
                    tracing::debug!(line = self.line, "candump line is not UTF-8: skipped");
                    self.decoder.health().add_bad_frame(1);
                    continue;
                }
                Err(socketcan::dump::ParseError::Io(e)) => {
                    return Err(e)
                        .with_context(|| format!("reading candump log at line {}", self.line));
                }
                Err(e) => {
                    tracing::debug!(line = self.line, "unparseable candump line: {e}");
                    self.decoder.health().add_bad_frame(1);
                    continue;
                }
            };
            let t_ns = i64::try_from(rec.t_us)
                .unwrap_or(i64::MAX / 1000)
                .saturating_mul(1000);
            match classify(&rec.frame) {
                LoggedFrame::Data { id, extended, data } => {
                    if let Some(value) = self.decoder.data_frame(id, extended, &data) {
                        let t_ns = self.clock.map_arrival(t_ns).host_ns;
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
