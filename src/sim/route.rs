//! The path of the odometer O (axle centre) through the route's waypoints, parametrised by
//! horizontal arc length σ.
//!
//! Horizontal: straight lines joined at each corner waypoint by a turn whose curvature rises and
//! falls as a raised cosine, κ(u) = Δψ/L · (1 − cos 2πu), u = s/L. Curvature and its derivative
//! are continuous (zero at both ends), so acceleration and angular rate are continuous (C² motion),
//! and the peak curvature 2Δψ/L equals 1/R for the configured minimum turn radius R.
//! Vertical: grades between waypoint stations, each change blended over a length with a quintic
//! smoothstep, so z, z', z'' and z''' are continuous.
//!
//! σ is horizontal: speeds and the yaw-rate limit apply to the horizontal motion, and the speed
//! along a grade g is σ̇·√(1+g²).

use super::quadrature::GaussLegendre;
use nalgebra::{Vector2, Vector3};
use std::f64::consts::PI;

/// Turns with a heading change below this are treated as straight-through waypoints.
const MIN_TURN_RAD: f64 = 1e-9;
/// Heading changes near ±π would need the turn to fold back on itself.
const MAX_TURN_RAD: f64 = 170.0 * PI / 180.0;
/// Subintervals of the 16-point rule within a turn: ψ changes ≤ π/4 per subinterval.
const TURN_PIECES: usize = 4;

/// A problem with the route geometry, located at a waypoint index.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("waypoint {waypoint}: {message}")]
pub struct RouteError {
    pub waypoint: usize,
    pub message: String,
}

/// Geometry of the path at one σ, with the derivatives motion needs.
#[derive(Clone, Copy, Debug)]
pub struct PathPoint {
    /// Position of O in G.
    pub p: Vector3<f64>,
    /// Heading ψ (angle of the horizontal tangent from East, counter-clockwise).
    pub heading: f64,
    /// dψ/dσ.
    pub curvature: f64,
    /// d²ψ/dσ².
    pub curvature_rate: f64,
    /// dz/dσ.
    pub grade: f64,
    /// d²z/dσ².
    pub grade_rate: f64,
    /// d³z/dσ³.
    pub grade_accel: f64,
}

#[derive(Clone, Debug)]
enum HorizontalPiece {
    Line {
        start: Vector2<f64>,
        heading: f64,
    },
    Turn {
        start: Vector2<f64>,
        heading0: f64,
        delta: f64,
        length: f64,
    },
}

#[derive(Clone, Debug)]
struct Span<T> {
    sigma0: f64,
    sigma1: f64,
    piece: T,
}

#[derive(Clone, Debug)]
enum VerticalPiece {
    Linear {
        z0: f64,
        grade: f64,
    },
    /// Grade goes from `g0` to `g1` over `length` with S(u) = 6u⁵ − 15u⁴ + 10u³.
    Blend {
        z0: f64,
        g0: f64,
        g1: f64,
        length: f64,
    },
}

/// The path of O.
#[derive(Clone, Debug)]
pub struct Route {
    horizontal: Vec<Span<HorizontalPiece>>,
    vertical: Vec<Span<VerticalPiece>>,
    stations: Vec<f64>,
    turns: Vec<(usize, f64, f64)>,
    length: f64,
    quad: GaussLegendre,
}

fn wrap_angle(a: f64) -> f64 {
    let mut a = (a + PI).rem_euclid(2.0 * PI) - PI;
    if a <= -PI {
        a += 2.0 * PI;
    }
    a
}

fn turn_heading(heading0: f64, delta: f64, u: f64) -> f64 {
    heading0 + delta * (u - (2.0 * PI * u).sin() / (2.0 * PI))
}

/// Displacement from the start of a turn to local arc length s (ψ0 given).
fn turn_offset(
    quad: &GaussLegendre,
    heading0: f64,
    delta: f64,
    length: f64,
    s: f64,
) -> Vector2<f64> {
    if s <= 0.0 {
        return Vector2::zeros();
    }
    quad.integrate(0.0, s, TURN_PIECES, |x| {
        let psi = turn_heading(heading0, delta, x / length);
        Vector2::new(psi.cos(), psi.sin())
    })
}

impl Route {
    /// Builds the path through `waypoints` (positions of O in G). `turn_radius` is the minimum
    /// radius of curvature of a turn, `grade_blend` the length over which a change of grade is
    /// spread (shortened where waypoints are closer).
    pub fn new(
        waypoints: &[Vector3<f64>],
        turn_radius: f64,
        grade_blend: f64,
    ) -> Result<Self, RouteError> {
        if waypoints.len() < 2 {
            return Err(RouteError {
                waypoint: waypoints.len().saturating_sub(1),
                message: "a route needs at least two waypoints".into(),
            });
        }
        if !(turn_radius > 0.0 && turn_radius.is_finite()) {
            return Err(RouteError {
                waypoint: 0,
                message: format!("turn radius {turn_radius} m must be > 0"),
            });
        }
        let quad = GaussLegendre::new(16);
        let n = waypoints.len();
        let mut dirs = Vec::with_capacity(n - 1);
        let mut lens = Vec::with_capacity(n - 1);
        for i in 0..n - 1 {
            let d = (waypoints[i + 1] - waypoints[i]).xy();
            let len = d.norm();
            if len.is_nan() || len <= 1e-3 {
                return Err(RouteError {
                    waypoint: i + 1,
                    message: format!(
                        "is {len:.3} m from waypoint {i} horizontally; waypoints must be > 1 mm apart"
                    ),
                });
            }
            dirs.push(d / len);
            lens.push(len);
        }
        // Each corner: heading change, turn length, and the tangent distance a (the turn starts a
        // before the corner on the incoming line and ends a after it on the outgoing line).
        let mut delta = vec![0.0; n];
        let mut tangent = vec![0.0; n];
        let mut turn_len = vec![0.0; n];
        for i in 1..n - 1 {
            let h0 = dirs[i - 1].y.atan2(dirs[i - 1].x);
            let h1 = dirs[i].y.atan2(dirs[i].x);
            let d = wrap_angle(h1 - h0);
            if d.abs() < MIN_TURN_RAD {
                continue;
            }
            if d.abs() > MAX_TURN_RAD {
                return Err(RouteError {
                    waypoint: i,
                    message: format!(
                        "the route turns by {:.1}°; at most {:.0}° per waypoint (add waypoints to turn further)",
                        d.to_degrees(),
                        MAX_TURN_RAD.to_degrees()
                    ),
                });
            }
            let len = 2.0 * d.abs() * turn_radius;
            let disp = turn_offset(&quad, 0.0, d, len, len);
            let t0 = Vector2::new(1.0, 0.0);
            let t1 = Vector2::new(d.cos(), d.sin());
            let sum = t0 + t1;
            delta[i] = d;
            turn_len[i] = len;
            tangent[i] = disp.dot(&sum) / sum.norm_squared();
        }
        for i in 0..n - 1 {
            let need = tangent[i] + tangent[i + 1];
            if need > lens[i] + 1e-9 {
                return Err(RouteError {
                    waypoint: i + 1,
                    message: format!(
                        "is {:.2} m from waypoint {i}, but the turns at the two need {need:.2} m with a turn radius of {turn_radius} m (move the waypoints apart or lower route.turn_radius_m)",
                        lens[i]
                    ),
                });
            }
        }
        let mut horizontal = Vec::new();
        let mut stations = vec![0.0; n];
        let mut turns = Vec::new();
        let mut sigma = 0.0;
        for i in 0..n - 1 {
            let heading = dirs[i].y.atan2(dirs[i].x);
            let start = waypoints[i].xy() + dirs[i] * tangent[i];
            let line_len = lens[i] - tangent[i] - tangent[i + 1];
            if line_len > 0.0 {
                horizontal.push(Span {
                    sigma0: sigma,
                    sigma1: sigma + line_len,
                    piece: HorizontalPiece::Line { start, heading },
                });
                sigma += line_len;
            }
            let j = i + 1;
            if turn_len[j] > 0.0 {
                let start = waypoints[j].xy() - dirs[i] * tangent[j];
                // The turn is symmetric: its middle is the point nearest the corner.
                stations[j] = sigma + 0.5 * turn_len[j];
                turns.push((j, sigma, sigma + turn_len[j]));
                horizontal.push(Span {
                    sigma0: sigma,
                    sigma1: sigma + turn_len[j],
                    piece: HorizontalPiece::Turn {
                        start,
                        heading0: heading,
                        delta: delta[j],
                        length: turn_len[j],
                    },
                });
                sigma += turn_len[j];
            } else {
                stations[j] = sigma;
            }
        }
        let length = sigma;
        let vertical = Self::vertical_profile(waypoints, &stations, grade_blend);
        Ok(Self {
            horizontal,
            vertical,
            stations,
            turns,
            length,
            quad,
        })
    }

    fn vertical_profile(
        waypoints: &[Vector3<f64>],
        stations: &[f64],
        grade_blend: f64,
    ) -> Vec<Span<VerticalPiece>> {
        let n = waypoints.len();
        let grades: Vec<f64> = (0..n - 1)
            .map(|i| (waypoints[i + 1].z - waypoints[i].z) / (stations[i + 1] - stations[i]))
            .collect();
        // Blend length at each interior station: never more than the distance to a neighbour, so
        // the half-blends on either side of an interval cannot overlap.
        let mut blend = vec![0.0; n];
        for i in 1..n - 1 {
            if (grades[i] - grades[i - 1]).abs() > 1e-12 {
                let room = (stations[i] - stations[i - 1]).min(stations[i + 1] - stations[i]);
                blend[i] = grade_blend.max(0.0).min(room);
            }
        }
        let mut pieces = Vec::new();
        let mut sigma = 0.0;
        let mut z = waypoints[0].z;
        for i in 0..n - 1 {
            let end = stations[i + 1] - 0.5 * blend[i + 1];
            if end > sigma {
                pieces.push(Span {
                    sigma0: sigma,
                    sigma1: end,
                    piece: VerticalPiece::Linear {
                        z0: z,
                        grade: grades[i],
                    },
                });
                z += grades[i] * (end - sigma);
                sigma = end;
            }
            if blend[i + 1] > 0.0 {
                let (g0, g1, length) = (grades[i], grades[i + 1], blend[i + 1]);
                pieces.push(Span {
                    sigma0: sigma,
                    sigma1: sigma + length,
                    piece: VerticalPiece::Blend {
                        z0: z,
                        g0,
                        g1,
                        length,
                    },
                });
                // ∫₀¹ S = 1/2.
                z += length * (g0 + 0.5 * (g1 - g0));
                sigma += length;
            }
        }
        pieces
    }

    /// Horizontal length of the whole path in metres.
    pub fn length(&self) -> f64 {
        self.length
    }

    /// σ of each waypoint (the middle of its turn for corners).
    pub fn stations(&self) -> &[f64] {
        &self.stations
    }

    /// The turns: (waypoint index, σ at the start, σ at the end).
    pub fn turns(&self) -> &[(usize, f64, f64)] {
        &self.turns
    }

    fn find<T>(spans: &[Span<T>], sigma: f64) -> Option<&Span<T>> {
        let idx = spans.partition_point(|s| s.sigma1 < sigma);
        spans.get(idx.min(spans.len().saturating_sub(1)))
    }

    /// Geometry at σ (clamped to [0, length]).
    pub fn eval(&self, sigma: f64) -> PathPoint {
        let sigma = sigma.clamp(0.0, self.length);
        let (xy, heading, curvature, curvature_rate) = match Self::find(&self.horizontal, sigma) {
            Some(span) => {
                let s = sigma - span.sigma0;
                match &span.piece {
                    HorizontalPiece::Line { start, heading } => (
                        start + Vector2::new(heading.cos(), heading.sin()) * s,
                        *heading,
                        0.0,
                        0.0,
                    ),
                    HorizontalPiece::Turn {
                        start,
                        heading0,
                        delta,
                        length,
                    } => {
                        let u = s / length;
                        let w = 2.0 * PI * u;
                        let p = start + turn_offset(&self.quad, *heading0, *delta, *length, s);
                        let k = delta / length * (1.0 - w.cos());
                        let dk = delta / (length * length) * 2.0 * PI * w.sin();
                        (p, turn_heading(*heading0, *delta, u), k, dk)
                    }
                }
            }
            None => (Vector2::zeros(), 0.0, 0.0, 0.0),
        };
        let (z, grade, grade_rate, grade_accel) = match Self::find(&self.vertical, sigma) {
            Some(span) => {
                let s = sigma - span.sigma0;
                match span.piece {
                    VerticalPiece::Linear { z0, grade } => (z0 + grade * s, grade, 0.0, 0.0),
                    VerticalPiece::Blend { z0, g0, g1, length } => {
                        let u = s / length;
                        let dg = g1 - g0;
                        let smooth = u * u * u * (10.0 + u * (-15.0 + 6.0 * u));
                        let smooth_int = u * u * u * u * (2.5 + u * (-3.0 + u));
                        let smooth_d = 30.0 * u * u * (1.0 - u) * (1.0 - u);
                        let smooth_dd = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u);
                        (
                            z0 + g0 * s + dg * length * smooth_int,
                            g0 + dg * smooth,
                            dg / length * smooth_d,
                            dg / (length * length) * smooth_dd,
                        )
                    }
                }
            }
            None => (0.0, 0.0, 0.0, 0.0),
        };
        PathPoint {
            p: Vector3::new(xy.x, xy.y, z),
            heading: wrap_angle(heading),
            curvature,
            curvature_rate,
            grade,
            grade_rate,
            grade_accel,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Vec<Vector3<f64>> {
        vec![
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(100.0, 0.0, -5.0),
            Vector3::new(100.0, 50.0, -5.0),
            Vector3::new(0.0, 50.0, 0.0),
            Vector3::new(0.0, 0.0, 0.0),
        ]
    }

    #[test]
    fn turns_meet_the_next_line_and_respect_the_radius() {
        let route = Route::new(&square(), 4.0, 10.0).unwrap();
        assert_eq!(route.turns().len(), 3);
        for &(_, s0, s1) in route.turns() {
            let before = route.eval(s0 - 1e-9);
            let after = route.eval(s1 + 1e-9);
            let start = route.eval(s0);
            let end = route.eval(s1);
            assert!((before.p - start.p).norm() < 1e-6);
            assert!((after.p - end.p).norm() < 1e-6, "{} vs {}", after.p, end.p);
            // Peak curvature in the middle of the turn is 1/R.
            let mid = route.eval(0.5 * (s0 + s1));
            assert!((mid.curvature.abs() - 0.25).abs() < 1e-12);
            assert!(start.curvature.abs() < 1e-12 && end.curvature.abs() < 1e-12);
        }
        // The end of the route is the last waypoint.
        let end = route.eval(route.length());
        assert!(end.p.norm() < 1e-9, "{}", end.p);
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let route = Route::new(&square(), 4.0, 10.0).unwrap();
        let h = 1e-4;
        let mut sigma = 0.3;
        while sigma < route.length() - 1.0 {
            let a = route.eval(sigma - h);
            let b = route.eval(sigma + h);
            let c = route.eval(sigma);
            let tangent = (b.p - a.p) / (2.0 * h);
            let expect = Vector3::new(c.heading.cos(), c.heading.sin(), c.grade);
            assert!(
                (tangent - expect).norm() < 1e-6,
                "σ={sigma}: {tangent} vs {expect}"
            );
            assert!((wrap_angle(b.heading - a.heading) / (2.0 * h) - c.curvature).abs() < 1e-6);
            assert!(((b.curvature - a.curvature) / (2.0 * h) - c.curvature_rate).abs() < 1e-5);
            assert!(((b.grade - a.grade) / (2.0 * h) - c.grade_rate).abs() < 1e-6);
            assert!(((b.grade_rate - a.grade_rate) / (2.0 * h) - c.grade_accel).abs() < 1e-5);
            sigma += 0.37;
        }
    }

    #[test]
    fn waypoints_too_close_for_the_turns_are_rejected() {
        let wps = vec![
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(10.0, 0.0, 0.0),
            Vector3::new(10.0, 3.0, 0.0),
            Vector3::new(0.0, 3.0, 0.0),
        ];
        let err = Route::new(&wps, 4.0, 10.0).unwrap_err();
        assert_eq!(err.waypoint, 2);
        assert!(err.message.contains("turn radius"), "{err}");
    }
}
