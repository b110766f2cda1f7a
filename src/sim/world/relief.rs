//! Smooth, bounded, seeded wall relief: a sum of plane waves in world coordinates.
//!
//! A function of the world position (not of a roadway's own coordinates), so where two roadways
//! meet their walls are displaced consistently.

use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Plane waves in the sum: enough that the pattern does not look periodic along a corridor.
const WAVES: usize = 8;

/// The unit relief field f(p) ∈ [−1, 1]; a surface with amplitude A and wavelength λ is moved
/// inward by A · f(p / λ).
#[derive(Clone, Debug)]
pub struct ReliefField {
    /// Wave vectors for λ = 1 m (rad/m) and phases.
    k: [[f64; 3]; WAVES],
    phase: [f64; WAVES],
    weight: [f64; WAVES],
}

impl ReliefField {
    /// Draws the field from its own RNG stream, so it does not depend on what else is seeded.
    pub fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(crate::sim::world::RNG_STREAM_RELIEF);
        let mut k = [[0.0; 3]; WAVES];
        let mut phase = [0.0; WAVES];
        let mut weight = [0.0; WAVES];
        let mut total = 0.0;
        for i in 0..WAVES {
            // Direction uniform on the sphere, wavelength 0.6..1.6 × λ.
            let z: f64 = rng.random_range(-1.0..1.0);
            let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let r = (1.0 - z * z).sqrt();
            let scale: f64 = rng.random_range(0.6..1.6);
            let kk = std::f64::consts::TAU / scale;
            k[i] = [kk * r * a.cos(), kk * r * a.sin(), kk * z];
            phase[i] = rng.random_range(0.0..std::f64::consts::TAU);
            weight[i] = rng.random_range(0.5..1.0);
            total += weight[i];
        }
        // Normalised so |f| ≤ 1 exactly (the bound the validation relies on).
        for w in &mut weight {
            *w /= total;
        }
        ReliefField { k, phase, weight }
    }

    /// Inward displacement at p for a surface of this amplitude and wavelength, m.
    #[inline]
    pub fn displacement(&self, p: &Vector3<f64>, amplitude: f64, wavelength: f64) -> f64 {
        if amplitude == 0.0 {
            return 0.0;
        }
        let inv = 1.0 / wavelength;
        let mut s = 0.0;
        for i in 0..WAVES {
            let k = self.k[i];
            s += self.weight[i]
                * ((k[0] * p.x + k[1] * p.y + k[2] * p.z) * inv + self.phase[i]).sin();
        }
        amplitude * s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounded_smooth_and_seeded() {
        let f = ReliefField::new(7);
        let g = ReliefField::new(7);
        let h = ReliefField::new(8);
        let mut max: f64 = 0.0;
        let mut max_step: f64 = 0.0;
        let mut differs = false;
        for i in 0..5000 {
            let p = Vector3::new(i as f64 * 0.05, 3.0, 1.0);
            let q = Vector3::new(i as f64 * 0.05 + 0.05, 3.0, 1.0);
            let d = f.displacement(&p, 0.05, 2.0);
            assert_eq!(d, g.displacement(&p, 0.05, 2.0));
            differs |= d != h.displacement(&p, 0.05, 2.0);
            max = max.max(d.abs());
            max_step = max_step.max((f.displacement(&q, 0.05, 2.0) - d).abs());
        }
        assert!(
            max <= 0.05 && max > 0.02,
            "bounded by the amplitude, and uses it: {max}"
        );
        // Slope ≤ A·2π/(0.6λ) ≈ 0.26 → over 5 cm at most 1.3 cm.
        assert!(max_step < 0.014, "smooth: {max_step}");
        assert!(differs);
    }
}
