//! NMEA 0183 byte stream → one [`GnssFix`] per epoch.
//!
//! Lines start at `$` and end at LF; anything else (a `#` comment in a log, binary noise of a
//! receiver also speaking UBX) is skipped and counted as a resync. A line longer than 128 bytes
//! cannot be NMEA (the standard's limit is 82) and is dropped as a bad frame.
//!
//! Epochs: with `epoch_end = "GGA"` (say) the fix is handed on when that sentence arrives: the
//! lowest latency, for a receiver whose sentence order is known. Without it, an epoch ends when
//! a sentence with a new time of day arrives, one sentence later but right for any receiver.
//!
//! Stamps: live, the fix's UTC is a sensor clock mapped to the host clock by [`ClockMap`].
//! Replayed, the fix's UTC is the stamp (GNSS time is the best clock there is); an epoch
//! without a date yet gets the line-rate arrival estimate.

use super::epoch::{NmeaState, Sentence, SentenceError};
use crate::clock::{ClockConfig, ClockMap};
use crate::health::{Health, HealthSnapshot};
use crate::serial::{Chunk, StreamDecoder};
use crate::source::{GnssFix, Stamped};
use anyhow::Result;
use serde::Deserialize;
use std::collections::VecDeque;
use std::sync::Arc;

const MAX_LINE: usize = 128;

/// `[gnss]` section.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GnssConfig {
    /// Sentence type (without talker, e.g. "GGA", "GBS") that closes each epoch.
    pub epoch_end: Option<String>,
    pub clock: ClockConfig,
}

pub struct NmeaDecoder {
    state: NmeaState,
    epoch_end: Option<[u8; 3]>,
    clock: ClockMap,
    health: Arc<Health>,
    line: Vec<u8>,
    in_line: bool,
    skipping: bool,
    /// The current epoch had a fix sentence not yet handed on.
    dirty: bool,
    last_rx: Chunk,
}

impl NmeaDecoder {
    pub fn new(cfg: GnssConfig) -> Result<Self> {
        let epoch_end = match &cfg.epoch_end {
            None => None,
            Some(s) => {
                let b = s.as_bytes();
                anyhow::ensure!(
                    b.len() == 3 && b.iter().all(u8::is_ascii_uppercase),
                    "gnss.epoch_end must be a 3-letter sentence type such as \"GGA\", got {s:?}"
                );
                Some([b[0], b[1], b[2]])
            }
        };
        Ok(Self {
            state: NmeaState::new(),
            epoch_end,
            clock: ClockMap::new(cfg.clock)?,
            health: Arc::new(Health::new()),
            line: Vec::with_capacity(MAX_LINE),
            in_line: false,
            skipping: false,
            dirty: false,
            last_rx: Chunk {
                len: 0,
                host_rx_ns: 0,
                live: false,
            },
        })
    }

    fn emit(
        &mut self,
        fix: GnssFix,
        out: &mut VecDeque<Stamped<GnssFix>>,
        tally: &mut HealthSnapshot,
    ) {
        let rx = self.last_rx;
        let t_ns = match (fix.utc_ns, rx.live) {
            (Some(utc), true) => {
                let m = self.clock.map(utc, rx.host_rx_ns);
                tally.late += u64::from(m.late);
                m.host_ns
            }
            (Some(utc), false) => utc,
            (None, _) => self.clock.map_arrival(rx.host_rx_ns).host_ns,
        };
        out.push_back(Stamped { t_ns, value: fix });
        self.dirty = false;
    }

    fn sentence(&mut self, out: &mut VecDeque<Stamped<GnssFix>>, tally: &mut HealthSnapshot) {
        let Ok(text) = std::str::from_utf8(&self.line) else {
            tally.bad_frame += 1;
            return;
        };
        let before = self.state.fix();
        let tod_before = self.state.time_of_day();
        // The sentence type sits after the 2-letter talker: "$GPGGA" → "GGA".
        let kind: Option<[u8; 3]> = self.line.get(3..6).map(|k| [k[0], k[1], k[2]]);
        match self.state.feed(text) {
            Ok(Sentence::Fix) => {
                tally.frames_good += 1;
                let new_epoch = tod_before.is_some() && self.state.time_of_day() != tod_before;
                if self.epoch_end.is_none() && new_epoch && self.dirty {
                    self.emit(before, out, tally);
                }
                self.dirty = true;
                if self.epoch_end.is_some() && kind == self.epoch_end {
                    let fix = self.state.fix();
                    self.emit(fix, out, tally);
                }
            }
            Ok(Sentence::Other) => tally.frames_good += 1,
            Err(SentenceError::Checksum) => tally.bad_crc += 1,
            Err(SentenceError::Malformed(_)) => tally.bad_frame += 1,
        }
    }
}

impl StreamDecoder for NmeaDecoder {
    type Item = GnssFix;

    fn push(&mut self, bytes: &[u8], rx: Chunk, out: &mut VecDeque<Stamped<GnssFix>>) {
        self.last_rx = rx;
        let mut tally = HealthSnapshot::default();
        for &b in bytes {
            if b == b'$' {
                if self.in_line {
                    tally.bad_frame += 1; // a sentence cut short by the next one
                }
                self.line.clear();
                self.line.push(b);
                self.in_line = true;
                self.skipping = false;
                continue;
            }
            if !self.in_line {
                if !self.skipping && b != b'\n' && b != b'\r' {
                    self.skipping = true;
                    tally.resyncs += 1;
                }
                continue;
            }
            if b == b'\n' {
                self.in_line = false;
                self.sentence(out, &mut tally);
                continue;
            }
            if self.line.len() >= MAX_LINE {
                self.in_line = false;
                tally.bad_frame += 1;
                continue;
            }
            self.line.push(b);
        }
        self.health.add(&tally);
    }

    fn finish(&mut self, out: &mut VecDeque<Stamped<GnssFix>>) {
        let mut tally = HealthSnapshot::default();
        if self.in_line {
            self.in_line = false;
            self.sentence(out, &mut tally);
        }
        if self.dirty && self.epoch_end.is_none() {
            let fix = self.state.fix();
            self.emit(fix, out, &mut tally);
        }
        self.health.add(&tally);
    }

    fn health(&self) -> &Arc<Health> {
        &self.health
    }
}
