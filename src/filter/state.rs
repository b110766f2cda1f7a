//! Nominal state and the 22-dim error state.
//!
//! Error state (docs/conventions.md, rotations right-multiplicative): `δx = [δp, δθ, δv, δb_g,
//! δb_a, δs, δφ_m, δρ_m]` with `R_true = R · Exp(δθ)`, the other parts additive; `s` is the wheel
//! scale factor (true speed = s · speed from the nominal radius), which the simulator's tyre
//! wear makes necessary.
//!
//! `(δφ_m, δρ_m)` is the drift of the local LiDAR map's pose in G since the map was started.
//! The map is built from the filter's own poses and renewed as the vehicle drives on, so it
//! wanders from where it was started as any LiDAR odometry drifts, and the LiDAR measures the
//! vehicle against the map, not against G: modelled so, the LiDAR holds the vehicle to the map
//! over seconds and the INS (the FOG's heading) holds the map over kilometres. (The start
//! pose's own error in G is carried by `Eskf::start_map` as a considered covariance.) The
//! drift is a rotation about an anchor point near the vehicle and a translation: a map point
//! believed at q is truly at `Exp(δφ_m)(q − c) + c + δρ_m` (rotating about G's origin,
//! kilometres away, would tie the two together).

use crate::ins::NavState;
use crate::math::so3;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Dimension of the error state.
pub const N: usize = 22;
pub type Cov = SMatrix<f64, N, N>;
pub type ErrorVec = SVector<f64, N>;

/// Offsets of the error-state blocks.
pub mod idx {
    pub const P: usize = 0;
    pub const TH: usize = 3;
    pub const V: usize = 6;
    pub const BG: usize = 9;
    pub const BA: usize = 12;
    pub const S: usize = 15;
    /// The local map's rotation error (in G, about the anchor) and translation error.
    pub const MR: usize = 16;
    pub const MT: usize = 19;
}

/// The local LiDAR map's pose in G: a point stored at q_M in the map is at `r q_M + t` in G.
/// `anchor` (in G) is the point the map's rotation error turns about (see the module).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapFrame {
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
    pub anchor: Vector3<f64>,
}

impl Default for MapFrame {
    fn default() -> Self {
        Self {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
            anchor: Vector3::zeros(),
        }
    }
}

impl MapFrame {
    /// The map point `q_m` in G.
    pub fn to_g(&self, q_m: &Vector3<f64>) -> Vector3<f64> {
        self.r * q_m + self.t
    }
    /// The pose `(R, p)` of I in G as a pose in the map.
    pub fn pose_in_map(&self, r: &Matrix3<f64>, p: &Vector3<f64>) -> (Matrix3<f64>, Vector3<f64>) {
        let r_t = self.r.transpose();
        (r_t * r, r_t * (p - self.t))
    }
    /// `self ⊞ (δφ, δρ)`: the map turned by δφ about the anchor and moved by δρ.
    fn boxplus(&self, phi: &Vector3<f64>, rho: &Vector3<f64>) -> MapFrame {
        let e = so3::exp(phi);
        MapFrame {
            r: e * self.r,
            t: e * (self.t - self.anchor) + self.anchor + rho,
            anchor: self.anchor,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct State {
    pub nav: NavState,
    pub b_g: Vector3<f64>,
    pub b_a: Vector3<f64>,
    /// Wheel scale factor s (1 = nominal radius exact).
    pub scale: f64,
    /// The local LiDAR map's pose in G.
    pub map: MapFrame,
}

impl State {
    pub fn new(p: Vector3<f64>, r: Matrix3<f64>, v: Vector3<f64>) -> Self {
        Self {
            nav: NavState { p, r, v },
            b_g: Vector3::zeros(),
            b_a: Vector3::zeros(),
            scale: 1.0,
            map: MapFrame::default(),
        }
    }

    /// `x ⊞ δx`.
    pub fn boxplus(&self, dx: &ErrorVec) -> State {
        let v3 = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        State {
            nav: NavState {
                p: self.nav.p + v3(idx::P),
                r: self.nav.r * so3::exp(&v3(idx::TH)),
                v: self.nav.v + v3(idx::V),
            },
            b_g: self.b_g + v3(idx::BG),
            b_a: self.b_a + v3(idx::BA),
            scale: self.scale + dx[idx::S],
            map: self.map.boxplus(&v3(idx::MR), &v3(idx::MT)),
        }
    }

    /// `x ⊟ y`, the error state that takes y to x.
    pub fn boxminus(&self, y: &State) -> ErrorVec {
        let mut d = ErrorVec::zeros();
        d.fixed_rows_mut::<3>(idx::P)
            .copy_from(&(self.nav.p - y.nav.p));
        d.fixed_rows_mut::<3>(idx::TH)
            .copy_from(&so3::log(&(y.nav.r.transpose() * self.nav.r)));
        d.fixed_rows_mut::<3>(idx::V)
            .copy_from(&(self.nav.v - y.nav.v));
        d.fixed_rows_mut::<3>(idx::BG)
            .copy_from(&(self.b_g - y.b_g));
        d.fixed_rows_mut::<3>(idx::BA)
            .copy_from(&(self.b_a - y.b_a));
        d[idx::S] = self.scale - y.scale;
        // Inverse of MapFrame::boxplus about y's anchor.
        let phi = so3::log(&(self.map.r * y.map.r.transpose()));
        let c = y.map.anchor;
        let rho = self.map.t - (so3::exp(&phi) * (y.map.t - c) + c);
        d.fixed_rows_mut::<3>(idx::MR).copy_from(&phi);
        d.fixed_rows_mut::<3>(idx::MT).copy_from(&rho);
        d
    }

    pub fn is_finite(&self) -> bool {
        self.nav
            .p
            .iter()
            .chain(self.nav.v.iter())
            .chain(self.nav.r.iter())
            .chain(self.b_g.iter())
            .chain(self.b_a.iter())
            .all(|v| v.is_finite())
            && self.scale.is_finite()
            && self
                .map
                .r
                .iter()
                .chain(self.map.t.iter())
                .all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxplus_boxminus_invert() {
        let mut x = State::new(
            Vector3::new(1.0, 2.0, 3.0),
            so3::exp(&Vector3::new(0.1, -0.4, 2.0)),
            Vector3::new(3.0, 0.0, 0.1),
        );
        x.map = MapFrame {
            r: so3::exp(&Vector3::new(0.01, 0.02, -0.3)),
            t: Vector3::new(-4.0, 7.0, 0.5),
            anchor: Vector3::new(300.0, -120.0, 10.0),
        };
        let mut dx = ErrorVec::zeros();
        for i in 0..N {
            dx[i] = 0.01 * (i as f64 + 1.0) * if i % 2 == 0 { 1.0 } else { -1.0 };
        }
        let y = x.boxplus(&dx);
        assert!((y.boxminus(&x) - dx).norm() < 1e-12);
    }

    /// The map's error turns the map about the anchor, not about G's origin: a map point at the
    /// anchor stays, one 10 m east of it moves 1 cm north for 1 mrad about up.
    #[test]
    fn map_error_turns_the_map_about_its_anchor() {
        let mut x = State::new(Vector3::zeros(), Matrix3::identity(), Vector3::zeros());
        x.map.anchor = Vector3::new(1000.0, -50.0, 3.0);
        let mut dx = ErrorVec::zeros();
        dx[idx::MR + 2] = 1e-3;
        dx[idx::MT] = 0.2;
        let y = x.boxplus(&dx);
        let a = x.map.anchor;
        assert!((y.map.to_g(&a) - (a + Vector3::new(0.2, 0.0, 0.0))).norm() < 1e-12);
        let east = a + Vector3::new(10.0, 0.0, 0.0);
        let moved = y.map.to_g(&east) - x.map.to_g(&east);
        assert!(
            (moved - Vector3::new(0.2 - 5e-6, 0.01, 0.0)).norm() < 1e-8,
            "{moved}"
        );
        // The vehicle's pose in the map is its pose in G seen from the map.
        let (r, p) = y.map.pose_in_map(&Matrix3::identity(), &east);
        assert!((y.map.to_g(&p) - east).norm() < 1e-9);
        assert!((y.map.r * r - Matrix3::identity()).norm() < 1e-12);
    }
}
