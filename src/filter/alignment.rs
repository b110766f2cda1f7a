//! Static alignment: levelling from the mean specific force and heading by gyrocompassing from
//! the mean angular rate (TRIAD on the pair gravity / Earth rate).
//!
//! At rest the gyros measure Rᵀ ω_ie^G and the accelerometers Rᵀ (−g^G(p)), so R_GI is the
//! rotation that takes the body-frame pair (f̄, ω̄) onto (−g^G, ω_ie^G). Heading error is
//! limited by the east gyro bias: δψ ≈ b_east / (ω_ie cos φ) (0.07° for 0.015 °/h at 39° N);
//! tilt by the accelerometer bias: ≈ b_a / g.

use nalgebra::{Matrix3, Vector3};

/// Running sums of a static period (no allocation).
#[derive(Clone, Debug, Default)]
pub struct StaticAccumulator {
    sum_gyro: Vector3<f64>,
    sum_accel: Vector3<f64>,
    count: u64,
    first_t: Option<i64>,
    last_t: i64,
}

/// The result of a coarse alignment.
#[derive(Clone, Copy, Debug)]
pub struct CoarseAlignment {
    /// R_GI.
    pub r_g_i: Matrix3<f64>,
    pub mean_gyro: Vector3<f64>,
    pub mean_accel: Vector3<f64>,
    pub duration_s: f64,
    pub samples: u64,
}

impl StaticAccumulator {
    pub fn add(&mut self, t: i64, gyro: &Vector3<f64>, accel: &Vector3<f64>) {
        self.sum_gyro += gyro;
        self.sum_accel += accel;
        self.count += 1;
        self.first_t.get_or_insert(t);
        self.last_t = t;
    }

    pub fn samples(&self) -> u64 {
        self.count
    }

    pub fn duration_s(&self) -> f64 {
        self.first_t
            .map_or(0.0, |t0| (self.last_t - t0) as f64 * 1e-9)
    }

    /// Coarse alignment from the means so far. `gravity_g` is g^G at the vehicle's position and
    /// `earth_rate_g` ω_ie^G. None before any sample or when the pair is degenerate (at a pole,
    /// or with the Earth-rate compensation disabled, heading falls back to `fallback_heading`).
    pub fn align(
        &self,
        gravity_g: &Vector3<f64>,
        earth_rate_g: &Vector3<f64>,
        fallback_heading: f64,
    ) -> Option<CoarseAlignment> {
        if self.count == 0 {
            return None;
        }
        let n = self.count as f64;
        let mean_gyro = self.sum_gyro / n;
        let mean_accel = self.sum_accel / n;
        if mean_accel.norm() < 1.0 {
            return None; // not an accelerometer at rest on Earth
        }
        let r_g_i = if earth_rate_g.norm() > 0.0
            && mean_accel.cross(&mean_gyro).norm() > 1e-3 * mean_accel.norm() * earth_rate_g.norm()
        {
            triad(&mean_accel, &mean_gyro, &-gravity_g, earth_rate_g)
        } else {
            level_only(&mean_accel, &-gravity_g, fallback_heading)
        };
        Some(CoarseAlignment {
            r_g_i,
            mean_gyro,
            mean_accel,
            duration_s: self.duration_s(),
            samples: self.count,
        })
    }
}

/// Orthonormal triad of a primary and a secondary vector: (u, (u × s)/|…|, u × that).
fn triad_basis(primary: &Vector3<f64>, secondary: &Vector3<f64>) -> Matrix3<f64> {
    let u = primary.normalize();
    let e = secondary.cross(&u).normalize();
    let n = u.cross(&e);
    Matrix3::from_columns(&[e, n, u])
}

/// R with R·b1 ∥ r1 exactly and R·b2 as close to r2 as the pair allows.
pub fn triad(
    b1: &Vector3<f64>,
    b2: &Vector3<f64>,
    r1: &Vector3<f64>,
    r2: &Vector3<f64>,
) -> Matrix3<f64> {
    triad_basis(r1, r2) * triad_basis(b1, b2).transpose()
}

/// Levelling only, with a given heading (yaw of body x from east, counter-clockwise).
fn level_only(f: &Vector3<f64>, up_g: &Vector3<f64>, heading: f64) -> Matrix3<f64> {
    // Take the body x axis projected on the horizontal as the secondary vector.
    let x_ref = Vector3::new(heading.cos(), heading.sin(), 0.0);
    let basis_g = {
        let u = up_g.normalize();
        let e = (x_ref - u * u.dot(&x_ref)).normalize();
        Matrix3::from_columns(&[e, u.cross(&e), u])
    };
    let basis_b = {
        let u = f.normalize();
        let x = Vector3::x();
        let e = (x - u * u.dot(&x)).normalize();
        Matrix3::from_columns(&[e, u.cross(&e), u])
    };
    basis_g * basis_b.transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::{EnuFrame, Geodetic};
    use crate::math::so3;

    #[test]
    fn noise_free_alignment_recovers_attitude_exactly() {
        let frame = EnuFrame::new(Geodetic::from_degrees(39.0, 110.0, 1200.0));
        let p = Vector3::new(250.0, -40.0, -300.0);
        let g = frame.gravity(&p);
        let w = frame.earth_rate();
        for rpy in [(0.0, 0.0, 0.3), (0.02, -0.05, 2.5), (0.1, 0.08, -1.7)] {
            let r_true = nalgebra::Rotation3::from_euler_angles(rpy.0, rpy.1, rpy.2).into_inner();
            let mut acc = StaticAccumulator::default();
            for k in 0..100 {
                acc.add(
                    k * 10_000_000,
                    &(r_true.transpose() * w),
                    &(r_true.transpose() * -g),
                );
            }
            let a = acc.align(&g, &w, 0.0).unwrap();
            let err = so3::log(&(r_true.transpose() * a.r_g_i)).norm();
            assert!(err < 1e-12, "attitude error {err}");
        }
    }

    #[test]
    fn east_gyro_bias_gives_the_textbook_heading_error() {
        let lat = 39f64.to_radians();
        let frame = EnuFrame::new(Geodetic {
            lat,
            lon: 1.9,
            h: 0.0,
        });
        let (g, w) = (frame.gravity(&Vector3::zeros()), frame.earth_rate());
        let r_true = Matrix3::identity(); // body x east, y north
        let bias = 0.015 * crate::config::DEG_PER_HOUR;
        let mut acc = StaticAccumulator::default();
        acc.add(
            0,
            &(r_true.transpose() * w + Vector3::new(bias, 0.0, 0.0)),
            &(r_true.transpose() * -g),
        );
        let a = acc.align(&g, &w, 0.0).unwrap();
        let yaw_err = so3::log(&(r_true.transpose() * a.r_g_i)).z.abs();
        let theory = bias / (crate::earth::OMEGA_IE * lat.cos());
        assert!(
            (yaw_err - theory).abs() < 0.01 * theory,
            "{yaw_err} vs {theory}"
        );
    }
}
