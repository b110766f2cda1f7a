//! Finding KVH messages in a byte stream, checking their sequence, stamping them.
//!
//! Framing: look for a header (FE 81 FF 55 or 56); when the message is complete, check its CRC.
//! A bad CRC means the header was a false match inside data or the message was hit by noise:
//! count it and search again from the byte after that header, so a real header inside the
//! rejected bytes is not lost. Bytes skipped while searching count as one resync per run.
//!
//! Sequence: 0–127 then 0. A jump from s to s' means (s' − s − 1) mod 128 messages were lost
//! (more than 127 in a row cannot be told apart: format B's timestamp still keeps time right).
//!
//! Validity: the status byte flags each gyro and accelerometer channel valid (bits 0–2, 4–6);
//! a channel flagged invalid, not finite, or beyond the unit's range (`max_rate_deg_s`,
//! `max_accel_g`) is replaced by its last valid value and the sample counted `rejected` (held:
//! the stream keeps its rhythm for the integration, and a short glitch does not turn the
//! heading). With no valid value yet for that channel, the sample is dropped (also `rejected`).
//! The status byte is handed on as the unit sent it, so a consumer can tell a held sample.
//!
//! Time: format B carries the unit's µs counter (wraps every 71.6 min; unwrapped here).
//! Format A has none: its clock is the message count × the configured period, lost messages
//! included. Either sensor time goes through [`ClockMap`] with the arrival time of the chunk.

use super::KvhConfig;
use super::frame::{self, Format, Frame, MAX_LEN};
use crate::clock::ClockMap;
use crate::health::{Health, HealthSnapshot};
use crate::serial::{Chunk, StreamDecoder};
use crate::source::{ImuReading, Stamped};
use anyhow::Result;
use std::collections::VecDeque;
use std::sync::Arc;

pub struct KvhDecoder {
    cfg: KvhConfig,
    clock: ClockMap,
    health: Arc<Health>,
    /// Unconsumed bytes are `buf[start..]`.
    buf: Vec<u8>,
    start: usize,
    searching: bool,
    last_sequence: Option<u8>,
    samples: i64,
    last_timestamp_us: Option<u32>,
    timestamp_us: i64,
    period_ns: f64,
    /// Last valid value of each channel (gyro x y z, accel x y z), for holding.
    held: [Option<f64>; 6],
    max_rate_rad_s: f64,
    max_accel_m_s2: f64,
}

impl KvhDecoder {
    pub fn new(cfg: KvhConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            clock: ClockMap::new(cfg.clock.clone())?,
            period_ns: 1e9 / cfg.rate_hz,
            max_rate_rad_s: cfg.max_rate_deg_s.to_radians(),
            max_accel_m_s2: cfg.max_accel_g * super::G0,
            cfg,
            health: Arc::new(Health::new()),
            buf: Vec::with_capacity(8192),
            start: 0,
            searching: false,
            last_sequence: None,
            samples: 0,
            last_timestamp_us: None,
            timestamp_us: 0,
            held: [None; 6],
        })
    }

    /// Replaces invalid channels by their last valid values. Returns (keep: every channel
    /// has a value, any channel replaced).
    fn screen(&mut self, r: &mut ImuReading) -> (bool, bool) {
        let mut replaced = false;
        for i in 0..6 {
            let (v, limit) = if i < 3 {
                (&mut r.gyro_rad_s[i], self.max_rate_rad_s)
            } else {
                (&mut r.accel_m_s2[i - 3], self.max_accel_m_s2)
            };
            let bit = if i < 3 { i } else { i + 1 };
            let valid = r.status & (1 << bit) != 0 && v.is_finite() && v.abs() <= limit;
            if valid {
                self.held[i] = Some(*v);
                continue;
            }
            replaced = true;
            match self.held[i] {
                Some(h) => *v = h,
                None => return (false, true),
            }
        }
        (true, replaced)
    }

    /// Sensor time of this frame, ns, after updating the sequence bookkeeping.
    fn sensor_time_ns(&mut self, f: &Frame, tally: &mut HealthSnapshot) -> i64 {
        let lost = match self.last_sequence {
            Some(prev) => i64::from(f.sequence.wrapping_sub(prev).wrapping_sub(1) & 0x7F),
            None => 0,
        };
        tally.gaps += lost as u64;
        if self.last_sequence.is_some() {
            self.samples += 1 + lost;
        }
        self.last_sequence = Some(f.sequence);
        match f.timestamp_us {
            Some(ts) => {
                if let Some(prev) = self.last_timestamp_us {
                    self.timestamp_us += i64::from(ts.wrapping_sub(prev));
                } else {
                    self.timestamp_us = i64::from(ts);
                }
                self.last_timestamp_us = Some(ts);
                self.timestamp_us.saturating_mul(1000)
            }
            None => (self.samples as f64 * self.period_ns).round() as i64,
        }
    }

    fn sample(&self, f: &Frame) -> ImuReading {
        ImuReading {
            gyro_rad_s: f.rotation.map(|r| self.cfg.rotation_to_rad_s(r)),
            accel_m_s2: f.linear.map(|l| self.cfg.linear_to_m_s2(l)),
            temperature_c: self.cfg.temperature_to_c(f.temperature_raw),
            status: f.status,
            sequence: f.sequence,
        }
    }
}

/// Index of the first position in `b` that can begin a header (a full one, or a proper prefix
/// of one at the very end).
fn find_header(b: &[u8]) -> usize {
    let h = frame::HEADER_A;
    let mut i = 0;
    while i < b.len() {
        if b[i] == h[0] {
            let rest = &b[i..];
            let k = rest.len().min(4);
            let prefix_ok = rest[..k.min(3)] == h[..k.min(3)];
            let fourth_ok = k < 4 || rest[3] == 0x55 || rest[3] == 0x56;
            if prefix_ok && fourth_ok {
                return i;
            }
        }
        i += 1;
    }
    b.len()
}

impl StreamDecoder for KvhDecoder {
    type Item = ImuReading;

    fn push(&mut self, bytes: &[u8], rx: Chunk, out: &mut VecDeque<Stamped<ImuReading>>) {
        if self.start > 0 && self.start * 2 > self.buf.len() {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
        let mut tally = HealthSnapshot::default();
        loop {
            let skip = find_header(&self.buf[self.start..]);
            if skip > 0 {
                if !self.searching {
                    tally.resyncs += 1;
                    self.searching = true;
                }
                self.start += skip;
            }
            let avail = &self.buf[self.start..];
            if avail.len() < 4 {
                break;
            }
            let Some(format) = Format::from_header(avail) else {
                break; // unreachable by find_header's contract; stop rather than spin
            };
            if avail.len() < format.message_len() {
                break;
            }
            match frame::decode(avail) {
                Ok(f) => {
                    self.start += format.message_len();
                    self.searching = false;
                    if f.sequence > 127 || f.status & 0x88 != 0 || format != self.cfg.format {
                        // CRC-valid but impossible per the ICD, or not the configured format.
                        tally.bad_frame += 1;
                        continue;
                    }
                    let sensor_ns = self.sensor_time_ns(&f, &mut tally);
                    let m = if rx.live {
                        self.clock.map(sensor_ns, rx.host_rx_ns)
                    } else {
                        self.clock.map_replay(sensor_ns, rx.host_rx_ns)
                    };
                    tally.late += u64::from(m.late);
                    let mut value = self.sample(&f);
                    let (keep, replaced) = self.screen(&mut value);
                    tally.rejected += u64::from(replaced);
                    if !keep {
                        continue;
                    }
                    tally.frames_good += 1;
                    out.push_back(Stamped {
                        t_ns: m.host_ns,
                        value,
                    });
                }
                Err(_) => {
                    tally.bad_crc += 1;
                    self.start += 1;
                    // The search that follows is part of recovering from this bad message.
                    self.searching = true;
                    tally.resyncs += 1;
                }
            }
        }
        // Garbage without any header must not grow the buffer: keep at most a message's worth.
        let avail = self.buf.len() - self.start;
        if avail > 4 * MAX_LEN {
            self.start = self.buf.len() - MAX_LEN;
        }
        self.health.add(&tally);
    }

    fn finish(&mut self, _out: &mut VecDeque<Stamped<ImuReading>>) {
        if self.buf.len() > self.start {
            self.health.add_bad_frame(1); // a truncated last message
            self.start = self.buf.len();
        }
    }

    fn health(&self) -> &Arc<Health> {
        &self.health
    }
}

/// Builds the bytes a KVH unit configured as `cfg` sends for given measurements: for the
/// simulator's serial path and for round-trip tests.
pub struct KvhEncoder {
    cfg: KvhConfig,
    sequence: u8,
    timestamp_us: u32,
}

impl KvhEncoder {
    pub fn new(cfg: KvhConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            sequence: 0,
            timestamp_us: 0,
        })
    }

    /// Encodes the next message into `out`, returns its length. The sequence counter and the
    /// format B timestamp advance by one period per call.
    pub fn encode(&mut self, s: &ImuReading, out: &mut [u8; MAX_LEN]) -> usize {
        let f = Frame {
            format: self.cfg.format,
            rotation: s.gyro_rad_s.map(|w| self.cfg.rad_s_to_rotation(w)),
            linear: s.accel_m_s2.map(|a| self.cfg.m_s2_to_linear(a)),
            timestamp_us: Some(self.timestamp_us),
            status: s.status,
            sequence: self.sequence,
            temperature_raw: self.cfg.c_to_temperature(s.temperature_c),
        };
        self.sequence = (self.sequence + 1) & 0x7F;
        self.timestamp_us = self
            .timestamp_us
            .wrapping_add((1e6 / self.cfg.rate_hz).round() as u32);
        frame::encode(&f, out)
    }

    /// Skips `n` messages (the simulator's way of making the line drop some).
    pub fn skip(&mut self, n: u32) {
        self.sequence = ((u32::from(self.sequence) + n) & 0x7F) as u8;
        let dt = (1e6 / self.cfg.rate_hz).round() as u32;
        self.timestamp_us = self.timestamp_us.wrapping_add(dt.wrapping_mul(n));
    }
}

#[cfg(test)]
mod tests {
    use super::super::{LinearFormat, RotationFormat};
    use super::*;

    fn sample(k: usize) -> ImuReading {
        let k = k as f64;
        ImuReading {
            gyro_rad_s: [1e-3 * k, -2e-3, 7.292115e-5],
            accel_m_s2: [0.01, -0.02 * k, 9.80],
            temperature_c: 41.0,
            status: 0x77,
            sequence: 0,
        }
    }

    /// Feeds each piece at its arrival time, split mid-message so frames straddle reads.
    fn decode_all(
        cfg: &KvhConfig,
        pieces: &[(Vec<u8>, i64)],
    ) -> (Vec<Stamped<ImuReading>>, HealthSnapshot) {
        let mut d = KvhDecoder::new(cfg.clone()).expect("valid config");
        let mut out = VecDeque::new();
        for (bytes, t) in pieces {
            let (a, b) = bytes.split_at(bytes.len().min(17));
            let rx = Chunk {
                len: bytes.len(),
                host_rx_ns: *t,
                live: true,
            };
            d.push(a, rx, &mut out);
            d.push(b, rx, &mut out);
        }
        d.finish(&mut out);
        (out.into_iter().collect(), d.health().snapshot())
    }

    #[test]
    fn round_trip_through_garbage_with_gaps_and_a_corrupt_message() {
        for (format, rotation, linear) in [
            (
                Format::A,
                RotationFormat::Delta,
                LinearFormat::AccelerationG,
            ),
            (
                Format::B,
                RotationFormat::Rate,
                LinearFormat::DeltaVelocityMps,
            ),
            (
                Format::A,
                RotationFormat::Rate,
                LinearFormat::DeltaVelocityFps,
            ),
        ] {
            let cfg = KvhConfig {
                format,
                rotation,
                linear,
                rate_hz: 200.0,
                ..KvhConfig::default()
            };
            let mut enc = KvhEncoder::new(cfg.clone()).expect("valid");
            // Garbage with a false header start, then messages arriving 1 ms after their
            // sample instant (5 ms apart; the sensor's clock 20 ppm fast).
            let t0 = 1_700_000_000_000_000_000i64;
            let mut pieces = vec![(vec![0xFE, 0x81, 0x12, 0x00, 0xFE], t0)];
            let mut buf = [0u8; MAX_LEN];
            let mut kept = Vec::new();
            let mut slot = 0i64;
            for k in 0..300usize {
                if k == 100 {
                    enc.skip(5); // 5 lost messages
                    slot += 5;
                }
                slot += 1;
                let t_rx = t0 + (slot as f64 * 5e6 * (1.0 - 20e-6)) as i64 + 1_000_000;
                let n = enc.encode(&sample(k), &mut buf);
                let mut msg = buf[..n].to_vec();
                if k == 200 {
                    msg[10] ^= 0x40; // noise: CRC must reject it, and it counts as a 1-gap
                } else {
                    kept.push(k);
                }
                pieces.push((msg, t_rx));
            }
            let (got, h) = decode_all(&cfg, &pieces);
            assert_eq!(got.len(), 299, "{format:?}");
            assert_eq!(h.frames_good, 299);
            assert_eq!(h.bad_crc, 1);
            assert_eq!(h.gaps, 5 + 1);
            assert_eq!(h.resyncs, 2, "leading garbage + the corrupt message");
            for (s, &k) in got.iter().zip(&kept) {
                let want = sample(k);
                for i in 0..3 {
                    let tol_g = 1e-6 * want.gyro_rad_s[i].abs().max(1e-4);
                    assert!((s.value.gyro_rad_s[i] - want.gyro_rad_s[i]).abs() < tol_g);
                    let tol_a = 1e-6 * want.accel_m_s2[i].abs().max(1e-2);
                    assert!((s.value.accel_m_s2[i] - want.accel_m_s2[i]).abs() < tol_a);
                }
                assert_eq!(s.value.temperature_c, 41.0);
            }
            // Sample times: 5 ms apart, and 6 periods across the skip at k=100.
            let dt = got[100].t_ns - got[99].t_ns;
            assert!(
                (dt - 30_000_000).abs() < 2_000_000,
                "{format:?} dt across gap {dt}"
            );
        }
    }

    #[test]
    fn garbage_never_grows_the_buffer() {
        let mut d = KvhDecoder::new(KvhConfig::default()).expect("valid");
        let mut out = VecDeque::new();
        let junk = [0xFEu8; 1000];
        for _ in 0..100 {
            let rx = Chunk {
                len: junk.len(),
                host_rx_ns: 0,
                live: true,
            };
            d.push(&junk, rx, &mut out);
        }
        assert!(d.buf.len() - d.start <= 4 * MAX_LEN);
        assert!(out.is_empty());
        assert_eq!(d.health().snapshot().resyncs, 1);
    }
}
