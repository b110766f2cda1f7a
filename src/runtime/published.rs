//! What the daemon publishes about each IMU instant, built from the estimator's outputs in one
//! function ([`PublishedPose::from_estimator`]), so new estimator outputs (covariance, LiDAR
//! degeneracy, target lock) are glued in one place.

use crate::backend::Correction;
use crate::earth::EnuFrame;
use crate::estimator::{Estimator, PoseEstimate};
use crate::filter::idx;
use crate::sensors::TimeNs;
use nalgebra::{Isometry3, Matrix3, Vector3};

/// Status bits of the pose (docs/formats.md). A bit set means the condition holds.
pub mod status {
    /// Static alignment in progress: the pose is not yet usable.
    pub const ALIGNING: u32 = 1 << 0;
    /// Aligned; the filter runs.
    pub const NAVIGATING: u32 = 1 << 1;
    /// Navigating, but a configured IMU, wheel or LiDAR is silent, or the filter is unhealthy.
    pub const DEGRADED: u32 = 1 << 2;
    /// The last LiDAR sweep had a weak direction (along a featureless roadway: its axis).
    pub const LIDAR_DEGENERATE: u32 = 1 << 3;
    /// The backend has corrected the map (a target, GNSS fix or loop closure): the pose is in
    /// the surveyed frame, its covariance the backend's.
    pub const MAP_CORRECTED: u32 = 1 << 4;
    /// The navigation state was carried over from before a restart (the state file), not
    /// aligned afresh: the pose is usable, its covariance inflated for the time it was down.
    pub const RESUMED: u32 = 1 << 5;
    /// Aligning, but the vehicle moves (IMU or wheels): the alignment waits for standstill.
    pub const NOT_STILL: u32 = 1 << 6;
    /// Localizing on a saved map (`[mode] kind = "localize"`): the map holds the vehicle; the
    /// pose is in the saved map's frame. Clear while the map does not match (a changed
    /// roadway): the pose is then the INS and wheels' since the last lock.
    pub const MAP_LOCKED: u32 = 1 << 7;
    /// Sensor delivered data recently (within its staleness limit).
    pub const IMU_OK: u32 = 1 << 8;
    pub const WHEEL_OK: u32 = 1 << 9;
    pub const LIDAR_OK: u32 = 1 << 10;
    pub const UWB_OK: u32 = 1 << 11;
    pub const GNSS_OK: u32 = 1 << 12;
    /// Sensor configured (its driver runs); with the `_OK` bit 8 places lower.
    pub const IMU_CONFIGURED: u32 = 1 << 16;
    pub const WHEEL_CONFIGURED: u32 = 1 << 17;
    pub const LIDAR_CONFIGURED: u32 = 1 << 18;
    pub const UWB_CONFIGURED: u32 = 1 << 19;
    pub const GNSS_CONFIGURED: u32 = 1 << 20;
}

/// One published pose: `T_map_body = T_map_odom · T_odom_body`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PublishedPose {
    pub t: TimeNs,
    pub seq: u64,
    pub t_map_body: Isometry3<f64>,
    /// Latitude, longitude (degrees), ellipsoidal height (m) of the body origin.
    pub geodetic: [f64; 3],
    /// Velocity of I in the map frame, m/s.
    pub velocity: Vector3<f64>,
    /// Bias-corrected angular rate of I relative to G, in I, rad/s.
    pub angular_rate: Vector3<f64>,
    /// Covariance of (δp in map, δθ in I), row-major 6×6; all zero while aligning.
    pub covariance: [f64; 36],
    pub status: u32,
    /// This daemon start's id (`PosePayload::instance_id`).
    pub instance_id: u64,
}

impl PublishedPose {
    /// The glue: the estimator's pose for the IMU sample with rate `gyro`, the backend's
    /// correction, and the sensor bits the runtime knows.
    pub fn from_estimator(
        e: &PoseEstimate,
        estimator: &Estimator,
        frame: &EnuFrame,
        gyro: &Vector3<f64>,
        t_map_odom: &Isometry3<f64>,
        seq: u64,
        sensor_bits: u32,
    ) -> Self {
        let t_map_body = t_map_odom * e.pose;
        let r_map_odom: Matrix3<f64> = t_map_odom.rotation.to_rotation_matrix().into_inner();
        let mut covariance = [0.0; 36];
        let mut angular_rate = *gyro;
        if let Some(f) = estimator.filter() {
            angular_rate = f.rate_relative_to_g(gyro);
            let p = &f.p;
            let blocks = [idx::P, idx::TH];
            for (bi, &r0) in blocks.iter().enumerate() {
                for (bj, &c0) in blocks.iter().enumerate() {
                    let mut b: Matrix3<f64> = p.fixed_view::<3, 3>(r0, c0).into_owned();
                    // Position rows/columns are in G: rotate them into the map frame.
                    if bi == 0 {
                        b = r_map_odom * b;
                    }
                    if bj == 0 {
                        b *= r_map_odom.transpose();
                    }
                    for r in 0..3 {
                        for c in 0..3 {
                            covariance[(bi * 3 + r) * 6 + bj * 3 + c] = b[(r, c)];
                        }
                    }
                }
            }
        }
        let g = frame.to_geodetic(&t_map_body.translation.vector);
        let mut status = sensor_bits;
        status |= if e.aligned {
            status::NAVIGATING
        } else {
            status::ALIGNING
        };
        // UWB and GNSS are heard only near targets and on the surface: their silence is
        // normal. A silent IMU, wheel or LiDAR degrades the pose.
        let needed = (status::IMU_OK | status::WHEEL_OK | status::LIDAR_OK) >> 8;
        let configured = (sensor_bits >> 16) & needed;
        let fresh = (sensor_bits >> 8) & needed;
        let filter_unhealthy = estimator.filter().is_some_and(|f| !f.healthy());
        if e.aligned && (configured & !fresh != 0 || filter_unhealthy) {
            status |= status::DEGRADED;
        }
        // The estimator's own view: an aiding sensor refused for too long, a degenerate sweep.
        use crate::estimator::status as est;
        if e.status & est::DEGRADED != 0 {
            status |= status::DEGRADED;
        }
        if e.status & est::LIDAR_DEGENERATE != 0 {
            status |= status::LIDAR_DEGENERATE;
        }
        if e.status & est::NOT_STILL != 0 {
            status |= status::NOT_STILL;
        }
        if e.status & est::RESUMED != 0 {
            status |= status::RESUMED;
        }
        if e.status & est::MAP_LOCKED != 0 {
            status |= status::MAP_LOCKED;
        }
        Self {
            t: e.t,
            seq,
            t_map_body,
            geodetic: [g.lat_deg(), g.lon_deg(), g.h],
            velocity: t_map_odom.rotation * e.velocity,
            angular_rate,
            covariance,
            status,
            instance_id: 0,
        }
    }

    /// Once the backend has corrected the map: the covariance is the corrected keyframe's
    /// (the backend's marginal) carried from the keyframe to this pose, plus the filter's own
    /// (its uncertainty relative to its local map: what the frontend adds since the keyframe);
    /// and `MAP_CORRECTED`.
    pub fn apply_backend(&mut self, c: &Correction) {
        if !c.corrected || self.status & status::NAVIGATING == 0 {
            return;
        }
        let from = c.t_map_odom * c.keyframe_odom;
        let carried =
            crate::backend::tangent::carry_frontend(&from, &self.t_map_body, &c.covariance);
        for r in 0..6 {
            for col in 0..6 {
                self.covariance[r * 6 + col] += carried[(r, col)];
            }
        }
        self.status |= status::MAP_CORRECTED;
    }
}
