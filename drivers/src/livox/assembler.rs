//! Livox point packets → frames by time window. A HAP's non-repetitive scan has no "turn":
//! like livox_ros_driver2 (`publish_freq`), a frame is every point whose sensor time falls in
//! `[k·period, (k+1)·period)`. A frame is handed on when a packet from a later window arrives
//! (or on `flush`). Lost packets are seen in the `udp_cnt` sequence (wrapping u16); a packet
//! from an already-closed window is late and dropped.
//!
//! The sensor's clock is not trusted to be steady (a HAP falls back from PTP/gPTP to the time
//! since power-on when it loses its master; a corrupt or forged packet can carry any time):
//! - a packet more than [`LivoxAssembler::jump_ns`] away from the last one is held back
//!   (`rejected`); if the next one agrees with it the clock has stepped: the windows start
//!   again on the new time base (`resyncs`, logged); if not, it was a lone bad packet;
//! - [`LATE_RESET`] late packets in a row also restart the windows (a step back smaller
//!   than the jump threshold);
//! - a frame holds at most [`LivoxAssembler::point_cap`] points (twice the nominal count);
//!   packets beyond it are dropped and counted (`rejected`), so memory stays bounded whatever
//!   arrives in one window.

use super::packet::{DataType, LivoxImu, LivoxPacketError, parse};
use crate::clock::ClockMap;
use crate::health::HealthSnapshot;
use crate::ouster::frame::Point;
use crate::source::PacketAssembler;
use std::collections::VecDeque;

/// HAP lines: the point index modulo 6 is the laser that fired (livox_ros_driver2).
const HAP_LINES: u64 = 6;

/// Late packets in a row that restart the frame windows.
pub const LATE_RESET: u32 = 100;

#[derive(Clone, Debug, PartialEq)]
pub struct LivoxFrame {
    /// Window start on the sensor clock, ns.
    pub start_time_ns: u64,
    pub period_ns: u64,
    /// Points in the LiDAR frame; `t_ns` after `start_time_ns`, `ring` = laser line.
    pub points: Vec<Point>,
    pub packets: u32,
    /// Packets missing inside this frame by the `udp_cnt` sequence.
    pub packets_lost: u32,
    pub time_type: u8,
    /// Host time of the first packet, ns since the Unix epoch.
    pub host_time_ns: i64,
    /// `start_time_ns` on the host clock (set by the source).
    pub time_ns: i64,
}

impl LivoxFrame {
    pub fn valid_count(&self) -> usize {
        // A zero point is "no return" (the SDK leaves them in; tag bits say why).
        self.points
            .iter()
            .filter(|p| p.x != 0.0 || p.y != 0.0 || p.z != 0.0)
            .count()
    }
}

pub struct LivoxAssembler {
    period_ns: u64,
    verify_crc: bool,
    current: Option<LivoxFrame>,
    last_udp_cnt: Option<u16>,
    closed_before_ns: u64,
    ready: VecDeque<LivoxFrame>,
    imu: VecDeque<LivoxImu>,
    tally: HealthSnapshot,
    point_cap: usize,
    jump_ns: u64,
    /// Sensor time of the last packet taken.
    last_t0: Option<u64>,
    /// A packet far from `last_t0`, waiting for a second one to confirm a clock step.
    jump_candidate: Option<u64>,
    late_run: u32,
}

/// A HAP's point rate, first return (Livox HAP datasheet: 452 000 points/s).
pub const HAP_POINTS_PER_S: u64 = 452_000;

impl LivoxAssembler {
    /// `period_ns`: frame length (100 ms for 10 Hz). `verify_crc`: check each packet's CRC-32.
    pub fn new(period_ns: u64, verify_crc: bool) -> Self {
        let period_ns = period_ns.max(1);
        Self {
            point_cap: (2 * HAP_POINTS_PER_S as u128 * period_ns as u128 / 1_000_000_000) as usize,
            // Ten frames, at least a second: far beyond any packet's lateness on a LAN.
            jump_ns: (10 * period_ns).max(1_000_000_000),
            last_t0: None,
            jump_candidate: None,
            late_run: 0,
            period_ns,
            verify_crc,
            current: None,
            last_udp_cnt: None,
            closed_before_ns: 0,
            ready: VecDeque::new(),
            imu: VecDeque::new(),
            tally: HealthSnapshot::default(),
        }
    }

    pub fn push(&mut self, payload: &[u8], host_rx_ns: i64) {
        let pkt = match parse(payload, self.verify_crc) {
            Ok(p) => p,
            Err(LivoxPacketError::BadCrc { .. }) => {
                self.tally.bad_crc += 1;
                return;
            }
            Err(_) => {
                self.tally.bad_frame += 1;
                return;
            }
        };
        let h = pkt.header;
        if h.data_type == DataType::Imu {
            if let Some(s) = pkt.imu() {
                self.tally.frames_good += 1;
                // Bounded: a consumer that never reads IMU samples must not grow memory.
                if self.imu.len() >= 1024 {
                    self.imu.pop_front();
                }
                self.imu.push_back(s);
            }
            return;
        }
        let t0 = h.timestamp_ns;
        if let Some(last) = self.last_t0
            && t0.abs_diff(last) > self.jump_ns
        {
            match self.jump_candidate {
                Some(c) if t0.abs_diff(c) <= self.jump_ns => {
                    tracing::warn!(
                        "Livox: sensor clock stepped by {:.3} s: frame windows restarted",
                        (t0 as f64 - last as f64) * 1e-9
                    );
                    self.restart_windows();
                }
                _ => {
                    self.jump_candidate = Some(t0);
                    self.tally.rejected += 1;
                    return;
                }
            }
        } else {
            self.jump_candidate = None;
        }
        if t0 < self.closed_before_ns {
            self.tally.late += 1;
            self.late_run += 1;
            if self.late_run < LATE_RESET {
                return;
            }
            tracing::warn!("Livox: {LATE_RESET} late packets in a row: frame windows restarted");
            self.restart_windows();
        }
        self.late_run = 0;
        self.last_t0 = Some(t0);
        let mut lost_here = 0;
        if let Some(prev) = self.last_udp_cnt {
            let missing = h.udp_cnt.wrapping_sub(prev).wrapping_sub(1);
            if missing > 0 && missing < 1000 {
                lost_here = missing as u32;
                self.tally.gaps += missing as u64;
            } else if missing >= 1000 {
                self.tally.resyncs += 1;
            }
        }
        self.last_udp_cnt = Some(h.udp_cnt);
        self.tally.frames_good += 1;
        let window = t0 - t0 % self.period_ns;
        if self
            .current
            .as_ref()
            .is_some_and(|f| f.start_time_ns != window)
        {
            self.finish();
        }
        let (period, cap) = (self.period_ns, self.point_cap);
        let f = self.current.get_or_insert_with(|| LivoxFrame {
            start_time_ns: window,
            period_ns: period,
            points: Vec::with_capacity(cap / 2),
            packets: 0,
            packets_lost: 0,
            time_type: h.time_type,
            host_time_ns: host_rx_ns,
            time_ns: 0,
        });
        f.packets += 1;
        f.packets_lost += lost_here;
        if f.points.len() >= cap {
            self.tally.rejected += 1;
            return;
        }
        for (i, p) in pkt.points().enumerate() {
            if f.points.len() >= cap {
                self.tally.rejected += 1;
                break;
            }
            // A packet may straddle the window end; its tail still belongs to this frame,
            // which keeps every point exactly once (t_ns may then exceed the period).
            let dt = p.t_ns.saturating_sub(window);
            f.points.push(Point {
                x: p.x,
                y: p.y,
                z: p.z,
                intensity: p.reflectivity as f32,
                t_ns: u32::try_from(dt).unwrap_or(u32::MAX),
                ring: (i as u64 % HAP_LINES) as u16,
                ret: 0,
            });
        }
    }

    pub fn next_frame(&mut self) -> Option<LivoxFrame> {
        self.ready.pop_front()
    }

    /// Most points one frame holds: twice the nominal count.
    pub fn point_cap(&self) -> usize {
        self.point_cap
    }

    /// IMU samples decoded so far, oldest first.
    pub fn next_imu(&mut self) -> Option<LivoxImu> {
        self.imu.pop_front()
    }

    pub fn flush(&mut self) {
        self.finish();
    }

    pub fn take_tally(&mut self) -> HealthSnapshot {
        std::mem::take(&mut self.tally)
    }

    /// A new time base: the frame in progress is handed on, nothing counts as late.
    fn restart_windows(&mut self) {
        self.finish();
        self.closed_before_ns = 0;
        self.jump_candidate = None;
        self.late_run = 0;
        self.tally.resyncs += 1;
    }

    /// How far apart two packets' times may be before one of them is a jump.
    pub fn jump_ns(&self) -> u64 {
        self.jump_ns
    }

    fn finish(&mut self) {
        if let Some(f) = self.current.take() {
            self.closed_before_ns = f.start_time_ns.saturating_add(f.period_ns);
            self.ready.push_back(f);
        }
    }
}

impl PacketAssembler for LivoxAssembler {
    type Frame = LivoxFrame;

    fn push(&mut self, payload: &[u8], host_rx_ns: i64) {
        LivoxAssembler::push(self, payload, host_rx_ns);
    }
    fn next_frame(&mut self) -> Option<LivoxFrame> {
        LivoxAssembler::next_frame(self)
    }
    fn flush(&mut self) {
        LivoxAssembler::flush(self);
    }
    fn has_partial(&self) -> bool {
        self.current.is_some()
    }
    fn take_tally(&mut self) -> HealthSnapshot {
        LivoxAssembler::take_tally(self)
    }
    fn stamp(&self, frame: &mut LivoxFrame, clock: &mut ClockMap) -> bool {
        let sensor_ns = i64::try_from(frame.start_time_ns).unwrap_or(i64::MAX);
        let m = clock.map(sensor_ns, frame.host_time_ns);
        frame.time_ns = m.host_ns;
        m.late
    }
}
