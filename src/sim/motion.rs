//! Analytic kinematics of the odometer O and the body I: the route geometry composed with the
//! speed profile. O drives along the path with x_O on the 3-D tangent, y_O horizontal (no roll),
//! so its lateral and vertical velocities are exactly zero (the non-holonomic constraints);
//! I follows rigidly through T_O_I = T_I_O⁻¹.
//!
//! With T = dp/dσ = (cos ψ, sin ψ, g) and σ(t) from the profile:
//!   v = T σ̇,  a = T' σ̇² + T σ̈,  R_GO = Rz(ψ) · Ry(−θ), θ = atan g,
//!   ω_O = (ψ̇ sin θ, −θ̇, ψ̇ cos θ),  ψ̇ = κ σ̇,  θ̇ = g'/(1+g²) σ̇.

use super::route::Route;
use super::speed::SpeedProfile;
use crate::sensors::TimeNs;
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

/// Kinematic state of a frame F moving in G.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KinematicState {
    /// Position of F in G.
    pub p: Vector3<f64>,
    /// Velocity of F in G.
    pub v: Vector3<f64>,
    /// Acceleration of F in G (relative to the Earth-fixed frame G).
    pub a: Vector3<f64>,
    /// R_G_F.
    pub rot: Matrix3<f64>,
    /// ω_GF^F: angular rate of F relative to G, in F.
    pub omega: Vector3<f64>,
    /// dω_GF^F/dt.
    pub omega_dot: Vector3<f64>,
}

impl KinematicState {
    /// T_G_F.
    pub fn pose(&self) -> Isometry3<f64> {
        let q = UnitQuaternion::from_matrix(&self.rot);
        Isometry3::from_parts(Translation3::from(self.p), q)
    }
}

/// The vehicle's motion over the whole scenario.
#[derive(Clone, Debug)]
pub struct Motion {
    route: Route,
    profile: SpeedProfile,
    r_io: Matrix3<f64>,
    p_oi: Vector3<f64>,
    start_ns: TimeNs,
}

fn rot_z(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

fn rot_y(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

impl Motion {
    /// `t_i_o`: pose of O in I. `start_ns`: time of t = 0 (the first instant of the static start).
    pub fn new(
        route: Route,
        profile: SpeedProfile,
        t_i_o: &Isometry3<f64>,
        start_ns: TimeNs,
    ) -> Self {
        let r_io = *t_i_o.rotation.to_rotation_matrix().matrix();
        let p_oi = -(r_io.transpose() * t_i_o.translation.vector);
        Self {
            route,
            profile,
            r_io,
            p_oi,
            start_ns,
        }
    }

    pub fn route(&self) -> &Route {
        &self.route
    }

    pub fn profile(&self) -> &SpeedProfile {
        &self.profile
    }

    /// Time of t = 0, ns since the Unix epoch.
    pub fn start_ns(&self) -> TimeNs {
        self.start_ns
    }

    /// Duration in seconds.
    pub fn duration_s(&self) -> f64 {
        self.profile.duration()
    }

    /// Time of the end of the motion, ns since the Unix epoch.
    pub fn end_ns(&self) -> TimeNs {
        self.start_ns + (self.profile.duration() * 1e9).floor() as TimeNs
    }

    /// Seconds since t = 0 for an absolute time.
    pub fn rel_s(&self, t_ns: TimeNs) -> f64 {
        (t_ns - self.start_ns) as f64 * 1e-9
    }

    /// State of O at t seconds after the start.
    pub fn odometer_at(&self, t: f64) -> KinematicState {
        let pr = self.profile.at(t);
        let g = self.route.eval(pr.sigma);
        let (sd, sdd) = (pr.speed, pr.accel);
        let (sp, cp) = g.heading.sin_cos();
        let tangent = Vector3::new(cp, sp, g.grade);
        let tangent_rate = Vector3::new(-sp * g.curvature, cp * g.curvature, g.grade_rate);
        let v = tangent * sd;
        let a = tangent_rate * (sd * sd) + tangent * sdd;
        let theta = g.grade.atan();
        let (st, ct) = theta.sin_cos();
        let q = 1.0 + g.grade * g.grade;
        let yaw_rate = g.curvature * sd;
        let yaw_accel = g.curvature_rate * sd * sd + g.curvature * sdd;
        let pitch_rate = g.grade_rate / q * sd;
        let pitch_accel =
            (g.grade_accel / q - 2.0 * g.grade * g.grade_rate * g.grade_rate / (q * q)) * sd * sd
                + g.grade_rate / q * sdd;
        KinematicState {
            p: g.p,
            v,
            a,
            rot: rot_z(g.heading) * rot_y(-theta),
            omega: Vector3::new(yaw_rate * st, -pitch_rate, yaw_rate * ct),
            omega_dot: Vector3::new(
                yaw_accel * st + yaw_rate * pitch_rate * ct,
                -pitch_accel,
                yaw_accel * ct - yaw_rate * pitch_rate * st,
            ),
        }
    }

    /// State of the body frame I at t seconds after the start (rigid lever arm from O).
    pub fn state_at(&self, t: f64) -> KinematicState {
        let o = self.odometer_at(t);
        let r = self.p_oi;
        let w_x_r = o.omega.cross(&r);
        KinematicState {
            p: o.p + o.rot * r,
            v: o.v + o.rot * w_x_r,
            a: o.a + o.rot * (o.omega_dot.cross(&r) + o.omega.cross(&w_x_r)),
            rot: o.rot * self.r_io.transpose(),
            omega: self.r_io * o.omega,
            omega_dot: self.r_io * o.omega_dot,
        }
    }

    /// State of I at an absolute time.
    pub fn state_at_ns(&self, t_ns: TimeNs) -> KinematicState {
        self.state_at(self.rel_s(t_ns))
    }

    /// T_G_I at an absolute time.
    pub fn pose_at_ns(&self, t_ns: TimeNs) -> Isometry3<f64> {
        self.state_at_ns(t_ns).pose()
    }

    /// Rolling speeds (m/s, along x_O) of the left and right wheel contact points at ±track/2
    /// along y_O: v_x ∓ ω_z · track/2.
    pub fn wheel_speeds(&self, t: f64, track: f64) -> (f64, f64) {
        let o = self.odometer_at(t);
        let vx = o.rot.column(0).dot(&o.v);
        let half = 0.5 * track;
        (vx - o.omega.z * half, vx + o.omega.z * half)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::speed::{Constraint, Limits};

    fn motion(t_i_o: Isometry3<f64>) -> Motion {
        let wps = vec![
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(40.0, 0.0, -3.0),
            Vector3::new(40.0, 30.0, -3.0),
            Vector3::new(80.0, 30.0, 0.0),
        ];
        let route = Route::new(&wps, 5.0, 8.0).unwrap();
        let turn_speed = 0.5 * 5.0;
        let holds: Vec<Constraint> = route
            .turns()
            .iter()
            .map(|&(_, s0, s1)| Constraint::Hold {
                sigma0: s0,
                sigma1: s1,
                speed: turn_speed,
            })
            .collect();
        let profile = SpeedProfile::plan(
            route.length(),
            3.0,
            2.0,
            1.0,
            &holds,
            Limits {
                max_accel: 0.5,
                max_jerk: 0.5,
            },
        )
        .unwrap();
        Motion::new(route, profile, &t_i_o, 0)
    }

    fn lever() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(-0.8, 0.1, -0.5),
            UnitQuaternion::from_euler_angles(0.01, -0.02, 0.03),
        )
    }

    #[test]
    fn derivatives_of_the_body_match_finite_differences() {
        let m = motion(lever());
        let h = 1e-4;
        let mut t = 0.5;
        while t < m.duration_s() - 0.5 {
            let (a, b, c) = (m.state_at(t - h), m.state_at(t + h), m.state_at(t));
            let v_fd = (b.p - a.p) / (2.0 * h);
            let a_fd = (b.v - a.v) / (2.0 * h);
            assert!((v_fd - c.v).norm() < 1e-6, "t={t}: v {v_fd} vs {}", c.v);
            assert!((a_fd - c.a).norm() < 1e-5, "t={t}: a {a_fd} vs {}", c.a);
            // R_GI(t+h) ≈ R_GI(t−h) Exp(2h ω).
            let dr = a.rot.transpose() * b.rot;
            let w_fd = Vector3::new(
                dr[(2, 1)] - dr[(1, 2)],
                dr[(0, 2)] - dr[(2, 0)],
                dr[(1, 0)] - dr[(0, 1)],
            ) / (4.0 * h);
            assert!(
                (w_fd - c.omega).norm() < 1e-6,
                "t={t}: ω {w_fd} vs {}",
                c.omega
            );
            let wd_fd = (b.omega - a.omega) / (2.0 * h);
            assert!(
                (wd_fd - c.omega_dot).norm() < 1e-5,
                "t={t}: ω̇ {wd_fd} vs {}",
                c.omega_dot
            );
            t += 0.173;
        }
    }

    #[test]
    fn odometer_has_no_lateral_or_vertical_velocity_and_yaw_rate_is_bounded() {
        let m = motion(lever());
        let mut t = 0.0;
        while t < m.duration_s() {
            let o = m.odometer_at(t);
            let v_o = o.rot.transpose() * o.v;
            assert!(v_o.y.abs() < 1e-12 && v_o.z.abs() < 1e-12, "{v_o}");
            assert!(o.omega.z.abs() <= 0.5 + 1e-9);
            t += 0.05;
        }
        let end = m.odometer_at(m.duration_s());
        assert!((end.p - Vector3::new(80.0, 30.0, 0.0)).norm() < 1e-6);
        assert_eq!(end.v, Vector3::zeros());
    }
}
