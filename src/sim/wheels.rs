//! Left/right cumulative encoder pulses. The contact points sit at ±track/2 along y_O; each rolls
//! v_x ∓ ω_z·track/2 (exactly integrated over each interval by Gauss–Legendre), turned into
//! revolutions with the TRUE radius (the configuration states the nominal one), with a
//! multiplicative speed noise on each interval's distance and slip bursts adding rotation.

use super::imu::{normal3, stream_rng, streams};
use super::motion::Motion;
use super::quadrature::GaussLegendre;
use super::scenario::{WheelSide, WheelSlipFault, WheelSpec};
use crate::sensors::{TimeNs, WheelTicks};
use rand_chacha::ChaCha20Rng;

pub struct WheelSynth {
    period_ns: TimeNs,
    track: f64,
    circumference: f64,
    pulses_per_rev: f64,
    speed_noise: f64,
    slips: Vec<WheelSlipFault>,
    quad: GaussLegendre,
    rng: ChaCha20Rng,
    last_t: Option<f64>,
    /// Cumulative revolutions of the left and right wheel.
    revs: [f64; 2],
}

/// Overlap of [a, b] and [c, d].
fn overlap(a: f64, b: f64, c: f64, d: f64) -> f64 {
    (b.min(d) - a.max(c)).max(0.0)
}

impl WheelSynth {
    pub fn new(spec: &WheelSpec, slips: &[WheelSlipFault], seed: u64) -> Self {
        Self {
            period_ns: spec.period_ns(),
            track: spec.track_m,
            circumference: 2.0 * std::f64::consts::PI * spec.true_radius(),
            pulses_per_rev: spec.pulses_per_rev as f64,
            speed_noise: spec.speed_noise,
            slips: slips.to_vec(),
            quad: GaussLegendre::new(8),
            rng: stream_rng(seed, streams::WHEELS),
            last_t: None,
            revs: [0.0; 2],
        }
    }

    pub fn period_ns(&self) -> TimeNs {
        self.period_ns
    }

    /// Exact distances rolled by the left and right contact points between t0 and t1 (s).
    pub fn true_distances(&self, motion: &Motion, t0: f64, t1: f64) -> [f64; 2] {
        let d = self.quad.integrate(t0, t1, 2, |t| {
            let (l, r) = motion.wheel_speeds(t, self.track);
            nalgebra::Vector2::new(l, r)
        });
        [d.x, d.y]
    }

    /// The cumulative ticks at `t_ns`; call in time order. The first call reads zero.
    pub fn sample(&mut self, motion: &Motion, t_ns: TimeNs) -> WheelTicks {
        let t = motion.rel_s(t_ns);
        // One draw per wheel per interval, whatever the motion, so the stream stays aligned.
        let noise = normal3(&mut self.rng);
        if let Some(t0) = self.last_t {
            let dist = self.true_distances(motion, t0, t);
            for (side, d) in dist.iter().enumerate() {
                let mut rev = d * (1.0 + self.speed_noise * noise[side]) / self.circumference;
                for slip in &self.slips {
                    let applies = match slip.wheel {
                        WheelSide::Left => side == 0,
                        WheelSide::Right => side == 1,
                        WheelSide::Both => true,
                    };
                    if applies {
                        let frac = overlap(t0, t, slip.start_s, slip.start_s + slip.duration_s)
                            / slip.duration_s;
                        rev += slip.extra_rev * frac;
                    }
                }
                self.revs[side] += rev;
            }
        }
        self.last_t = Some(t);
        let ticks = |rev: f64| (rev * self.pulses_per_rev).floor() as i64;
        WheelTicks {
            t: t_ns,
            left: ticks(self.revs[0]),
            right: ticks(self.revs[1]),
        }
    }
}
