//! Ouster packets → frames, by frame id. Pure (no I/O): the live UDP loop and the pcap replay
//! feed it the same payloads and so get the same frames.
//!
//! Rules (those of the SDK's `ScanBatcher`, plus bookkeeping):
//! - a packet of the current frame is written in place, column by column (pixels decoded and,
//!   with an XYZ table, projected in the same pass);
//! - a frame is handed on as soon as all its expected packets are in, or when a packet of
//!   another frame arrives (then it is *partial*: `packets_lost() > 0`), or on `flush`;
//! - a packet of the frame just handed on, or of the one before the current, is late: counted
//!   and dropped;
//! - columns with the valid bit clear or a measurement id ≥ width are skipped;
//! - wholly missing frames (a jump in frame id) count their packets as gaps, as do the missing
//!   packets of a partial frame; a change of init id (sensor re-initialised) is a resync;
//! - authenticity: where the packet header carries them (every profile but LEGACY), a packet
//!   whose serial number differs from the metadata's (`prod_sn`) is another sensor's, or a
//!   forgery: counted (`packets_foreign`, and as a bad frame in the health tally) and dropped,
//!   as the SDK's pcap and sensor sources count an "id error" and skip it. LEGACY packets
//!   carry no serial number; for them only the source's check of the sender address stands
//!   between a rogue host and the estimator;
//! - re-initialisation: the init id changes whenever the sensor re-initialises (power cycle,
//!   config change, firmware restart), so the metadata's `initialization_id` is only the
//!   first one expected. Packets of the configured serial number with another init id are
//!   held back (dropped, counted as `packets_reinit`) until [`ADOPT_AFTER`] in a row agree on
//!   the new id; then it is adopted (logged, one resync). A lone forged packet cannot switch
//!   it; a sensor that really re-initialised streams again after a few milliseconds.

use super::frame::LidarFrame;
use super::metadata::SensorInfo;
use super::packet::{LidarPacket, PacketError, decode_pixels, decode_second_return};
use super::profile::PacketFormat;
use super::xyz::XyzLut;
use crate::clock::ClockMap;
use crate::health::HealthSnapshot;
use std::collections::VecDeque;

/// Jumps in frame id longer than this are a restart, not lost frames (at 20 Hz: 50 s).
const MAX_FRAME_GAP: u16 = 1000;

/// Consecutive packets with one new init id (and the configured serial number) that make it
/// the sensor's: a quarter of the smallest frame (512 columns, 16 per packet: 32 packets),
/// a few milliseconds of stream in any mode.
pub const ADOPT_AFTER: u32 = 8;

/// Counts beyond the shared health counters, for the decode report.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct AssemblyStats {
    pub frames_complete: u64,
    pub frames_partial: u64,
    pub packets_lost: u64,
    pub frames_lost: u64,
    pub columns_skipped: u64,
    /// Packets whose serial number is not the metadata's (dropped).
    pub packets_foreign: u64,
    /// Packets of a new init id held back until it was adopted (dropped).
    pub packets_reinit: u64,
    /// Init ids adopted after a re-initialisation of the sensor.
    pub reinits: u64,
}

/// What the identity check says about one packet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Verdict {
    Accept,
    Foreign,
    /// The configured sensor under a new init id, not yet adopted.
    Reinit,
    /// The new init id has been seen often enough: adopted from this packet on.
    Adopted {
        from: Option<u32>,
    },
}

/// The identity packets must carry (eUDP header): what the metadata says, where it says it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Identity {
    prod_sn: Option<u64>,
    init_id: Option<u32>,
    /// A new init id and how many packets in a row carried it.
    pending: Option<(u32, u32)>,
}

impl Identity {
    fn of(info: &SensorInfo) -> Self {
        if !info.profile.has_packet_header() {
            return Self {
                prod_sn: None,
                init_id: None,
                pending: None,
            };
        }
        let prod_sn = info.prod_sn.trim().parse::<u64>().ok();
        if prod_sn.is_none() {
            tracing::warn!(
                "Ouster metadata has no numeric prod_sn (`{}`): packets' serial numbers are not \
                 checked",
                info.prod_sn
            );
        }
        if info.init_id.is_none() {
            tracing::warn!(
                "Ouster metadata has no initialization_id: packets' init ids are not checked"
            );
        }
        Self {
            prod_sn,
            init_id: info.init_id,
            pending: None,
        }
    }

    fn check(&mut self, sn: u64, init: u32) -> Verdict {
        if self.prod_sn.is_some_and(|s| s != sn) {
            return Verdict::Foreign;
        }
        if self.init_id.is_none_or(|i| i == init) {
            self.pending = None;
            return Verdict::Accept;
        }
        let n = match self.pending {
            Some((p, n)) if p == init => n + 1,
            _ => 1,
        };
        if n < ADOPT_AFTER {
            self.pending = Some((init, n));
            return Verdict::Reinit;
        }
        let from = self.init_id.replace(init);
        self.pending = None;
        Verdict::Adopted { from }
    }
}

pub struct FrameAssembler {
    format: PacketFormat,
    w: usize,
    h: usize,
    packets_expected: u32,
    returns: usize,
    identity: Identity,
    lut: Option<XyzLut>,
    current: Option<LidarFrame>,
    /// Which packet slots (measurement id / columns_per_packet) of `current` arrived.
    slots: Vec<bool>,
    /// (init id, frame id) of the last frame handed on.
    last_done: Option<(u32, u16)>,
    ready: VecDeque<LidarFrame>,
    spare: Vec<LidarFrame>,
    tally: HealthSnapshot,
    stats: AssemblyStats,
}

impl FrameAssembler {
    /// `with_xyz`: also project every column to XYZ in the sensor frame while decoding.
    pub fn new(info: &SensorInfo, with_xyz: bool) -> Self {
        let format = info
            .profile
            .format(info.pixels_per_column, info.columns_per_packet);
        Self {
            format,
            w: info.columns_per_frame,
            h: info.pixels_per_column,
            packets_expected: info.packets_per_frame() as u32,
            returns: info.profile.returns(),
            identity: Identity::of(info),
            lut: with_xyz.then(|| XyzLut::new(info)),
            current: None,
            slots: vec![false; info.columns_per_frame / info.columns_per_packet],
            last_done: None,
            ready: VecDeque::new(),
            spare: Vec::new(),
            tally: HealthSnapshot::default(),
            stats: AssemblyStats::default(),
        }
    }

    pub fn format(&self) -> &PacketFormat {
        &self.format
    }

    /// Feeds one UDP payload received at `host_time_ns`. Frames that it finishes become
    /// available from [`next_frame`](Self::next_frame).
    pub fn push(&mut self, payload: &[u8], host_time_ns: i64) {
        let pkt = match LidarPacket::parse(&self.format, payload) {
            Ok(p) => p,
            Err(PacketError::BadCrc { .. }) => {
                self.tally.bad_crc += 1;
                return;
            }
            Err(_) => {
                self.tally.bad_frame += 1;
                return;
            }
        };
        let (init, fid) = (pkt.header.init_id, pkt.header.frame_id);
        match self.identity.check(pkt.header.prod_sn, init) {
            Verdict::Accept => {}
            Verdict::Foreign => {
                self.stats.packets_foreign += 1;
                self.tally.bad_frame += 1;
                return;
            }
            Verdict::Reinit => {
                self.stats.packets_reinit += 1;
                return;
            }
            Verdict::Adopted { from } => {
                self.stats.reinits += 1;
                tracing::warn!(
                    "Ouster {}: re-initialised (init id {} → {init}): adopted, frames flow again",
                    pkt.header.prod_sn,
                    from.map_or("unknown".to_string(), |f| f.to_string())
                );
            }
        }
        if self.last_done == Some((init, fid)) {
            self.tally.late += 1;
            return;
        }
        match &self.current {
            Some(cur) if cur.init_id == init && cur.frame_id == fid => {}
            Some(cur) if cur.init_id == init && cur.frame_id == fid.wrapping_add(1) => {
                // A straggler from the frame before the current one.
                self.tally.late += 1;
                return;
            }
            Some(_) => {
                self.finish_current();
                self.start_frame(init, fid, &pkt, host_time_ns);
            }
            None => self.start_frame(init, fid, &pkt, host_time_ns),
        }
        self.tally.frames_good += 1;
        self.write_packet(&pkt);
        let done = self
            .current
            .as_ref()
            .is_some_and(|c| c.packets_received >= self.packets_expected);
        if done {
            self.finish_current();
        }
    }

    /// The next finished frame, oldest first.
    pub fn next_frame(&mut self) -> Option<LidarFrame> {
        self.ready.pop_front()
    }

    /// End of input: hands on the frame in progress (partial), if any.
    pub fn flush(&mut self) {
        if self.current.is_some() {
            self.finish_current();
        }
    }

    /// Whether a frame is in progress (a live source flushes it after a silence).
    pub fn has_partial(&self) -> bool {
        self.current.is_some()
    }

    /// Gives a consumed frame's buffers back for reuse.
    pub fn recycle(&mut self, frame: LidarFrame) {
        let same = frame.w == self.w && frame.h == self.h && frame.returns() == self.returns;
        if same && self.spare.len() < 4 {
            self.spare.push(frame);
        }
    }

    /// Health counts accumulated since the last call.
    pub fn take_tally(&mut self) -> HealthSnapshot {
        std::mem::take(&mut self.tally)
    }

    pub fn stats(&self) -> AssemblyStats {
        self.stats
    }

    fn start_frame(&mut self, init: u32, fid: u16, pkt: &LidarPacket, host_time_ns: i64) {
        if let Some((last_init, last_fid)) = self.last_done {
            if last_init != init {
                self.tally.resyncs += 1;
            } else {
                let missing = fid.wrapping_sub(last_fid).wrapping_sub(1);
                if missing > 0 && missing < MAX_FRAME_GAP {
                    self.stats.frames_lost += missing as u64;
                    self.stats.packets_lost += missing as u64 * self.packets_expected as u64;
                    self.tally.gaps += missing as u64 * self.packets_expected as u64;
                } else if missing >= MAX_FRAME_GAP {
                    self.tally.resyncs += 1;
                }
            }
        }
        let with_xyz = self.lut.is_some();
        let mut f = match self.spare.pop() {
            Some(mut f) => {
                f.reset();
                f
            }
            None => LidarFrame::with_returns(self.w, self.h, self.returns, with_xyz),
        };
        f.frame_id = fid;
        f.init_id = init;
        f.prod_sn = pkt.header.prod_sn;
        f.packets_expected = self.packets_expected;
        f.host_time_ns = host_time_ns;
        self.slots.fill(false);
        self.current = Some(f);
    }

    /// The fused per-column loop: decode pixels, project, store the column header.
    fn write_packet(&mut self, pkt: &LidarPacket) {
        let Some(f) = self.current.as_mut() else {
            return;
        };
        let h = self.h;
        let cpp = self.format.columns_per_packet;
        let mut slot = None;
        for col in pkt.columns() {
            let m = col.measurement_id as usize;
            if !col.is_valid() || m >= self.w {
                self.stats.columns_skipped += 1;
                continue;
            }
            slot.get_or_insert(m / cpp);
            let s = m * h..(m + 1) * h;
            decode_pixels(
                self.format.profile,
                col.pixels,
                &mut f.range_mm[s.clone()],
                &mut f.reflectivity[s.clone()],
                &mut f.signal[s.clone()],
                &mut f.nir[s.clone()],
            );
            if let Some(lut) = &self.lut {
                lut.project_column(m, &f.range_mm[s.clone()], &mut f.xyz[s.clone()]);
            }
            if self.returns == 2 {
                decode_second_return(
                    self.format.profile,
                    col.pixels,
                    &mut f.range2_mm[s.clone()],
                    &mut f.reflectivity2[s.clone()],
                    &mut f.signal2[s.clone()],
                );
                if let Some(lut) = &self.lut {
                    lut.project_column(m, &f.range2_mm[s.clone()], &mut f.xyz2[s]);
                }
            }
            f.col_timestamp_ns[m] = col.timestamp_ns;
            f.col_status[m] = col.status;
            f.col_valid[m] = true;
        }
        f.shot_limiting = f.shot_limiting.max(pkt.header.shot_limiting);
        f.thermal_shutdown = f.thermal_shutdown.max(pkt.header.thermal_shutdown);
        if let Some(k) = slot
            && !self.slots[k]
        {
            self.slots[k] = true;
            f.packets_received += 1;
        }
    }

    fn finish_current(&mut self) {
        let Some(f) = self.current.take() else {
            return;
        };
        let lost = f.packets_lost();
        if lost == 0 {
            self.stats.frames_complete += 1;
        } else {
            self.stats.frames_partial += 1;
            self.stats.packets_lost += lost as u64;
            self.tally.gaps += lost as u64;
        }
        self.last_done = Some((f.init_id, f.frame_id));
        self.ready.push_back(f);
    }
}

impl crate::source::PacketAssembler for FrameAssembler {
    type Frame = LidarFrame;

    fn push(&mut self, payload: &[u8], host_rx_ns: i64) {
        FrameAssembler::push(self, payload, host_rx_ns);
    }
    fn next_frame(&mut self) -> Option<LidarFrame> {
        FrameAssembler::next_frame(self)
    }
    fn flush(&mut self) {
        FrameAssembler::flush(self);
    }
    fn has_partial(&self) -> bool {
        FrameAssembler::has_partial(self)
    }
    fn take_tally(&mut self) -> HealthSnapshot {
        FrameAssembler::take_tally(self)
    }
    fn stamp(&self, frame: &mut LidarFrame, clock: &mut ClockMap) -> bool {
        let Some(t0) = frame.start_time_ns() else {
            frame.time_ns = frame.host_time_ns;
            return false;
        };
        let sensor_ns = i64::try_from(t0).unwrap_or(i64::MAX);
        let m = clock.map(sensor_ns, frame.host_time_ns);
        frame.time_ns = m.host_ns;
        m.late
    }
    fn recycle(&mut self, frame: LidarFrame) {
        FrameAssembler::recycle(self, frame);
    }
}
