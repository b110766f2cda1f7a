//! WGS-84 geodetic ↔ ECEF.

use nalgebra::Vector3;

/// Semi-major axis a in m.
pub const A: f64 = 6_378_137.0;
/// Flattening f.
pub const F: f64 = 1.0 / 298.257_223_563;
/// First eccentricity squared e² = f (2 − f).
pub const E2: f64 = F * (2.0 - F);
/// Semi-minor axis b = a (1 − f).
pub const B: f64 = A * (1.0 - F);
/// Geocentric gravitational constant GM in m³/s² (WGS-84, with atmosphere).
pub const GM: f64 = 3.986_004_418e14;

/// A point on or near the WGS-84 ellipsoid: geodetic latitude and longitude in radians,
/// ellipsoidal height in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Geodetic {
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
}

impl Geodetic {
    pub fn from_degrees(lat_deg: f64, lon_deg: f64, h: f64) -> Self {
        Self {
            lat: lat_deg.to_radians(),
            lon: lon_deg.to_radians(),
            h,
        }
    }
    pub fn lat_deg(&self) -> f64 {
        self.lat.to_degrees()
    }
    pub fn lon_deg(&self) -> f64 {
        self.lon.to_degrees()
    }
}

/// Prime-vertical radius of curvature N(φ).
#[inline]
pub fn prime_vertical_radius(sin_lat: f64) -> f64 {
    A / (1.0 - E2 * sin_lat * sin_lat).sqrt()
}

/// Geodetic → ECEF (exact).
pub fn geodetic_to_ecef(g: &Geodetic) -> Vector3<f64> {
    let (sl, cl) = g.lat.sin_cos();
    let (so, co) = g.lon.sin_cos();
    let n = prime_vertical_radius(sl);
    Vector3::new(
        (n + g.h) * cl * co,
        (n + g.h) * cl * so,
        (n * (1.0 - E2) + g.h) * sl,
    )
}

/// ECEF → geodetic by fixed-point iteration on the latitude (Bowring's start), with the
/// height formula `h = p cos φ + z sin φ − a √(1 − e² sin² φ)`, stable at every latitude.
/// Converges to below 1e-15 rad (sub-nanometre) in ≤ 4 iterations for points within ±100 km
/// of the ellipsoid.
pub fn ecef_to_geodetic(x: &Vector3<f64>) -> Geodetic {
    let p = x.x.hypot(x.y);
    let lon = x.y.atan2(x.x);
    // Bowring's parametric start: exact on the ellipsoid to ~1e-10 rad already.
    let ep2 = E2 / (1.0 - E2);
    let beta = (x.z * A).atan2(p * B);
    let (sb, cb) = beta.sin_cos();
    let mut lat = (x.z + ep2 * B * sb * sb * sb).atan2(p - E2 * A * cb * cb * cb);
    for _ in 0..5 {
        let (sl, cl) = lat.sin_cos();
        let n = prime_vertical_radius(sl);
        let h = p * cl + x.z * sl - A * (1.0 - E2 * sl * sl).sqrt();
        let next = x.z.atan2(p * (1.0 - E2 * n / (n + h)));
        let done = (next - lat).abs() < 1e-15;
        lat = next;
        if done {
            break;
        }
    }
    let (sl, cl) = lat.sin_cos();
    let h = p * cl + x.z * sl - A * (1.0 - E2 * sl * sl).sqrt();
    Geodetic { lat, lon, h }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_points() {
        // On the equator at the prime meridian: x = a.
        let x = geodetic_to_ecef(&Geodetic::from_degrees(0.0, 0.0, 0.0));
        assert!((x - Vector3::new(A, 0.0, 0.0)).norm() < 1e-9);
        // The north pole: z = b.
        let x = geodetic_to_ecef(&Geodetic::from_degrees(90.0, 0.0, 0.0));
        assert!(x.x.abs() < 1e-9 && (x.z - B).abs() < 1e-9);
    }

    #[test]
    fn roundtrip_everywhere() {
        for lat in (-90..=90).step_by(5) {
            for lon in (-180..180).step_by(30) {
                for h in [-5000.0, -800.0, 0.0, 1200.0, 50_000.0] {
                    let g = Geodetic::from_degrees(lat as f64, lon as f64, h);
                    let back = ecef_to_geodetic(&geodetic_to_ecef(&g));
                    let x0 = geodetic_to_ecef(&g);
                    let x1 = geodetic_to_ecef(&back);
                    assert!((x0 - x1).norm() < 1e-8, "{g:?} -> {back:?}");
                    assert!((back.h - h).abs() < 1e-8);
                }
            }
        }
    }
}
