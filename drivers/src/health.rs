//! Per-driver health counters.
//!
//! A driver's I/O thread increments them; any other thread (the runtime's health publisher, a
//! test) reads them with [`Health::snapshot`]. Atomics with `Relaxed` ordering are enough: each
//! counter is independent and monotonic, and nobody synchronises other memory through them.
//! Share one `Health` between threads with `Arc<Health>`.

use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, Ordering};

/// Live counters of one driver. All counters only ever grow.
#[derive(Debug, Default)]
pub struct Health {
    /// Frames (packets, messages, sentences) decoded and handed on.
    pub frames_good: AtomicU64,
    /// Frames whose checksum (CRC, NMEA XOR, …) did not match.
    pub bad_crc: AtomicU64,
    /// Times the decoder lost its framing and skipped bytes to find the next header.
    pub resyncs: AtomicU64,
    /// Frames missing according to the sensor's own sequence counter (sum of the gap lengths).
    pub gaps: AtomicU64,
    /// Frames that arrived later than the clock model allows (see `clock.rs`).
    pub late: AtomicU64,
    /// Other malformed input: wrong length, impossible field value, unknown message.
    pub bad_frame: AtomicU64,
    /// Errors the device or bus reported itself: CAN error frames, bus-off, serial I/O errors.
    pub device_errors: AtomicU64,
    /// Packets from a sender other than the configured sensor (LiDAR UDP), dropped unread.
    pub foreign: AtomicU64,
    /// Times the device went away and was opened again.
    pub reconnects: AtomicU64,
    /// Readings refused as implausible though their checksum was right: flagged invalid by
    /// the sensor, beyond its measuring range, beyond a frame's point cap. Held at the last
    /// valid value or dropped, as the driver documents.
    pub rejected: AtomicU64,
}

/// A copy of the counters at one instant, for logging and publishing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct HealthSnapshot {
    pub frames_good: u64,
    pub bad_crc: u64,
    pub resyncs: u64,
    pub gaps: u64,
    pub late: u64,
    pub bad_frame: u64,
    pub device_errors: u64,
    pub foreign: u64,
    pub reconnects: u64,
    pub rejected: u64,
}

impl Health {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn add_good(&self, n: u64) {
        self.frames_good.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_bad_crc(&self, n: u64) {
        self.bad_crc.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_resyncs(&self, n: u64) {
        self.resyncs.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_gaps(&self, n: u64) {
        self.gaps.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_late(&self, n: u64) {
        self.late.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_bad_frame(&self, n: u64) {
        self.bad_frame.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_device_errors(&self, n: u64) {
        self.device_errors.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_foreign(&self, n: u64) {
        self.foreign.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_reconnects(&self, n: u64) {
        self.reconnects.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_rejected(&self, n: u64) {
        self.rejected.fetch_add(n, Ordering::Relaxed);
    }

    /// Adds a whole snapshot's worth of counts (e.g. a decoder's local tally flushed once per
    /// read, so the hot loop touches plain integers instead of atomics).
    pub fn add(&self, d: &HealthSnapshot) {
        self.add_good(d.frames_good);
        self.add_bad_crc(d.bad_crc);
        self.add_resyncs(d.resyncs);
        self.add_gaps(d.gaps);
        self.add_late(d.late);
        self.add_bad_frame(d.bad_frame);
        self.add_device_errors(d.device_errors);
        self.add_foreign(d.foreign);
        self.add_reconnects(d.reconnects);
        self.add_rejected(d.rejected);
    }

    pub fn snapshot(&self) -> HealthSnapshot {
        HealthSnapshot {
            frames_good: self.frames_good.load(Ordering::Relaxed),
            bad_crc: self.bad_crc.load(Ordering::Relaxed),
            resyncs: self.resyncs.load(Ordering::Relaxed),
            gaps: self.gaps.load(Ordering::Relaxed),
            late: self.late.load(Ordering::Relaxed),
            bad_frame: self.bad_frame.load(Ordering::Relaxed),
            device_errors: self.device_errors.load(Ordering::Relaxed),
            foreign: self.foreign.load(Ordering::Relaxed),
            reconnects: self.reconnects.load(Ordering::Relaxed),
            rejected: self.rejected.load(Ordering::Relaxed),
        }
    }
}

impl HealthSnapshot {
    /// Counts accumulated between `earlier` and `self` (saturating, so a reset never underflows).
    pub fn since(&self, earlier: &HealthSnapshot) -> HealthSnapshot {
        HealthSnapshot {
            frames_good: self.frames_good.saturating_sub(earlier.frames_good),
            bad_crc: self.bad_crc.saturating_sub(earlier.bad_crc),
            resyncs: self.resyncs.saturating_sub(earlier.resyncs),
            gaps: self.gaps.saturating_sub(earlier.gaps),
            late: self.late.saturating_sub(earlier.late),
            bad_frame: self.bad_frame.saturating_sub(earlier.bad_frame),
            device_errors: self.device_errors.saturating_sub(earlier.device_errors),
            foreign: self.foreign.saturating_sub(earlier.foreign),
            reconnects: self.reconnects.saturating_sub(earlier.reconnects),
            rejected: self.rejected.saturating_sub(earlier.rejected),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn counts_from_another_thread_are_seen() {
        let h = Arc::new(Health::new());
        let writer = {
            let h = Arc::clone(&h);
            std::thread::spawn(move || {
                for _ in 0..1000 {
                    h.add_good(1);
                }
                h.add_bad_crc(3);
                h.add_gaps(7);
            })
        };
        writer.join().expect("writer thread panicked");
        let s = h.snapshot();
        assert_eq!(s.frames_good, 1000);
        assert_eq!(s.bad_crc, 3);
        assert_eq!(s.gaps, 7);
        assert_eq!(s.late, 0);
        let json = serde_json::to_string(&s).expect("snapshot serialises");
        assert!(json.contains("\"frames_good\":1000"), "{json}");
    }

    #[test]
    fn add_and_since_are_inverse() {
        let h = Health::new();
        let before = h.snapshot();
        let d = HealthSnapshot {
            frames_good: 5,
            bad_crc: 1,
            resyncs: 2,
            gaps: 3,
            late: 4,
            bad_frame: 6,
            device_errors: 7,
            foreign: 8,
            reconnects: 9,
            rejected: 10,
        };
        h.add(&d);
        assert_eq!(h.snapshot().since(&before), d);
    }
}
