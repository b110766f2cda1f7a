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

/// The relief field along one ray `p(t) = o + t·d` for one wavelength: each wave's phase is
/// `psi + omega·t`. Evaluating it costs eight polynomial sincos, no libm call.
#[derive(Clone, Copy, Debug)]
pub struct RayWaves {
    psi: [f64; WAVES],
    omega: [f64; WAVES],
    weight: [f64; WAVES],
    /// wᵢ·kᵢ/λ, for the gradient.
    wk: [[f64; 3]; WAVES],
    /// Σ wᵢ|ωᵢ|: bound on |f'(t)| along the ray.
    pub slope_bound: f64,
    /// Σ wᵢωᵢ²: bound on |f''(t)| along the ray.
    pub curvature_bound: f64,
    /// Σ wᵢ|ωᵢ|³: bound on the third derivative of f along the ray.
    pub cubic_bound: f64,
}

impl RayWaves {
    /// f(t) and f'(t) (unit amplitude: multiply by the amplitude).
    #[inline]
    pub fn eval(&self, t: f64) -> (f64, f64) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2. Same operations (no FMA), so the same bits.
                return unsafe { self.eval_avx2(t) };
            }
        }
        self.eval_impl(t)
    }

    /// f, f', f'' at t, and the gradient ∇f of the field at the point (unit amplitude).
    #[inline]
    pub fn eval2(&self, t: f64) -> (f64, f64, f64, Vector3<f64>) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: as in `eval`.
                return unsafe { self.eval2_avx2(t) };
            }
        }
        self.eval2_impl(t)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn eval_avx2(&self, t: f64) -> (f64, f64) {
        self.eval_impl(t)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn eval2_avx2(&self, t: f64) -> (f64, f64, f64, Vector3<f64>) {
        self.eval2_impl(t)
    }

    #[inline(always)]
    fn eval_impl(&self, t: f64) -> (f64, f64) {
        let mut x = [0.0; WAVES];
        for i in 0..WAVES {
            x[i] = self.psi[i] + self.omega[i] * t;
        }
        let (s, c) = sincos8_impl(&x);
        let (mut f, mut df) = (0.0, 0.0);
        for i in 0..WAVES {
            f += self.weight[i] * s[i];
            df += self.weight[i] * self.omega[i] * c[i];
        }
        (f, df)
    }

    #[inline(always)]
    fn eval2_impl(&self, t: f64) -> (f64, f64, f64, Vector3<f64>) {
        let mut x = [0.0; WAVES];
        for i in 0..WAVES {
            x[i] = self.psi[i] + self.omega[i] * t;
        }
        let (s, c) = sincos8_impl(&x);
        let (mut f, mut df, mut ddf) = (0.0, 0.0, 0.0);
        let mut g = [0.0; 3];
        for i in 0..WAVES {
            f += self.weight[i] * s[i];
            df += self.weight[i] * self.omega[i] * c[i];
            ddf -= self.weight[i] * self.omega[i] * self.omega[i] * s[i];
            for k in 0..3 {
                g[k] += self.wk[i][k] * c[i];
            }
        }
        (f, df, ddf, Vector3::from(g))
    }
}

impl ReliefField {
    /// The field along the ray `o + t·d` for surfaces of this wavelength.
    pub fn along(&self, o: &Vector3<f64>, d: &Vector3<f64>, wavelength: f64) -> RayWaves {
        let inv = 1.0 / wavelength;
        let mut psi = [0.0; WAVES];
        let mut omega = [0.0; WAVES];
        let mut wk = [[0.0; 3]; WAVES];
        let (mut sb, mut cb, mut kb) = (0.0, 0.0, 0.0);
        for i in 0..WAVES {
            let k = self.k[i];
            wk[i] = [
                self.weight[i] * k[0] * inv,
                self.weight[i] * k[1] * inv,
                self.weight[i] * k[2] * inv,
            ];
            psi[i] = (k[0] * o.x + k[1] * o.y + k[2] * o.z) * inv + self.phase[i];
            omega[i] = (k[0] * d.x + k[1] * d.y + k[2] * d.z) * inv;
            sb += self.weight[i] * omega[i].abs();
            cb += self.weight[i] * omega[i] * omega[i];
            kb += self.weight[i] * (omega[i] * omega[i] * omega[i]).abs();
        }
        RayWaves {
            psi,
            omega,
            weight: self.weight,
            wk,
            slope_bound: sb,
            curvature_bound: cb,
            cubic_bound: kb,
        }
    }

    /// Gradient of the displacement at p, 1/m × m (for surface normals).
    pub fn gradient(&self, p: &Vector3<f64>, amplitude: f64, wavelength: f64) -> Vector3<f64> {
        if amplitude == 0.0 {
            return Vector3::zeros();
        }
        let inv = 1.0 / wavelength;
        let mut x = [0.0; WAVES];
        for i in 0..WAVES {
            let k = self.k[i];
            x[i] = (k[0] * p.x + k[1] * p.y + k[2] * p.z) * inv + self.phase[i];
        }
        let (_, c) = sincos8(&x);
        let mut g = Vector3::zeros();
        for i in 0..WAVES {
            let k = self.k[i];
            g += Vector3::new(k[0], k[1], k[2]) * (self.weight[i] * c[i] * inv);
        }
        g * amplitude
    }
}

/// sin and cos of eight arguments: Cody–Waite reduction by π/2, Taylor polynomials on
/// [−π/4, π/4] (truncation < 3e-15), branch-free so the loop vectorises. Agrees with libm to
/// ~1e-14 for |x| up to ~1e6.
#[inline]
pub fn sincos8(x: &[f64; WAVES]) -> ([f64; WAVES], [f64; WAVES]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2. Same operations (no FMA), so the same bits.
            return unsafe { sincos8_avx2(x) };
        }
    }
    sincos8_impl(x)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sincos8_avx2(x: &[f64; WAVES]) -> ([f64; WAVES], [f64; WAVES]) {
    sincos8_impl(x)
}

#[inline(always)]
fn sincos8_impl(x: &[f64; WAVES]) -> ([f64; WAVES], [f64; WAVES]) {
    // π/2 = PIO2_1 + PIO2_2 + PIO2_3 (fdlibm's split: the first parts have trailing zeros so
    // n·PIO2_k is exact for |n| < 2^20).
    const PIO2_1: f64 = 1.570_796_326_734_125_614_17e0;
    const PIO2_2: f64 = 6.077_100_506_303_965_976_6e-11;
    const PIO2_3: f64 = 2.022_266_248_795_950_732_4e-21;
    const INV_PIO2: f64 = std::f64::consts::FRAC_2_PI;
    // Adding and subtracting 1.5·2^52 rounds to the nearest integer (|x| < 2^51).
    const ROUND: f64 = 6_755_399_441_055_744.0;
    let mut s = [0.0; WAVES];
    let mut c = [0.0; WAVES];
    for i in 0..WAVES {
        let n = (x[i] * INV_PIO2 + ROUND) - ROUND;
        let r = ((x[i] - n * PIO2_1) - n * PIO2_2) - n * PIO2_3;
        let z = r * r;
        // sin r = r (1 − z/3! + z²/5! − …), cos r = 1 − z/2! + z²/4! − …
        let ps = 1.0
            + z * (-1.0 / 6.0
                + z * (1.0 / 120.0
                    + z * (-1.0 / 5040.0
                        + z * (1.0 / 362_880.0
                            + z * (-1.0 / 39_916_800.0
                                + z * (1.0 / 6_227_020_800.0
                                    + z * (-1.0 / 1_307_674_368_000.0)))))));
        let pc = 1.0
            + z * (-0.5
                + z * (1.0 / 24.0
                    + z * (-1.0 / 720.0
                        + z * (1.0 / 40_320.0
                            + z * (-1.0 / 3_628_800.0
                                + z * (1.0 / 479_001_600.0 + z * (-1.0 / 87_178_291_200.0)))))));
        let sr = r * ps;
        // Quadrant q = n mod 4: (sin, cos) of r + q·π/2.
        let q = (n as i32) & 3;
        let (a, b) = if q & 1 != 0 { (pc, sr) } else { (sr, pc) };
        let sa = if q & 2 != 0 { -a } else { a };
        let cb = if (q + 1) & 2 != 0 { -b } else { b };
        s[i] = sa;
        c[i] = cb;
    }
    (s, c)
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

    #[test]
    fn fast_sincos_matches_libm_and_ray_waves_match_the_field() {
        let mut worst: f64 = 0.0;
        for i in 0..200_000 {
            let x = (i as f64 - 100_000.0) * 0.0731 + 1e-3 * (i % 7) as f64;
            let mut a = [0.0; WAVES];
            for (k, v) in a.iter_mut().enumerate() {
                *v = x * (1.0 + k as f64 * 0.37);
            }
            let (s, c) = sincos8(&a);
            for k in 0..WAVES {
                worst = worst
                    .max((s[k] - a[k].sin()).abs())
                    .max((c[k] - a[k].cos()).abs());
            }
        }
        assert!(worst < 1e-14, "{worst}");
        let f = ReliefField::new(3);
        let o = Vector3::new(1234.5, -321.0, 12.0);
        let d = Vector3::new(0.3, 0.8, -0.2).normalize();
        let w = f.along(&o, &d, 2.5);
        for i in 0..100 {
            let t = i as f64 * 0.37;
            let p = o + d * t;
            let (v, dv) = w.eval(t);
            assert!((v * 0.07 - f.displacement(&p, 0.07, 2.5)).abs() < 1e-13);
            let g = f.gradient(&p, 0.07, 2.5);
            assert!((dv * 0.07 - g.dot(&d)).abs() < 1e-12);
            assert!(dv.abs() <= w.slope_bound + 1e-12);
        }
    }
}
