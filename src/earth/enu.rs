//! The Earth-fixed frame G: East-North-Up tangent frame at a geodetic origin.

use super::wgs84::{Geodetic, ecef_to_geodetic, geodetic_to_ecef};
use super::{OMEGA_IE, normal_gravity};
use nalgebra::{Matrix3, Vector3};

/// G: the ENU frame at `origin`, fixed to the Earth. All poses, maps and targets live in it.
#[derive(Clone, Debug, PartialEq)]
pub struct EnuFrame {
    origin: Geodetic,
    ecef_origin: Vector3<f64>,
    /// Columns: east, north, up of the origin, in ECEF (`R_ecef_G`).
    r_ecef_g: Matrix3<f64>,
    earth_rate_g: Vector3<f64>,
}

/// `R_ecef_enu` at a latitude/longitude: columns east, north, up.
pub fn r_ecef_enu(lat: f64, lon: f64) -> Matrix3<f64> {
    let (sl, cl) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    Matrix3::new(-so, -sl * co, cl * co, co, -sl * so, cl * so, 0.0, cl, sl)
}

impl EnuFrame {
    pub fn new(origin: Geodetic) -> Self {
        let r_ecef_g = r_ecef_enu(origin.lat, origin.lon);
        Self {
            origin,
            ecef_origin: geodetic_to_ecef(&origin),
            r_ecef_g,
            earth_rate_g: Vector3::new(
                0.0,
                OMEGA_IE * origin.lat.cos(),
                OMEGA_IE * origin.lat.sin(),
            ),
        }
    }

    pub fn origin(&self) -> &Geodetic {
        &self.origin
    }

    /// `R_ecef_G`.
    pub fn rotation_ecef_g(&self) -> &Matrix3<f64> {
        &self.r_ecef_g
    }

    /// Geodetic → position in G (exact, through ECEF).
    pub fn to_enu(&self, g: &Geodetic) -> Vector3<f64> {
        self.r_ecef_g.transpose() * (geodetic_to_ecef(g) - self.ecef_origin)
    }

    /// Position in G → ECEF.
    pub fn to_ecef(&self, p_g: &Vector3<f64>) -> Vector3<f64> {
        self.ecef_origin + self.r_ecef_g * p_g
    }

    /// Position in G → geodetic (exact, through ECEF).
    pub fn to_geodetic(&self, p_g: &Vector3<f64>) -> Geodetic {
        ecef_to_geodetic(&self.to_ecef(p_g))
    }

    /// ω_ie^G = ω_ie (0, cos φ0, sin φ0): constant, since G is Earth-fixed.
    pub fn earth_rate(&self) -> Vector3<f64> {
        self.earth_rate_g
    }

    /// The local "up" (ellipsoid normal) at `p_g`, expressed in G.
    pub fn up_at(&self, p_g: &Vector3<f64>) -> Vector3<f64> {
        let g = self.to_geodetic(p_g);
        let up_ecef = r_ecef_enu(g.lat, g.lon).column(2).into_owned();
        self.r_ecef_g.transpose() * up_ecef
    }

    /// WGS-84 normal gravity vector g^G at `p_g` (gravitation plus centrifugal, the vector an
    /// accelerometer at rest measures minus the sign): magnitude from latitude and height of
    /// the point, direction along the point's own ellipsoid normal, so it tilts by ≈ d/R away
    /// from the origin (0.47 mrad at 3 km) instead of staying parallel to G's z.
    pub fn gravity(&self, p_g: &Vector3<f64>) -> Vector3<f64> {
        let g = self.to_geodetic(p_g);
        let up_ecef = r_ecef_enu(g.lat, g.lon).column(2).into_owned();
        self.r_ecef_g.transpose() * up_ecef * -normal_gravity(g.lat, g.h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> EnuFrame {
        EnuFrame::new(Geodetic::from_degrees(39.0, 110.3, 1200.0))
    }

    #[test]
    fn origin_maps_to_zero_and_roundtrips() {
        let f = frame();
        assert!(f.to_enu(f.origin()).norm() < 1e-9);
        for p in [
            Vector3::new(1000.0, -2500.0, -300.0),
            Vector3::new(-49_000.0, 50_000.0, 10.0),
        ] {
            let back = f.to_enu(&f.to_geodetic(&p));
            assert!((back - p).norm() < 1e-7, "{p:?} -> {back:?}");
        }
    }

    #[test]
    fn axes_point_east_north_up() {
        let f = frame();
        // A point 0.001° further east lies along +x, one further north along +y.
        let o = *f.origin();
        let e = f.to_enu(&Geodetic {
            lon: o.lon + 1e-5,
            ..o
        });
        assert!(e.x > 0.0 && e.y.abs() < 1e-3 * e.x && e.z.abs() < 1e-3 * e.x);
        let n = f.to_enu(&Geodetic {
            lat: o.lat + 1e-5,
            ..o
        });
        assert!(n.y > 0.0 && n.x.abs() < 1e-6 * n.y);
        let u = f.to_enu(&Geodetic { h: o.h + 10.0, ..o });
        assert!((u - Vector3::new(0.0, 0.0, 10.0)).norm() < 1e-9);
    }

    #[test]
    fn gravity_points_down_at_origin_and_follows_curvature() {
        let f = frame();
        let g0 = f.gravity(&Vector3::zeros());
        let gamma = normal_gravity(39f64.to_radians(), 1200.0);
        assert!((g0 - Vector3::new(0.0, 0.0, -gamma)).norm() < 1e-12);
        // 3 km east the plumb line tilts back toward the origin by ≈ 3000 / R (R ≈ 6.38e6 m).
        let g = f.gravity(&Vector3::new(3000.0, 0.0, 0.0));
        let tilt = (-g.x / g.norm()).asin();
        assert!((tilt - 3000.0 / 6.386e6).abs() < 0.01 * tilt, "tilt {tilt}");
        // 500 m deeper gravity is stronger by ≈ 3.086e-6 · 500.
        let g = f.gravity(&Vector3::new(0.0, 0.0, -500.0));
        assert!((g.norm() - gamma - 3.086e-6 * 500.0).abs() < 5e-6);
    }

    #[test]
    fn earth_rate_in_g() {
        let w = frame().earth_rate();
        assert!((w.norm() - OMEGA_IE).abs() < 1e-18);
        assert!((w.z / w.y - 39f64.to_radians().tan()).abs() < 1e-12);
        assert_eq!(w.x, 0.0);
    }
}
