//! The wheel update's policy: the χ² gate against slip (with the tail probability of
//! `wheel.gate_chi2` at 3 dof kept for the 1-row model when the non-holonomic constraints are
//! off), and the lock-out recovery — after `wheel.gate_recovery_s` of uninterrupted rejections
//! the filter, not the wheels, is taken to be wrong, unless the LiDAR has been registering
//! meanwhile: then the filter's confidence is the LiDAR's and the wheels are the ones slipping.

use super::{Counters, LOG_RECOVERY, LOG_SLIP, Logged};
use crate::config::Config;
use crate::filter::wheel::{WheelSpeed, WheelVelocity};
use crate::filter::{Eskf, UpdateOutcome};
use crate::sensors::{ImuSample, TimeNs};
use anyhow::Result;
use nalgebra::Isometry3;

pub struct WheelGate {
    t_i_o: Isometry3<f64>,
    /// Gate of the 3-row (with NHC) and 1-row models.
    gate3: f64,
    gate1: f64,
    /// Start of the current run of gate rejections.
    rejected_since: Option<TimeNs>,
}

impl WheelGate {
    pub fn new(cfg: &Config) -> Result<Self> {
        let gate3 = cfg.wheel.gate_chi2;
        Ok(Self {
            t_i_o: cfg.wheel.t_i_o()?,
            gate3,
            gate1: chi2_1dof_with_the_tail_of_3dof(gate3),
            rejected_since: None,
        })
    }

    /// How long the wheels have been refused, s (0 when they are not).
    pub fn refused_for(&self, t: TimeNs) -> f64 {
        self.rejected_since
            .map_or(0.0, |since| (t - since).max(0) as f64 * 1e-9)
    }

    /// Updates the filter with the wheel speed `w`; the filter stands at `w.t` on sample `at`.
    /// `lidar_registered` is the time of the last sweep the LiDAR registered, if any.
    #[allow(clippy::too_many_arguments)]
    pub fn apply(
        &mut self,
        f: &mut Eskf,
        w: &WheelSpeed,
        at: &ImuSample,
        lidar_registered: Option<TimeNs>,
        cfg: &Config,
        counters: &mut Counters,
        logged: &mut Logged,
    ) {
        let x = f.x;
        let omega_body = f.rate_relative_to_g(&at.gyro);
        let mech = f.mechanization();
        let a_g = x.nav.r * (at.accel - x.b_a) + mech.gravity(&x.nav.p)
            - 2.0 * mech.omega_ie().cross(&x.nav.v);
        let r_io = self.t_i_o.rotation.to_rotation_matrix().into_inner();
        let accel_forward = (r_io.transpose() * x.nav.r.transpose() * a_g).x;
        let nhc = cfg.enable.nonholonomic;
        let mut model = WheelVelocity {
            speed: *w,
            omega_body,
            accel_forward,
            omega_ie: mech.omega_ie(),
            t_i_o: self.t_i_o,
            nonholonomic_sigma: nhc.then_some(cfg.wheel.nonholonomic_sigma_mps),
        };
        let gate = if nhc { self.gate3 } else { self.gate1 };
        let max_iter = cfg.filter.max_iteration;
        match f.update(&mut model, max_iter, Some(gate)) {
            UpdateOutcome::Accepted { .. } => {
                counters.wheel_updates += 1;
                self.rejected_since = None;
            }
            UpdateOutcome::Rejected { chi2 } => {
                counters.wheel_rejected_gate += 1;
                let since = *self.rejected_since.get_or_insert(w.t);
                // The recovery clock runs only while nothing else holds the pose.
                let since = since.max(lidar_registered.unwrap_or(i64::MIN));
                if (w.t - since) as f64 * 1e-9 < cfg.wheel.gate_recovery_s {
                    logged.once(
                        LOG_SLIP,
                        &format!("wheel speed rejected by the χ² gate ({chi2:.1}): slip?"),
                    );
                    return;
                }
                // Rejected for longer than any slip lasts: the filter is overconfident about
                // where it is and how fast it goes, not the wheels wrong. Inflate that part of
                // its covariance to make the innovation consistent.
                f.inflate(chi2 / gate);
                if let UpdateOutcome::Accepted { .. } = f.update(&mut model, max_iter, None) {
                    counters.wheel_updates += 1;
                }
                counters.wheel_gate_recoveries += 1;
                self.rejected_since = None;
                logged.once(
                    LOG_RECOVERY,
                    &format!(
                        "wheel speed rejected for over {} s: pose and velocity covariance inflated ×{:.1}",
                        cfg.wheel.gate_recovery_s,
                        chi2 / gate
                    ),
                );
            }
            UpdateOutcome::Failed => counters.wheel_failed += 1,
        }
    }
}

/// The 1-dof χ² quantile with the same tail probability as `g3` has at 3 dof:
/// P(χ²₃ > x) = erfc(√(x/2)) + √(2x/π) e^{−x/2}, P(χ²₁ > x) = erfc(√(x/2)); solved by bisection.
pub fn chi2_1dof_with_the_tail_of_3dof(g3: f64) -> f64 {
    let tail3 = libm::erfc((g3 / 2.0).sqrt())
        + (2.0 * g3 / std::f64::consts::PI).sqrt() * (-g3 / 2.0).exp();
    let tail1 = |x: f64| libm::erfc((x / 2.0).sqrt());
    let (mut lo, mut hi) = (0.0, g3);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if tail1(mid) > tail3 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::{EnuFrame, Geodetic};
    use crate::filter::{Cov, ProcessNoise, State};
    use crate::ins::Mechanization;
    use nalgebra::{Matrix3, Vector3};

    /// A filter sure it stands still, and wheels that say 1 m/s for 5 s (slip, or a filter
    /// gone wrong): without the LiDAR the gate gives up after `gate_recovery_s` and trusts the
    /// wheels; with the LiDAR registering all along it never does.
    #[test]
    fn a_registering_lidar_keeps_the_gate_from_giving_in_to_slipping_wheels() {
        let cfg = Config::from_toml_str(
            "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n",
            "t",
        )
        .unwrap();
        let run = |lidar: bool| {
            let mech = Mechanization::new(
                EnuFrame::new(Geodetic::from_degrees(39.0, 110.0, 1200.0)),
                true,
            );
            let noise = ProcessNoise::from_config(&cfg.imu, &cfg.wheel, &cfg.lidar_odometry);
            let state = State::new(Vector3::zeros(), Matrix3::identity(), Vector3::zeros());
            let mut f = Eskf::new(state, Cov::identity() * 1e-8, mech, noise);
            let mut gate = WheelGate::new(&cfg).unwrap();
            let (mut counters, mut logged) = (Counters::default(), Logged::default());
            for k in 0..500i64 {
                let t = k * 10_000_000;
                let at = ImuSample {
                    t,
                    gyro: Vector3::zeros(),
                    accel: Vector3::new(0.0, 0.0, 9.8),
                };
                let w = WheelSpeed {
                    t,
                    dt: 0.01,
                    speed: 1.0,
                    still: false,
                    sigma: 0.01,
                };
                let registered = lidar.then_some(t - 50_000_000);
                gate.apply(
                    &mut f,
                    &w,
                    &at,
                    registered,
                    &cfg,
                    &mut counters,
                    &mut logged,
                );
            }
            counters
        };
        let alone = run(false);
        assert_eq!(alone.wheel_gate_recoveries, 1, "{alone:?}");
        let with_lidar = run(true);
        assert_eq!(with_lidar.wheel_gate_recoveries, 0);
        assert_eq!(with_lidar.wheel_rejected_gate, 500);
    }

    /// 99.9 %: χ²₃ 16.266, χ²₁ 10.828; 95 %: 7.815 and 3.841 (standard tables).
    #[test]
    fn the_one_dof_gate_keeps_the_tail_probability() {
        assert!((chi2_1dof_with_the_tail_of_3dof(16.266) - 10.828).abs() < 2e-3);
        assert!((chi2_1dof_with_the_tail_of_3dof(7.815) - 3.841).abs() < 2e-3);
    }
}
