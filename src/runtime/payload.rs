//! The iceoryx2 payloads consumers read (byte layout: docs/formats.md). Fixed-size fields only
//! (integers and f64, no bool, no enum), `#[repr(C)]`, every field 8-byte aligned or paired so
//! that there is no padding: a C struct or a Python `ctypes.Structure` with the same fields in
//! the same order has the same bytes. `type_name` is what iceoryx2 compares when a consumer
//! opens the service: other languages declare the same string.

use super::published::PublishedPose;
use iceoryx2::prelude::ZeroCopySend;

/// Layout version of [`PosePayload`] and [`HealthPayload`]; also the services' `version`
/// attribute. Bumped on any change of a field.
pub const PAYLOAD_VERSION: u32 = 3;

/// Pose of the body frame I at IMU rate. Service `<prefix>/pose`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[type_name("minenav::PoseV3")]
pub struct PosePayload {
    /// [`PAYLOAD_VERSION`].
    pub version: u32,
    /// Status bits (`runtime::published::status`).
    pub status: u32,
    /// Counts up by one per pose published; a gap means the consumer missed poses.
    pub seq: u64,
    /// Measurement time of the IMU sample, ns since the Unix epoch.
    pub t_ns: i64,
    /// Position of I in the map frame G (ENU at the configured origin), m.
    pub position_m: [f64; 3],
    /// Latitude, longitude (degrees, WGS-84), ellipsoidal height (m).
    pub geodetic: [f64; 3],
    /// Orientation of I in G, Hamilton quaternion x, y, z, w.
    pub quaternion_xyzw: [f64; 4],
    /// Velocity of I in G, m/s.
    pub velocity_mps: [f64; 3],
    /// Angular rate of I relative to G, in I, rad/s (bias-corrected once aligned).
    pub angular_rate_rad_s: [f64; 3],
    /// Covariance of (δp in G [m], δθ in I [rad]), row-major 6×6. Zero while aligning.
    pub covariance: [f64; 36],
    /// Random per daemon start: a new value means the daemon restarted (its `seq` starts
    /// again at 0; `RESUMED` says whether it carried the navigation state over).
    pub instance_id: u64,
}

impl PosePayload {
    pub fn from_pose(p: &PublishedPose) -> Self {
        let q = p.t_map_body.rotation.quaternion();
        let t = p.t_map_body.translation.vector;
        Self {
            version: PAYLOAD_VERSION,
            status: p.status,
            seq: p.seq,
            t_ns: p.t,
            position_m: [t.x, t.y, t.z],
            geodetic: p.geodetic,
            quaternion_xyzw: [q.i, q.j, q.k, q.w],
            velocity_mps: [p.velocity.x, p.velocity.y, p.velocity.z],
            angular_rate_rad_s: [p.angular_rate.x, p.angular_rate.y, p.angular_rate.z],
            covariance: p.covariance,
            instance_id: p.instance_id,
        }
    }
}

/// Most drivers a health message reports.
pub const MAX_DRIVERS: usize = 8;

/// Driver kinds in [`DriverHealth::kind`].
pub mod kind {
    pub const NONE: u32 = 0;
    pub const IMU: u32 = 1;
    pub const WHEEL: u32 = 2;
    pub const LIDAR: u32 = 3;
    pub const UWB: u32 = 4;
    pub const GNSS: u32 = 5;
    /// A recorded log in place of the drivers (`minenav run --replay`).
    pub const REPLAY: u32 = 6;
    /// The live view's queue and messages (`runtime::view`): not a sensor.
    pub const VIEW: u32 = 7;
    /// The recorder (`[record]`; docs/formats.md says what its counters mean).
    pub const RECORDER: u32 = 8;
}

/// One driver's counters (all cumulative since start).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("minenav::DriverHealthV3")]
pub struct DriverHealth {
    /// `kind::*`; 0 = unused slot.
    pub kind: u32,
    /// Index among the drivers of its kind (the n-th `[[lidar]]`).
    pub index: u32,
    pub frames_good: u64,
    pub bad_crc: u64,
    pub resyncs: u64,
    pub gaps: u64,
    pub late: u64,
    pub bad_frame: u64,
    pub device_errors: u64,
    /// Packets from a sender other than the configured sensor (LiDAR), dropped.
    pub foreign_packets: u64,
    /// Times the device went away and was opened again.
    pub reconnects: u64,
    /// Measurements handed to the estimator.
    pub queued: u64,
    /// LiDAR scans overwritten in a full queue.
    pub queue_dropped: u64,
    /// Times the driver found its queue full and waited.
    pub queue_full_waits: u64,
    /// ns since the estimator last took a measurement of this driver; −1 never.
    pub last_data_age_ns: i64,
    /// Readings refused as implausible with a good checksum (flagged invalid by the sensor,
    /// beyond its range, beyond a frame's point cap): held or dropped.
    pub rejected: u64,
}

/// Health and counters at 1 Hz. Service `<prefix>/health`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[type_name("minenav::HealthV3")]
pub struct HealthPayload {
    pub version: u32,
    /// Status bits of the last pose.
    pub status: u32,
    pub seq: u64,
    /// Host time of this report, ns since the Unix epoch.
    pub t_ns: i64,
    /// Poses published so far.
    pub poses: u64,
    /// Measurements older than the last IMU sample when they reached the merge (handed on).
    pub merge_late: u64,
    // Estimator counters (`estimator::Counters`).
    pub imu_samples: u64,
    pub imu_non_finite: u64,
    pub imu_out_of_order: u64,
    pub imu_duplicate: u64,
    pub imu_gaps_bridged: u64,
    pub wheel_updates: u64,
    pub wheel_rejected_gate: u64,
    pub wheel_gate_recoveries: u64,
    pub wheel_rejected_jump: u64,
    pub wheel_rejected_gap: u64,
    pub wheel_out_of_order: u64,
    pub zupt_updates: u64,
    pub filter_resets: u64,
    pub gnss_fixes_used: u64,
    pub gnss_fixes_ignored: u64,
    pub lidar_scans_unused: u64,
    pub beacons_unused: u64,
    pub target_detections: u64,
    /// Static periods restarted because the vehicle moved.
    pub alignment_restarts: u64,
    /// Keyframes queued for the backend.
    pub keyframes: u64,
    /// Keyframes refused by a full backend queue (the backend fell behind, or is not there).
    pub keyframes_refused: u64,
    /// Number of valid entries of `drivers`.
    pub driver_count: u64,
    pub drivers: [DriverHealth; MAX_DRIVERS],
    /// The pose's [`PosePayload::instance_id`].
    pub instance_id: u64,
}

impl Default for HealthPayload {
    fn default() -> Self {
        Self {
            version: PAYLOAD_VERSION,
            status: 0,
            seq: 0,
            t_ns: 0,
            poses: 0,
            merge_late: 0,
            imu_samples: 0,
            imu_non_finite: 0,
            imu_out_of_order: 0,
            imu_duplicate: 0,
            imu_gaps_bridged: 0,
            wheel_updates: 0,
            wheel_rejected_gate: 0,
            wheel_gate_recoveries: 0,
            wheel_rejected_jump: 0,
            wheel_rejected_gap: 0,
            wheel_out_of_order: 0,
            zupt_updates: 0,
            filter_resets: 0,
            gnss_fixes_used: 0,
            gnss_fixes_ignored: 0,
            lidar_scans_unused: 0,
            beacons_unused: 0,
            target_detections: 0,
            alignment_restarts: 0,
            keyframes: 0,
            keyframes_refused: 0,
            driver_count: 0,
            drivers: [DriverHealth::default(); MAX_DRIVERS],
            instance_id: 0,
        }
    }
}

impl HealthPayload {
    pub fn set_counters(&mut self, c: &crate::estimator::Counters) {
        self.imu_samples = c.imu_samples;
        self.imu_non_finite = c.imu_non_finite;
        self.imu_out_of_order = c.imu_out_of_order;
        self.imu_duplicate = c.imu_duplicate;
        self.imu_gaps_bridged = c.imu_gaps_bridged;
        self.wheel_updates = c.wheel_updates;
        self.wheel_rejected_gate = c.wheel_rejected_gate;
        self.wheel_gate_recoveries = c.wheel_gate_recoveries;
        self.wheel_rejected_jump = c.wheel_rejected_jump;
        self.wheel_rejected_gap = c.wheel_rejected_gap;
        self.wheel_out_of_order = c.wheel_out_of_order;
        self.zupt_updates = c.zupt_updates;
        self.filter_resets = c.filter_resets;
        self.gnss_fixes_used = c.gnss_fixes_used;
        self.gnss_fixes_ignored = c.gnss_fixes_ignored;
        self.lidar_scans_unused = c.lidar_scans_unused;
        self.beacons_unused = c.beacons_unused;
        self.target_detections = c.target_detections;
        self.alignment_restarts = c.alignment_restarts;
    }
}

/// The names of the status bits, lowest first (docs/formats.md).
pub fn status_names(bits: u32) -> Vec<&'static str> {
    use super::published::status as s;
    [
        (s::ALIGNING, "ALIGNING"),
        (s::NAVIGATING, "NAVIGATING"),
        (s::DEGRADED, "DEGRADED"),
        (s::LIDAR_DEGENERATE, "LIDAR_DEGENERATE"),
        (s::MAP_CORRECTED, "MAP_CORRECTED"),
        (s::RESUMED, "RESUMED"),
        (s::NOT_STILL, "NOT_STILL"),
        (s::MAP_LOCKED, "MAP_LOCKED"),
        (s::IMU_OK, "IMU_OK"),
        (s::WHEEL_OK, "WHEEL_OK"),
        (s::LIDAR_OK, "LIDAR_OK"),
        (s::UWB_OK, "UWB_OK"),
        (s::GNSS_OK, "GNSS_OK"),
        (s::IMU_CONFIGURED, "IMU_CONFIGURED"),
        (s::WHEEL_CONFIGURED, "WHEEL_CONFIGURED"),
        (s::LIDAR_CONFIGURED, "LIDAR_CONFIGURED"),
        (s::UWB_CONFIGURED, "UWB_CONFIGURED"),
        (s::GNSS_CONFIGURED, "GNSS_CONFIGURED"),
    ]
    .into_iter()
    .filter(|(b, _)| bits & b != 0)
    .map(|(_, n)| n)
    .collect()
}

fn kind_name(k: u32) -> &'static str {
    match k {
        kind::IMU => "imu",
        kind::WHEEL => "wheel",
        kind::LIDAR => "lidar",
        kind::UWB => "uwb",
        kind::GNSS => "gnss",
        kind::REPLAY => "replay",
        kind::VIEW => "view",
        kind::RECORDER => "recorder",
        _ => "none",
    }
}

/// A health report as JSON (`minenav status --json`).
pub fn health_json(h: &HealthPayload) -> serde_json::Value {
    let n = (h.driver_count as usize).min(MAX_DRIVERS);
    let drivers: Vec<_> = h.drivers[..n]
        .iter()
        .map(|d| {
            serde_json::json!({
                "kind": kind_name(d.kind), "index": d.index, "frames_good": d.frames_good,
                "bad_crc": d.bad_crc, "resyncs": d.resyncs, "gaps": d.gaps, "late": d.late,
                "bad_frame": d.bad_frame, "device_errors": d.device_errors,
                "foreign_packets": d.foreign_packets, "reconnects": d.reconnects,
                "rejected": d.rejected, "queued": d.queued, "queue_dropped": d.queue_dropped,
                "queue_full_waits": d.queue_full_waits, "last_data_age_ns": d.last_data_age_ns,
            })
        })
        .collect();
    serde_json::json!({
        "version": h.version, "instance_id": format!("{:016x}", h.instance_id),
        "status": h.status, "status_names": status_names(h.status), "seq": h.seq,
        "t_ns": h.t_ns, "poses": h.poses, "merge_late": h.merge_late,
        "imu_samples": h.imu_samples, "imu_non_finite": h.imu_non_finite,
        "imu_gaps_bridged": h.imu_gaps_bridged, "wheel_updates": h.wheel_updates,
        "zupt_updates": h.zupt_updates, "filter_resets": h.filter_resets,
        "alignment_restarts": h.alignment_restarts, "keyframes": h.keyframes,
        "keyframes_refused": h.keyframes_refused, "drivers": drivers,
    })
}

/// A health report for a person (`minenav status`).
pub fn health_text(h: &HealthPayload) -> String {
    let mut s = format!(
        "minenav {:016x}: {}\n  {} poses, {} IMU samples, {} wheel updates, {} alignment \
         restarts\n",
        h.instance_id,
        status_names(h.status).join(" "),
        h.poses,
        h.imu_samples,
        h.wheel_updates,
        h.alignment_restarts
    );
    let n = (h.driver_count as usize).min(MAX_DRIVERS);
    for d in &h.drivers[..n] {
        let age = if d.last_data_age_ns < 0 {
            "never".to_string()
        } else {
            format!("{:.1} s ago", d.last_data_age_ns as f64 * 1e-9)
        };
        s.push_str(&format!(
            "  {}#{}: {} good, last {age}; bad crc {}, bad {}, rejected {}, late {}, gaps {}, \
             foreign {}, device errors {}, reconnects {}\n",
            kind_name(d.kind),
            d.index,
            d.frames_good,
            d.bad_crc,
            d.bad_frame,
            d.rejected,
            d.late,
            d.gaps,
            d.foreign_packets,
            d.device_errors,
            d.reconnects
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_have_no_padding_and_match_the_docs() {
        // docs/formats.md gives these sizes; a field added without updating them fails here.
        assert_eq!(std::mem::size_of::<PosePayload>(), 448);
        assert_eq!(std::mem::align_of::<PosePayload>(), 8);
        assert_eq!(std::mem::size_of::<DriverHealth>(), 120);
        assert_eq!(std::mem::size_of::<HealthPayload>(), 1184);
        assert_eq!(std::mem::offset_of!(PosePayload, covariance), 152);
        assert_eq!(std::mem::offset_of!(PosePayload, instance_id), 440);
        assert_eq!(std::mem::offset_of!(HealthPayload, drivers), 216);
        assert_eq!(std::mem::offset_of!(HealthPayload, instance_id), 1176);
    }
}
