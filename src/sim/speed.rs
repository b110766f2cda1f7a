//! Jerk-limited speed profile σ(t) along the route: constant-jerk polynomial pieces, so σ, σ̇, σ̈
//! are continuous and σ⃛ is piecewise constant (|σ⃛| ≤ max jerk). Every change of speed is an
//! S-curve (jerk up, constant acceleration, jerk down) on a straight stretch; turns are driven at
//! a constant speed that keeps the yaw rate within its limit; stops are exact (σ̇ = 0).

/// One constant-jerk piece of the profile.
#[derive(Clone, Copy, Debug)]
struct Piece {
    t0: f64,
    sigma0: f64,
    v0: f64,
    a0: f64,
    jerk: f64,
}

/// σ and its time derivatives at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Progress {
    pub sigma: f64,
    pub speed: f64,
    pub accel: f64,
    pub jerk: f64,
}

/// Acceleration and jerk limits of the S-curves.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    pub max_accel: f64,
    pub max_jerk: f64,
}

impl Limits {
    /// Peak acceleration and duration of an S-curve from speed v0 to v1.
    fn transition(&self, v0: f64, v1: f64) -> (f64, f64) {
        let dv = (v1 - v0).abs();
        if dv == 0.0 {
            return (0.0, 0.0);
        }
        let a_peak = self.max_accel.min((dv * self.max_jerk).sqrt());
        (a_peak, dv / a_peak + a_peak / self.max_jerk)
    }

    /// Distance covered by the S-curve from v0 to v1 (symmetric: mean speed × duration).
    pub fn transition_distance(&self, v0: f64, v1: f64) -> f64 {
        0.5 * (v0 + v1) * self.transition(v0, v1).1
    }
}

/// What the profile must do on the route, in order of σ.
#[derive(Clone, Copy, Debug)]
pub enum Constraint {
    /// Drive [sigma0, sigma1] at exactly `speed` (a turn).
    Hold {
        sigma0: f64,
        sigma1: f64,
        speed: f64,
    },
    /// Stand still at `sigma` for `duration` seconds.
    Stop { sigma: f64, duration: f64 },
}

/// Why a profile cannot be built; `constraint` indexes the list given to `SpeedProfile::plan`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct SpeedError {
    pub constraint: usize,
    pub message: String,
}

/// The whole σ(t), from the start of the static start to the end of the last stop.
#[derive(Clone, Debug)]
pub struct SpeedProfile {
    pieces: Vec<Piece>,
    duration: f64,
}

struct Builder {
    pieces: Vec<Piece>,
    t: f64,
    sigma: f64,
    limits: Limits,
}

impl Builder {
    fn push(&mut self, v0: f64, a0: f64, jerk: f64, dt: f64) {
        if dt <= 0.0 {
            return;
        }
        self.pieces.push(Piece {
            t0: self.t,
            sigma0: self.sigma,
            v0,
            a0,
            jerk,
        });
        self.t += dt;
        self.sigma += v0 * dt + a0 * dt * dt / 2.0 + jerk * dt * dt * dt / 6.0;
    }

    fn cruise(&mut self, v: f64, dt: f64) {
        self.push(v, 0.0, 0.0, dt);
    }

    /// S-curve from v0 to v1: jerk ±j for a_peak/j, then constant acceleration, then ∓j.
    fn transition(&mut self, v0: f64, v1: f64) {
        let (a_peak, total) = self.limits.transition(v0, v1);
        if total == 0.0 {
            return;
        }
        let sign = if v1 > v0 { 1.0 } else { -1.0 };
        let j = sign * self.limits.max_jerk;
        let tj = a_peak / self.limits.max_jerk;
        let ta = (total - 2.0 * tj).max(0.0);
        let a = sign * a_peak;
        self.push(v0, 0.0, j, tj);
        let v = v0 + 0.5 * a * tj;
        self.push(v, a, 0.0, ta);
        self.push(v + a * ta, a, -j, tj);
    }
}

impl SpeedProfile {
    /// Plans σ(t): `static_start` seconds still at σ = 0, then the constraints in order with
    /// S-curves between them, cruising at up to `cruise` m/s, ending still at `length` for
    /// `end_still` seconds.
    pub fn plan(
        length: f64,
        cruise: f64,
        static_start: f64,
        end_still: f64,
        constraints: &[Constraint],
        limits: Limits,
    ) -> Result<Self, SpeedError> {
        let mut b = Builder {
            pieces: Vec::new(),
            t: 0.0,
            sigma: 0.0,
            limits,
        };
        b.cruise(0.0, static_start);
        let mut v_in = 0.0;
        let mut at = 0.0;
        let end = Constraint::Stop {
            sigma: length,
            duration: end_still,
        };
        for (idx, c) in constraints.iter().chain(std::iter::once(&end)).enumerate() {
            let (start, v_out) = match *c {
                Constraint::Hold { sigma0, speed, .. } => (sigma0, speed),
                Constraint::Stop { sigma, .. } => (sigma, 0.0),
            };
            let stretch = start - at;
            if stretch < -1e-9 {
                return Err(SpeedError {
                    constraint: idx,
                    message: format!(
                        "starts at {start:.2} m, before the previous one ends ({at:.2} m)"
                    ),
                });
            }
            Self::free_stretch(&mut b, v_in, v_out, stretch.max(0.0), cruise).map_err(
                |message| SpeedError {
                    constraint: idx,
                    message,
                },
            )?;
            // Snap to the planned σ: the polynomial sum differs from it by rounding only.
            b.sigma = start;
            match *c {
                Constraint::Hold {
                    sigma0,
                    sigma1,
                    speed,
                } => {
                    b.cruise(speed, (sigma1 - sigma0) / speed);
                    b.sigma = sigma1;
                    at = sigma1;
                    v_in = speed;
                }
                Constraint::Stop { sigma, duration } => {
                    b.cruise(0.0, duration);
                    at = sigma;
                    v_in = 0.0;
                }
            }
        }
        let duration = b.t;
        Ok(Self {
            pieces: b.pieces,
            duration,
        })
    }

    /// Goes from v_in to v_out over `stretch` metres, as fast as `cruise` allows.
    fn free_stretch(
        b: &mut Builder,
        v_in: f64,
        v_out: f64,
        stretch: f64,
        cruise: f64,
    ) -> Result<(), String> {
        let lim = b.limits;
        let needed =
            |vp: f64| lim.transition_distance(v_in, vp) + lim.transition_distance(vp, v_out);
        let floor = v_in.max(v_out);
        if needed(floor) > stretch + 1e-9 {
            return Err(format!(
                "needs {:.2} m to change speed from {v_in:.2} to {v_out:.2} m/s but has {stretch:.2} m (raise route.max_accel_mps2 / max_jerk_mps3 or lengthen the straight)",
                needed(floor)
            ));
        }
        let peak = if needed(cruise) <= stretch {
            cruise
        } else {
            let (mut lo, mut hi) = (floor, cruise);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if needed(mid) <= stretch {
                    lo = mid
                } else {
                    hi = mid
                }
            }
            lo
        };
        b.transition(v_in, peak);
        let rest = stretch - needed(peak);
        if rest > 0.0 && peak > 0.0 {
            b.cruise(peak, rest / peak);
        }
        b.transition(peak, v_out);
        Ok(())
    }

    /// Total duration in seconds (static start included).
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// σ, σ̇, σ̈, σ⃛ at t seconds after the start (clamped to the profile).
    pub fn at(&self, t: f64) -> Progress {
        let t = t.clamp(0.0, self.duration);
        let idx = self.pieces.partition_point(|p| p.t0 <= t).saturating_sub(1);
        let Some(p) = self.pieces.get(idx) else {
            return Progress::default();
        };
        let dt = t - p.t0;
        Progress {
            sigma: p.sigma0 + p.v0 * dt + p.a0 * dt * dt / 2.0 + p.jerk * dt * dt * dt / 6.0,
            speed: p.v0 + p.a0 * dt + p.jerk * dt * dt / 2.0,
            accel: p.a0 + p.jerk * dt,
            jerk: p.jerk,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: Limits = Limits {
        max_accel: 0.5,
        max_jerk: 0.5,
    };

    #[test]
    fn profile_is_continuous_and_respects_limits() {
        let constraints = [
            Constraint::Hold {
                sigma0: 50.0,
                sigma1: 60.0,
                speed: 1.5,
            },
            Constraint::Stop {
                sigma: 100.0,
                duration: 5.0,
            },
            Constraint::Hold {
                sigma0: 104.0,
                sigma1: 110.0,
                speed: 1.0,
            },
        ];
        let p = SpeedProfile::plan(200.0, 3.0, 10.0, 2.0, &constraints, LIM).unwrap();
        let mut prev = p.at(0.0);
        let dt = 1e-3;
        let mut t = dt;
        let mut max_speed: f64 = 0.0;
        while t <= p.duration() {
            let c = p.at(t);
            assert!((c.sigma - prev.sigma).abs() < 3.0 * dt + 1e-9);
            assert!(
                (c.speed - prev.speed).abs() < 0.5 * dt + 1e-9,
                "speed jump at {t}"
            );
            assert!(
                (c.accel - prev.accel).abs() < 0.5 * dt + 1e-9,
                "accel jump at {t}"
            );
            assert!(c.accel.abs() <= 0.5 + 1e-12 && c.speed >= -1e-12);
            max_speed = max_speed.max(c.speed);
            prev = c;
            t += dt;
        }
        assert!((max_speed - 3.0).abs() < 1e-9);
        // Still during the static start, at the stop and at the end.
        assert_eq!(p.at(5.0).speed, 0.0);
        assert!((p.at(p.duration()).sigma - 200.0).abs() < 1e-9);
        // The turn is driven at exactly its speed.
        let turn_t = (0..100000)
            .map(|k| k as f64 * 0.01)
            .find(|&t| p.at(t).sigma > 55.0)
            .unwrap();
        assert!((p.at(turn_t).speed - 1.5).abs() < 1e-12);
    }

    #[test]
    fn short_stretch_lowers_the_peak_and_too_short_is_an_error() {
        let p = SpeedProfile::plan(8.0, 3.0, 0.0, 0.0, &[], LIM).unwrap();
        let peak = (0..1000)
            .map(|k| p.at(k as f64 * p.duration() / 1000.0).speed)
            .fold(0.0, f64::max);
        assert!(peak < 3.0 && peak > 1.0, "{peak}");
        assert!((p.at(p.duration()).sigma - 8.0).abs() < 1e-9);
        let err = SpeedProfile::plan(
            20.0,
            3.0,
            0.0,
            0.0,
            &[Constraint::Hold {
                sigma0: 0.5,
                sigma1: 10.0,
                speed: 3.0,
            }],
            LIM,
        )
        .unwrap_err();
        assert_eq!(err.constraint, 0);
    }
}
