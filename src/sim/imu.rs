//! M-SINS samples from the truth motion (docs/conventions.md):
//!   gyro  = ω_GI^I + R_GIᵀ ω_ie^G + b_g + n_g
//!   accel = R_GIᵀ (a^G − g^G(p) + 2 ω_ie^G × v^G) + b_a + n_a
//! with g^G(p) the WGS-84 normal gravity at p (its direction follows the Earth's curvature).
//! Noise: white with density σ → per-sample σ·√rate; biases: constant N(0, bias²) per axis plus
//! a random walk b += σ_rw·√dt·n per sample.

use super::motion::Motion;
use super::reality::{ImuErrors, ImuReality};
use super::scenario::ImuSpec;
use crate::earth::EnuFrame;
use crate::sensors::{ImuSample, TimeNs};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;
use rand_distr::{Distribution, StandardNormal};

/// The RNG stream of one sensor: ChaCha20 keyed by the scenario seed, stream = `stream`, so each
/// sensor's (and each scan's) noise is independent of how many draws the others make.
pub fn stream_rng(seed: u64, stream: u64) -> ChaCha20Rng {
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Stream ids (LiDAR scans use `LIDAR_STREAM_BASE + (sensor << 32) + scan`).
pub mod streams {
    pub const IMU_NOISE: u64 = 1;
    pub const IMU_BIAS: u64 = 2;
    pub const WHEELS: u64 = 3;
    pub const UWB: u64 = 4;
    pub const UWB_SURVEY: u64 = 5;
    pub const GNSS: u64 = 6;
    /// `[reality.imu]`: the drawn scale factors, misalignment and first Gauss–Markov values …
    pub const REALITY_IMU: u64 = 7;
    /// … and the Gauss–Markov driving noise.
    pub const REALITY_IMU_GM: u64 = 8;
    pub const LIDAR_STREAM_BASE: u64 = 1 << 48;
}

pub(crate) fn normal3<R: rand::Rng + ?Sized>(rng: &mut R) -> Vector3<f64> {
    let mut n = || -> f64 { StandardNormal.sample(rng) };
    Vector3::new(n(), n(), n())
}

/// Error-free (gyro, accel) at t seconds after the scenario start: what a perfect M-SINS
/// measures. The lead's INS is checked against these.
pub fn true_imu(motion: &Motion, frame: &EnuFrame, t: f64) -> (Vector3<f64>, Vector3<f64>) {
    let s = motion.state_at(t);
    let w_ie = frame.earth_rate();
    let r_t = s.rot.transpose();
    let gyro = s.omega + r_t * w_ie;
    let accel = r_t * (s.a - frame.gravity(&s.p) + 2.0 * w_ie.cross(&s.v));
    (gyro, accel)
}

/// Generates the IMU samples in time order.
pub struct ImuSynth {
    period_ns: TimeNs,
    noise_g: f64,
    noise_a: f64,
    walk_g: f64,
    walk_a: f64,
    /// Constant biases drawn at the start (written to truth.json).
    pub initial_bias_g: Vector3<f64>,
    pub initial_bias_a: Vector3<f64>,
    bias_g: Vector3<f64>,
    bias_a: Vector3<f64>,
    rng: ChaCha20Rng,
    /// `[reality.imu]` (None: off) and its Gauss–Markov stream.
    errors: Option<(ImuErrors, ChaCha20Rng)>,
}

impl ImuSynth {
    pub fn new(spec: &ImuSpec, seed: u64) -> Self {
        let mut bias_rng = stream_rng(seed, streams::IMU_BIAS);
        let bias_g = normal3(&mut bias_rng) * spec.gyro_bias();
        let bias_a = normal3(&mut bias_rng) * spec.accel_bias();
        let sqrt_rate = spec.rate_hz.sqrt();
        let sqrt_dt = (1.0 / spec.rate_hz).sqrt();
        Self {
            period_ns: spec.period_ns(),
            noise_g: spec.gyro_noise_density() * sqrt_rate,
            noise_a: spec.accel_noise_density() * sqrt_rate,
            walk_g: spec.gyro_bias_walk() * sqrt_dt,
            walk_a: spec.accel_bias_walk() * sqrt_dt,
            initial_bias_g: bias_g,
            initial_bias_a: bias_a,
            bias_g,
            bias_a,
            rng: stream_rng(seed, streams::IMU_NOISE),
            errors: None,
        }
    }

    /// Adds the errors of `[reality.imu]` (nothing when they are all off).
    pub fn with_reality(mut self, reality: &ImuReality, rate_hz: f64, seed: u64) -> Self {
        let mut rng = stream_rng(seed, streams::REALITY_IMU);
        self.errors = ImuErrors::new(reality, rate_hz, &mut rng)
            .map(|e| (e, stream_rng(seed, streams::REALITY_IMU_GM)));
        self
    }

    /// The drawn `[reality.imu]` errors, if on.
    pub fn reality(&self) -> Option<&ImuErrors> {
        self.errors.as_ref().map(|(e, _)| e)
    }

    pub fn period_ns(&self) -> TimeNs {
        self.period_ns
    }

    /// Biases now (constant part + random walk so far).
    pub fn bias(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.bias_g, self.bias_a)
    }

    /// The sample at absolute time `t_ns`; call in time order, once per period. The random walk
    /// advances by one period per call.
    pub fn sample(&mut self, motion: &Motion, frame: &EnuFrame, t_ns: TimeNs) -> ImuSample {
        let (mut gyro, mut accel) = true_imu(motion, frame, motion.rel_s(t_ns));
        if let Some((e, rng)) = &mut self.errors {
            (gyro, accel) = e.apply(&gyro, &accel);
            e.step(rng);
        }
        let n_g = normal3(&mut self.rng) * self.noise_g;
        let n_a = normal3(&mut self.rng) * self.noise_a;
        let sample = ImuSample {
            t: t_ns,
            gyro: gyro + self.bias_g + n_g,
            accel: accel + self.bias_a + n_a,
        };
        self.bias_g += normal3(&mut self.rng) * self.walk_g;
        self.bias_a += normal3(&mut self.rng) * self.walk_a;
        sample
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::Scenario;
    use crate::sim::scenario::ImuGrade;

    /// Sample standard deviation about zero of values drawn from N(0, σ²).
    fn rms(v: &[f64]) -> f64 {
        (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
    }

    #[test]
    fn each_grade_draws_its_constant_biases_with_its_sigma() {
        for grade in [ImuGrade::Paper, ImuGrade::Tactical] {
            let spec = grade.figures();
            let (mut g, mut a) = (Vec::new(), Vec::new());
            for seed in 0..2000 {
                let synth = ImuSynth::new(&spec, seed);
                g.extend(synth.initial_bias_g.iter());
                a.extend(synth.initial_bias_a.iter());
            }
            // 6000 draws: the sample σ is within 3 % of the true one (about 5 standard errors).
            let (sg, sa) = (rms(&g) / spec.gyro_bias(), rms(&a) / spec.accel_bias());
            assert!((sg - 1.0).abs() < 0.03, "{grade:?} gyro bias σ ratio {sg}");
            assert!((sa - 1.0).abs() < 0.03, "{grade:?} accel bias σ ratio {sa}");
        }
    }

    #[test]
    fn the_tactical_bias_random_walk_grows_with_its_density() {
        let scenario = Scenario::load("stationary").unwrap();
        let motion = scenario.motion().unwrap();
        let frame = EnuFrame::new(scenario.origin());
        let spec = ImuGrade::Tactical.figures();
        let steps = 2000;
        let (mut dg, mut da) = (Vec::new(), Vec::new());
        for seed in 0..40 {
            let mut synth = ImuSynth::new(&spec, seed);
            let mut t = motion.start_ns();
            for _ in 0..steps {
                synth.sample(&motion, &frame, t);
                t += synth.period_ns();
            }
            let (bg, ba) = synth.bias();
            dg.extend((bg - synth.initial_bias_g).iter());
            da.extend((ba - synth.initial_bias_a).iter());
        }
        // After n steps of dt the walk has σ = density·√(n·dt); 120 draws: within 25 %.
        let span = (steps as f64 / spec.rate_hz).sqrt();
        let rg = rms(&dg) / (spec.gyro_bias_walk() * span);
        let ra = rms(&da) / (spec.accel_bias_walk() * span);
        assert!((rg - 1.0).abs() < 0.25, "gyro walk ratio {rg}");
        assert!((ra - 1.0).abs() < 0.25, "accel walk ratio {ra}");
    }
}
