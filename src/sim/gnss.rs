//! GNSS fixes (NavSatFix) of the antenna at I + R_GI · lever arm, only while the antenna is on
//! the surface: inside `network.surface`'s rectangle and not below its ground height.

use super::imu::{normal3, stream_rng, streams};
use super::motion::Motion;
use super::scenario::GnssSpec;
use super::world::spec::SurfaceSpec;
use crate::earth::EnuFrame;
use crate::sensors::{GnssFix, TimeNs};
use nalgebra::Vector3;
use rand_chacha::ChaCha20Rng;

pub struct GnssSynth {
    spec: GnssSpec,
    surface: Option<SurfaceSpec>,
    period_ns: TimeNs,
    rng: ChaCha20Rng,
}

impl GnssSynth {
    pub fn new(spec: GnssSpec, surface: Option<SurfaceSpec>, seed: u64) -> Self {
        let period_ns = (1e9 / spec.rate_hz).round() as TimeNs;
        Self {
            spec,
            surface,
            period_ns,
            rng: stream_rng(seed, streams::GNSS),
        }
    }

    pub fn period_ns(&self) -> TimeNs {
        self.period_ns
    }

    /// True if a point of G is in the open on the surface.
    pub fn on_surface(&self, p: &Vector3<f64>) -> bool {
        self.surface.as_ref().is_some_and(|s| {
            p.x >= s.min_en[0]
                && p.x <= s.max_en[0]
                && p.y >= s.min_en[1]
                && p.y <= s.max_en[1]
                && p.z >= s.height_m
        })
    }

    /// The fix at `t_ns`, if the antenna is on the surface. Call once per period in time order.
    pub fn sample(&mut self, motion: &Motion, frame: &EnuFrame, t_ns: TimeNs) -> Option<GnssFix> {
        let s = motion.state_at_ns(t_ns);
        let antenna = s.p + s.rot * Vector3::from(self.spec.lever_arm_m);
        let n = normal3(&mut self.rng);
        if !self.on_surface(&antenna) {
            return None;
        }
        let (h, v) = (self.spec.sigma_horizontal_m, self.spec.sigma_vertical_m);
        let g = frame.to_geodetic(&(antenna + Vector3::new(n.x * h, n.y * h, n.z * v)));
        let mut cov = [0.0; 9];
        cov[0] = h * h;
        cov[4] = h * h;
        cov[8] = v * v;
        Some(GnssFix {
            t: t_ns,
            status: self.spec.status.code(),
            latitude_deg: g.lat_deg(),
            longitude_deg: g.lon_deg(),
            altitude_m: g.h,
            position_covariance: cov,
            position_covariance_type: 2,
        })
    }
}
