//! WGS-84 normal gravity.

use super::OMEGA_IE;
use super::wgs84::{A, B, E2, F, GM};

/// Normal gravity at the equator γ_e in m/s² (WGS-84).
const GAMMA_E: f64 = 9.780_325_335_9;
/// Somigliana constant k = (b γ_p)/(a γ_e) − 1.
const K_SOMIGLIANA: f64 = 0.001_931_852_652_41;
/// m = ω² a² b / GM.
const M: f64 = OMEGA_IE * OMEGA_IE * A * A * B / GM;

/// Magnitude of WGS-84 normal gravity (gravitation + centrifugal) in m/s² at geodetic latitude
/// `lat` (rad) and ellipsoidal height `h` (m): Somigliana's closed form on the ellipsoid, and the
/// second-order height expansion of NIMA TR8350.2 eq. (4-3) above or below it (the mine case:
/// h from −2 km to a few km, where it is accurate to < 1 µGal·km).
pub fn normal_gravity(lat: f64, h: f64) -> f64 {
    let s2 = lat.sin().powi(2);
    let gamma0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / (1.0 - E2 * s2).sqrt();
    gamma0 * (1.0 - 2.0 / A * (1.0 + F + M - 2.0 * F * s2) * h + 3.0 / (A * A) * h * h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_published_values() {
        // WGS-84 (TR8350.2 table 3.4): γ_e = 9.7803253359, γ_p = 9.8321849378 m/s².
        assert!((normal_gravity(0.0, 0.0) - 9.780_325_335_9).abs() < 1e-10);
        assert!((normal_gravity(std::f64::consts::FRAC_PI_2, 0.0) - 9.832_184_937_8).abs() < 1e-9);
        // Free-air gradient ≈ −3.086e-6 s⁻² at mid-latitudes.
        let lat = 45f64.to_radians();
        let grad = (normal_gravity(lat, 100.0) - normal_gravity(lat, 0.0)) / 100.0;
        assert!((grad + 3.086e-6).abs() < 0.01e-6, "{grad}");
    }
}
