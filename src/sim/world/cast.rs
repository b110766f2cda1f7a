//! Analytic ray casting of the free-space regions (roadway pieces, niches, open air).
//!
//! The first real surface along a ray is where it leaves the union of the regions. Starting
//! from the regions that hold the ray's origin, each region's first exit after the current
//! point is computed exactly from its geometry; the ray goes on from the latest of those
//! exits if that point lies inside another region (by more than `INSIDE_MARGIN`, the test the
//! mesh caster's pass-through used), or through a face that is not a surface (mitre planes,
//! open roadway ends, the open air's sides) into the region beyond.
//!
//! One piece's exit: the end planes and the floor are exact (linear in t, or the root of a
//! quadratic when a sloped piece has unequal mitres, where the floor height is rational in t).
//! Walls, roof and dead-end faces carry relief bounded by the amplitude A, so they can only be
//! met where the nominal polygon's depth is ≤ A: the nominal clip (per edge, Cyrus–Beck)
//! gives that band, and inside it a safe root finder steps along `depth(o + t·d)` by the
//! first root of a quadratic lower bound of every constraint (its value and slope at t, and
//! the relief's curvature bound along the ray): it can neither skip a bump nor overshoot the
//! exit, and near a crossing it converges like Newton's method.

use nalgebra::Vector3;

use super::World;
use super::build::SurfaceKind;
use super::relief::RayWaves;
use super::section::Edge;
use super::space::{INSIDE_MARGIN, OpenAir, Piece, Space};

/// Accept a root when the depth is below this, m (then one Newton step refines it).
const ROOT_TOL: f64 = 1e-7;
/// At most this many lower-bound steps per piece exit (grazing rays need a few tens).
const MAX_STEPS: usize = 200;
/// After leaving a region through a face that is not a surface, look this far ahead for the
/// region the ray has entered.
const OPEN_STEP: f64 = 1e-6;
/// At most this many region changes per ray.
const MAX_HOPS: usize = 64;
/// Regions holding one point at most (crossings of several roadways).
const MAX_ACTIVE: usize = 24;

/// How a ray leaves a region.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Via {
    /// Not before the limit.
    Limit,
    /// Through a face that is not a surface.
    Open,
    /// The piece's floor.
    Floor,
    /// Wall or roof edge k of the section.
    Wall(usize),
    /// The dead-end face at u = 0 / u = 1.
    CapStart,
    CapEnd,
    /// The surface area's ground.
    Ground,
}

/// A real surface met by the ray: region, parameter, which face.
#[derive(Clone, Copy, Debug)]
pub(super) struct RockHit {
    pub space: usize,
    pub t: f64,
    pub via: Via,
    /// Gradient of the relief displacement at the hit, when the root finder has it.
    pub grad: Option<Vector3<f64>>,
}

/// The ray in a piece's coordinates: a, y (horizontal), z above v0, all linear in t; the
/// floor's fraction u = N/D with N, D linear.
struct PieceRay<'a> {
    piece: &'a Piece,
    edges: &'a [Edge],
    y0: f64,
    ty: f64,
    z0: f64,
    tz: f64,
    n0: f64,
    n1: f64,
    d0: f64,
    d1: f64,
    /// h(t) = h0 + hs·t exactly (no slope, or equal mitres, or no lateral motion).
    linear: bool,
    h0: f64,
    hs: f64,
}

impl<'a> PieceRay<'a> {
    #[inline]
    fn new(piece: &'a Piece, edges: &'a [Edge], o: &Vector3<f64>, d: &Vector3<f64>) -> Self {
        let (qx, qy, qz) = (o.x - piece.v0.x, o.y - piece.v0.y, o.z - piece.v0.z);
        let a0 = qx * piece.d[0] + qy * piece.d[1];
        let ta = d.x * piece.d[0] + d.y * piece.d[1];
        let y0 = qx * piece.l[0] + qy * piece.l[1];
        let ty = d.x * piece.l[0] + d.y * piece.l[1];
        let dk = piece.k1 - piece.k0;
        let n0 = a0 - piece.k0 * y0;
        let n1 = ta - piece.k0 * ty;
        let d0 = piece.len + dk * y0;
        let d1 = dk * ty;
        let linear = piece.dz == 0.0 || d1 == 0.0;
        let (h0, hs) = if piece.dz == 0.0 {
            (qz, d.z)
        } else {
            (qz - piece.dz * n0 / d0, d.z - piece.dz * n1 / d0)
        };
        PieceRay {
            piece,
            edges,
            y0,
            ty,
            z0: qz,
            tz: d.z,
            n0,
            n1,
            d0,
            d1,
            linear,
            h0,
            hs,
        }
    }

    #[inline]
    fn y(&self, t: f64) -> f64 {
        self.y0 + self.ty * t
    }

    /// Height above the floor and its derivative.
    #[inline]
    fn h(&self, t: f64) -> (f64, f64) {
        if self.linear {
            (self.h0 + self.hs * t, self.hs)
        } else {
            let n = self.n0 + self.n1 * t;
            let d = self.d0 + self.d1 * t;
            let u = n / d;
            let du = (self.n1 * d - n * self.d1) / (d * d);
            (
                self.z0 + self.tz * t - self.piece.dz * u,
                self.tz - self.piece.dz * du,
            )
        }
    }

    /// Bound on |h''| over [t0, t1] (zero when h is linear): h'' = −2·dz·D1·u'/D.
    fn h_curvature_bound(&self, t0: f64, t1: f64) -> f64 {
        if self.linear {
            return 0.0;
        }
        let dmin = (self.d0 + self.d1 * t0).min(self.d0 + self.d1 * t1);
        if dmin <= 0.0 {
            return f64::INFINITY;
        }
        let dmax = (self.d0 + self.d1 * t0).max(self.d0 + self.d1 * t1);
        let nmax = (self.n0 + self.n1 * t0)
            .abs()
            .max((self.n0 + self.n1 * t1).abs());
        let du = (self.n1.abs() * dmax + nmax * self.d1.abs()) / (dmin * dmin);
        2.0 * (self.piece.dz * self.d1).abs() * du / dmin
    }

    /// First t in [lo, hi] where α·y + β·h + γ ≤ 0 (∞ if none).
    #[inline]
    fn first_below(&self, alpha: f64, beta: f64, gamma: f64, lo: f64, hi: f64) -> f64 {
        if self.linear {
            let v0 = alpha * self.y0 + beta * self.h0 + gamma;
            let s = alpha * self.ty + beta * self.hs;
            first_below_linear(v0, s, lo, hi)
        } else {
            // (α y + β z + γ)·D − β·dz·N, D > 0 between the end planes.
            let l0 = alpha * self.y0 + beta * self.z0 + gamma;
            let l1 = alpha * self.ty + beta * self.tz;
            let bd = beta * self.piece.dz;
            let q0 = l0 * self.d0 - bd * self.n0;
            let q1 = l0 * self.d1 + l1 * self.d0 - bd * self.n1;
            let q2 = l1 * self.d1;
            first_below_quadratic(q0, q1, q2, lo, hi)
        }
    }
}

/// Edges kept in a fixed list; past that many, all edges are used.
const CAND_MAX: usize = 32;

/// The section edges that can bind in a march.
struct Candidates {
    k: [u16; CAND_MAX],
    n: usize,
}

impl Candidates {
    fn new() -> Self {
        Candidates {
            k: [0; CAND_MAX],
            n: 0,
        }
    }

    #[inline]
    fn push(&mut self, k: usize) {
        if self.n < CAND_MAX {
            self.k[self.n] = k as u16;
        }
        self.n += 1;
    }

    /// Number of edges to look at (all but the floor when the list overflowed).
    #[inline]
    fn len(&self, edges: usize) -> usize {
        if self.n <= CAND_MAX {
            self.n
        } else {
            edges - 1
        }
    }

    #[inline]
    fn get(&self, j: usize) -> usize {
        if self.n <= CAND_MAX {
            self.k[j] as usize
        } else {
            j + 1
        }
    }
}

/// First t in [lo, hi] where v0 + s·t ≤ 0.
#[inline]
fn first_below_linear(v0: f64, s: f64, lo: f64, hi: f64) -> f64 {
    let v = v0 + s * lo;
    if v <= 0.0 {
        return lo;
    }
    if s >= 0.0 {
        return f64::INFINITY;
    }
    let t = lo + v / -s;
    if t <= hi { t } else { f64::INFINITY }
}

/// First t in [lo, hi] where q0 + q1·t + q2·t² ≤ 0.
fn first_below_quadratic(q0: f64, q1: f64, q2: f64, lo: f64, hi: f64) -> f64 {
    let q = |t: f64| q0 + t * (q1 + t * q2);
    if q(lo) <= 0.0 {
        return lo;
    }
    let scale = q0.abs() + q1.abs() + q2.abs();
    if q2.abs() <= 1e-14 * scale {
        return first_below_linear(q0, q1, lo, hi);
    }
    let disc = q1 * q1 - 4.0 * q2 * q0;
    if disc < 0.0 {
        return f64::INFINITY;
    }
    let sq = disc.sqrt();
    let k = -0.5 * (q1 + q1.signum() * sq);
    let (mut r1, mut r2) = (k / q2, if k != 0.0 { q0 / k } else { k / q2 });
    if r1 > r2 {
        std::mem::swap(&mut r1, &mut r2);
    }
    for r in [r1, r2] {
        if r > lo && r <= hi {
            return r;
        }
    }
    f64::INFINITY
}

/// Largest h > 0 such that v + s·h − m·h²/2 > 0 on [0, h) (v > 0).
#[inline]
fn safe_step(v: f64, s: f64, m: f64) -> f64 {
    let den = (s * s + 2.0 * m * v).sqrt() - s;
    if den <= 0.0 {
        f64::INFINITY
    } else {
        2.0 * v / den
    }
}

impl World {
    /// The first real surface of the regions along `o + t·d`, t < limit.
    #[inline(never)]
    pub(super) fn cast_regions(
        &self,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        limit: f64,
    ) -> Option<RockHit> {
        let (mut active, mut n) = self.origin_regions(o);
        let mut t = 0.0;
        for _ in 0..MAX_HOPS {
            if n == 0 {
                return None;
            }
            let mut best: Option<RockHit> = None;
            for &i in &active[..n] {
                let i = i as usize;
                let (te, via, grad) = self.region_exit(i, o, d, t, limit);
                if best.is_none_or(|b| te > b.t) {
                    best = Some(RockHit {
                        space: i,
                        t: te,
                        via,
                        grad,
                    });
                }
            }
            let hit = best?;
            if hit.via == Via::Limit || hit.t >= limit {
                return None;
            }
            let own = hit.space;
            n = 0;
            if hit.via == Via::Open {
                let q = o + d * (hit.t + OPEN_STEP);
                for i in self.grid.candidates(&q) {
                    if i != own && n < MAX_ACTIVE && self.inside_region(i, &q, 0.0) {
                        active[n] = i as u32;
                        n += 1;
                    }
                }
                if n == 0 {
                    return None; // out into the void (sky beyond the area, an open end)
                }
            } else {
                let p = o + d * hit.t;
                for i in self.grid.candidates(&p) {
                    if i != own && n < MAX_ACTIVE && self.inside_region(i, &p, INSIDE_MARGIN) {
                        active[n] = i as u32;
                        n += 1;
                    }
                }
                if n == 0 {
                    return Some(hit);
                }
            }
            t = hit.t;
        }
        None
    }

    /// `self.spaces[i].depth(p) > margin` (as `Piece::inside`, with the end planes' scale
    /// cached).
    #[inline]
    pub(super) fn inside_region(&self, i: usize, p: &Vector3<f64>, margin: f64) -> bool {
        let piece = match &self.spaces[i] {
            Space::Air(air) => return air.depth(p) > margin,
            Space::Piece(piece) => piece,
        };
        let [c0, c1] = self.surfaces[i].end_scale;
        let qx = p.x - piece.v0.x;
        let qy = p.y - piece.v0.y;
        let a = qx * piece.d[0] + qy * piece.d[1];
        let y = qx * piece.l[0] + qy * piece.l[1];
        let a0 = piece.k0 * y;
        let a1 = piece.len + piece.k1 * y;
        let end_depth = ((a - a0) / c0).min((a1 - a) / c1);
        if end_depth <= margin {
            return false;
        }
        let u = (a - a0) / (a1 - a0);
        let h = p.z - (piece.v0.z + u * piece.dz);
        let s = &self.sections[piece.section];
        let amp = piece.relief_amplitude;
        let Some(nominal) = s.nominal_depth_above(y, h, margin - amp) else {
            return false;
        };
        if nominal - amp > margin {
            return true;
        }
        let r = self.relief.displacement(p, amp, piece.relief_wavelength);
        s.depth(y, h, r) > margin
    }

    /// The regions holding the ray origin. Scans cast many rays from one origin (a LiDAR
    /// column), so the last answer is kept per thread.
    #[inline]
    fn origin_regions(&self, o: &Vector3<f64>) -> ([u32; MAX_ACTIVE], usize) {
        thread_local! {
            static LAST: std::cell::Cell<(u64, [u64; 3], [u32; MAX_ACTIVE], usize)> =
                const { std::cell::Cell::new((u64::MAX, [0; 3], [0; MAX_ACTIVE], 0)) };
        }
        let key = [o.x.to_bits(), o.y.to_bits(), o.z.to_bits()];
        let last = LAST.get();
        if last.0 == self.id && last.1 == key {
            return (last.2, last.3);
        }
        let mut active = [0u32; MAX_ACTIVE];
        let mut n = 0;
        for i in self.grid.candidates(o) {
            if n < MAX_ACTIVE && self.inside_region(i, o, 0.0) {
                active[n] = i as u32;
                n += 1;
            }
        }
        LAST.set((self.id, key, active, n));
        (active, n)
    }

    /// Where the ray leaves region i after t_s (the ray is inside it just after t_s).
    #[inline]
    fn region_exit(
        &self,
        i: usize,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        t_s: f64,
        limit: f64,
    ) -> (f64, Via, Option<Vector3<f64>>) {
        match &self.spaces[i] {
            Space::Air(air) => {
                let (t, via) = air_exit(air, o, d, t_s, limit);
                (t, via, None)
            }
            Space::Piece(piece) => self.piece_exit(i, piece, o, d, t_s, limit),
        }
    }

    #[inline(never)]
    fn piece_exit(
        &self,
        i: usize,
        piece: &Piece,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        t_s: f64,
        limit: f64,
    ) -> (f64, Via, Option<Vector3<f64>>) {
        let surf = &self.surfaces[i];
        let amp = piece.relief_amplitude;
        let edges = self.sections[piece.section].edges();
        let r = PieceRay::new(piece, edges, o, d);
        // End planes: N ≥ 0 (start), D − N ≥ 0 (end); a dead-end face may bulge out by A.
        let [c0, c1] = surf.end_scale;
        let off0 = if surf.cap_start { amp * c0 } else { 0.0 };
        let off1 = if surf.cap_end { amp * c1 } else { 0.0 };
        let mut lo = t_s;
        let mut stop = limit;
        let mut stop_via = Via::Limit;
        // start plane
        {
            let (v0, s) = (r.n0 + off0, r.n1);
            if s > 0.0 {
                lo = lo.max(-v0 / s);
            } else if s < 0.0 {
                let te = -v0 / s;
                if te < stop {
                    stop = te;
                    stop_via = if surf.cap_start {
                        Via::CapStart
                    } else {
                        Via::Open
                    };
                }
            } else if v0 < 0.0 {
                return (t_s, Via::Open, None);
            }
        }
        // end plane
        {
            let (v0, s) = (r.d0 - r.n0 + off1, r.d1 - r.n1);
            if s > 0.0 {
                lo = lo.max(-v0 / s);
            } else if s < 0.0 {
                let te = -v0 / s;
                if te < stop {
                    stop = te;
                    stop_via = if surf.cap_end { Via::CapEnd } else { Via::Open };
                }
            } else if v0 < 0.0 {
                return (t_s, Via::Open, None);
            }
        }
        if lo >= stop {
            return (t_s.max(stop.min(lo)), Via::Open, None);
        }
        // Floor: exact.
        let floor = edges[0];
        let tf = r.first_below(
            floor.n[0],
            floor.n[1],
            -(floor.p[0] * floor.n[0] + floor.p[1] * floor.n[1]),
            lo,
            stop,
        );
        if tf < stop {
            stop = tf;
            stop_via = Via::Floor;
        }
        // Nominal band entry of the relief-carrying faces: depth ≤ A. Only the edges whose
        // nominal depth gets below A before the stop can bind (usually one to three).
        let mut band = f64::INFINITY;
        let mut band_via = Via::Limit;
        let mut cand = Candidates::new();
        let sec = &self.sections[piece.section];
        if r.linear {
            // Per edge, where the nominal depth reaches +A (the band) and −A (beyond it the
            // relief cannot reach in: the outer polygon's exit bounds the true exit). Only the
            // edges whose band starts before both the stop and the outer exit can bind.
            let (yl, hl) = (r.y0 + r.ty * lo, r.h0 + r.hs * lo);
            let m = sec.wall_a.len();
            let mut t_in = [0.0f64; CAND_MAX];
            let mut outer = stop - lo;
            let mut out_k = 0;
            let mut listed = 0usize;
            for k in 0..m {
                let (a, b) = (sec.wall_a[k], sec.wall_b[k]);
                let v = a * yl + b * hl + sec.wall_g[k] - amp;
                let sl = a * r.ty + b * r.hs;
                let tk = if v <= 0.0 {
                    0.0
                } else if sl < 0.0 && v < outer * -sl {
                    v / -sl
                } else {
                    continue;
                };
                if sl < 0.0 && v + 2.0 * amp < outer * -sl {
                    outer = (v + 2.0 * amp) / -sl;
                    out_k = k + 1;
                }
                if listed < CAND_MAX {
                    t_in[listed] = tk;
                }
                listed += 1;
                cand.push(k + 1);
            }
            // Drop the edges whose band starts beyond the outer exit found later.
            let all = std::mem::replace(&mut cand, Candidates::new());
            if listed <= CAND_MAX {
                for j in 0..listed {
                    if t_in[j] < outer {
                        cand.push(all.get(j));
                        if t_in[j] < band - lo || band == f64::INFINITY {
                            band = lo + t_in[j];
                            band_via = Via::Wall(all.get(j));
                        }
                    }
                }
            } else {
                cand = all;
                band = lo;
                band_via = Via::Wall(1);
            }
            if lo + outer < stop {
                stop = lo + outer;
                stop_via = Via::Wall(out_k);
            }
        } else {
            for (k, e) in edges.iter().enumerate().skip(1) {
                let gamma = -(e.p[0] * e.n[0] + e.p[1] * e.n[1]) - amp;
                let tk = r.first_below(e.n[0], e.n[1], gamma, lo, stop);
                if tk < stop {
                    cand.push(k);
                    if tk < band {
                        band = tk;
                        band_via = Via::Wall(k);
                    }
                }
            }
        }
        // Dead-end faces: (N ± A·c)/c, linear; in the march only if they can bind.
        let mut cap_start = false;
        let mut cap_end = false;
        if surf.cap_start {
            let tk = first_below_linear(r.n0 - amp * c0, r.n1, lo, stop);
            if tk < stop {
                cap_start = true;
                if tk < band {
                    band = tk;
                    band_via = Via::CapStart;
                }
            }
        }
        if surf.cap_end {
            let tk = first_below_linear(r.d0 - r.n0 - amp * c1, r.d1 - r.n1, lo, stop);
            if tk < stop {
                cap_end = true;
                if tk < band {
                    band = tk;
                    band_via = Via::CapEnd;
                }
            }
        }
        if band >= stop {
            return (stop, stop_via, None);
        }
        if amp == 0.0 {
            return (band, band_via, None);
        }
        self.march(
            &r,
            &cand,
            surf.end_scale,
            cap_start,
            cap_end,
            o,
            d,
            band,
            stop,
            stop_via,
        )
    }

    /// Safe root finding of the relief-carrying constraints on [t0, stop).
    #[allow(clippy::too_many_arguments)]
    #[inline(never)]
    fn march(
        &self,
        r: &PieceRay,
        cand: &Candidates,
        scale: [f64; 2],
        cap_start: bool,
        cap_end: bool,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        t0: f64,
        stop: f64,
        stop_via: Via,
    ) -> (f64, Via, Option<Vector3<f64>>) {
        let piece = r.piece;
        let amp = piece.relief_amplitude;
        let lambda = piece.relief_wavelength;
        let waves = self.relief.along(o, d, lambda);
        // Fast path: one face can bind and its depth falls faster than the relief can
        // rise (|nominal slope| > A·Σwᵢ|ωᵢ|): one root, bracketed, found by Halley's method.
        let nv = cand.len(r.edges.len());
        if r.linear && !cap_start && !cap_end && nv <= CAND_MAX {
            let lr = amp * waves.slope_bound * 1.001;
            let mut lines = [(0.0, 0.0, 0usize); CAND_MAX];
            let mut ok = true;
            for (j, line) in lines.iter_mut().enumerate().take(nv) {
                let k = cand.get(j);
                let e = &r.edges[k];
                let v0 = (r.y0 - e.p[0]) * e.n[0] + (r.h0 - e.p[1]) * e.n[1];
                let s = e.n[0] * r.ty + e.n[1] * r.hs;
                if s >= -lr {
                    ok = false;
                    break;
                }
                *line = (v0, s, k);
            }
            if ok {
                return self.monotone_root(&waves, amp, &lines[..nv], t0, stop, stop_via);
            }
        }
        let m_wall = amp * waves.curvature_bound;
        let m_h = r.h_curvature_bound(t0, stop);
        let dh = Vector3::new(piece.d[0], piece.d[1], 0.0);
        let [c0, c1] = scale;
        let ta = d.dot(&dh);
        // Dead-end faces: the relief is taken at the point's projection onto the end plane
        // along the roadway axis, a point moving on its own line.
        let q_dir = d - dh * ta;
        let q0 = o - piece.v0;
        let a0 = q0.x * piece.d[0] + q0.y * piece.d[1];
        let cap_waves = |a_plane: f64| -> RayWaves {
            let base = o + dh * (a_plane - a0);
            self.relief.along(&base, &q_dir, lambda)
        };
        // For perpendicular end planes (k = 0, all dead ends) a_plane is the plane itself.
        let w_start = cap_start.then(|| cap_waves(0.0));
        let w_end = cap_end.then(|| cap_waves(piece.len));
        let mut t = t0;
        let k3 = amp * waves.cubic_bound;
        for _ in 0..MAX_STEPS {
            let (f, df, ddf, _) = waves.eval2(t);
            let (rr, dr) = (amp * f, amp * df);
            let y = r.y(t);
            let (h, hd) = r.h(t);
            // Active (smallest) constraint and its slope.
            let mut g = f64::INFINITY;
            let mut gs = 0.0;
            let mut gm = 0.0;
            let mut via = Via::Limit;
            let nv = cand.len(r.edges.len());
            let edge = |j: usize| {
                let k = cand.get(j);
                let e = &r.edges[k];
                let v = (y - e.p[0]) * e.n[0] + (h - e.p[1]) * e.n[1] - rr;
                let s = e.n[0] * r.ty + e.n[1] * hd - dr;
                (k, v, s, m_wall + e.n[1].abs() * m_h)
            };
            for j in 0..nv {
                let (k, v, s, m) = edge(j);
                if v < g {
                    (g, gs, gm, via) = (v, s, m, Via::Wall(k));
                }
            }
            let nt = r.n0 + r.n1 * t;
            let mut caps = [(0.0, 0.0, 0.0); 2];
            let mut ncaps = 0;
            if let Some(w) = &w_start {
                let (cf, cdf) = w.eval(t);
                let v = nt / c0 - amp * cf;
                let s = r.n1 / c0 - amp * cdf;
                let m = amp * w.curvature_bound;
                caps[ncaps] = (v, s, m);
                ncaps += 1;
                if v < g {
                    (g, gs, gm, via) = (v, s, m, Via::CapStart);
                }
            }
            if let Some(w) = &w_end {
                let (cf, cdf) = w.eval(t);
                let dt = r.d0 + r.d1 * t;
                let v = (dt - nt) / c1 - amp * cf;
                let s = (r.d1 - r.n1) / c1 - amp * cdf;
                let m = amp * w.curvature_bound;
                caps[ncaps] = (v, s, m);
                ncaps += 1;
                if v < g {
                    (g, gs, gm, via) = (v, s, m, Via::CapEnd);
                }
            }
            if g <= ROOT_TOL {
                // One Newton step onto the surface (tiny: g is below the tolerance).
                let tt = if gs < -1e-3 { t + g / -gs } else { t };
                return if tt < stop {
                    let grad = match via {
                        Via::Wall(_) => Some(waves.eval2(tt).3 * amp),
                        _ => None,
                    };
                    (tt.max(t0), via, grad)
                } else {
                    (stop, stop_via, None)
                };
            }
            // The step no constraint's lower bound can cross.
            // Walls: with the relief's curvature at t known, over a trial step h_try the
            // curvature of g is at least -A (f''(t) + K3 h_try) (K3 bounds the third
            // derivative of f): a tighter bound than the global one, often a much longer step
            // for grazing rays.
            let wall_step = |v: f64, s: f64, m: f64, beta_m: f64| {
                let safe = safe_step(v, s, m);
                if !safe.is_finite() {
                    return safe;
                }
                let h_try = 4.0 * safe;
                let m_eff = (amp * ddf + k3 * h_try).max(0.0) + beta_m;
                let h2 = safe_step(v, s, m_eff);
                safe.max(h2.min(h_try))
            };
            let mut step = match via {
                Via::Wall(k) => wall_step(g, gs, gm, r.edges[k].n[1].abs() * m_h),
                _ => safe_step(g, gs, gm),
            };
            for j in 0..nv {
                let (k, v, s, m) = edge(j);
                if step.is_finite() && v + s * step - 0.5 * m * step * step > 0.0 {
                    continue;
                }
                step = step.min(wall_step(v, s, m, r.edges[k].n[1].abs() * m_h));
            }
            for &(v, s, m) in &caps[..ncaps] {
                if step.is_finite() && v + s * step - 0.5 * m * step * step > 0.0 {
                    continue;
                }
                step = step.min(safe_step(v, s, m));
            }
            // The bound |relief| ≤ A: no relief face before its nominal depth reaches A
            // again: never needed for safety, but it ends the walk across a wide band.
            t += step;
            if t >= stop {
                return (stop, stop_via, None);
            }
        }
        (t, Via::Wall(1), None)
    }

    /// The root of min_k(v_k + s_k·t) − A·f(t) on [t0, stop), strictly decreasing (every
    /// s_k < −A·max|f'|), positive at t0: Halley steps safeguarded by bisection.
    fn monotone_root(
        &self,
        waves: &RayWaves,
        amp: f64,
        lines: &[(f64, f64, usize)],
        t0: f64,
        stop: f64,
        stop_via: Via,
    ) -> (f64, Via, Option<Vector3<f64>>) {
        // Bracket: g(t0) ≥ 0; g ≤ 0 where the nominal depth is −A. Start at the nominal
        // surface.
        let mut lo = t0;
        let mut hi = stop;
        let mut t = f64::INFINITY;
        for &(v0, s, _) in lines {
            hi = hi.min((-amp - v0) / s);
            t = t.min(-v0 / s);
        }
        let mut hi_checked = hi < stop;
        let mut t = t.clamp(lo, hi);
        let active = |t: f64| {
            let mut best = (f64::INFINITY, 0.0, 0usize);
            for &(v0, s, k) in lines {
                let v = v0 + s * t;
                if v < best.0 {
                    best = (v, s, k);
                }
            }
            best
        };
        let mut k = lines[0].2;
        for _ in 0..MAX_STEPS {
            let (f, df, ddf, grad) = waves.eval2(t);
            let (v, s, kk) = active(t);
            k = kk;
            let g = v - amp * f;
            let g1 = s - amp * df;
            let g2 = -amp * ddf;
            if g.abs() <= ROOT_TOL {
                let tt = t + g / -g1;
                return if tt < stop {
                    (tt.max(t0), Via::Wall(k), Some(grad * amp))
                } else {
                    (stop, stop_via, None)
                };
            }
            if g > 0.0 {
                lo = t;
            } else {
                hi = t;
                hi_checked = true;
            }
            // Halley: cubic convergence from the nominal surface (g'' is at hand).
            let den = 2.0 * g1 * g1 - g * g2;
            let mut tn = if den != 0.0 {
                t - 2.0 * g * g1 / den
            } else {
                t - g / g1
            };
            if !(tn > lo && tn < hi) {
                if !hi_checked && tn >= hi {
                    // The root may lie beyond the stop: look there once.
                    let (f, _) = waves.eval(stop);
                    if active(stop).0 - amp * f > 0.0 {
                        return (stop, stop_via, None);
                    }
                    hi_checked = true;
                }
                tn = 0.5 * (lo + hi);
            }
            if hi - lo < 1e-9 {
                return (tn, Via::Wall(k), Some(grad * amp));
            }
            t = tn;
        }
        (t, Via::Wall(k), None)
    }

    /// Outward... the surface normal (unit) of a hit, for the incidence angle.
    #[inline(never)]
    pub(super) fn hit_normal(&self, hit: &RockHit, p: &Vector3<f64>) -> Vector3<f64> {
        let Space::Piece(piece) = &self.spaces[hit.space] else {
            return Vector3::z();
        };
        let dh = Vector3::new(piece.d[0], piece.d[1], 0.0);
        let lh = Vector3::new(piece.l[0], piece.l[1], 0.0);
        let amp = piece.relief_amplitude;
        let lambda = piece.relief_wavelength;
        // ∇h = ẑ − dz·∇u, u = N/D.
        let grad_h = || {
            let c = p - piece.v0;
            let a = c.x * piece.d[0] + c.y * piece.d[1];
            let y = c.x * piece.l[0] + c.y * piece.l[1];
            let dk = piece.k1 - piece.k0;
            let n = a - piece.k0 * y;
            let dd = piece.len + dk * y;
            let gn = dh - lh * piece.k0;
            let gd = lh * dk;
            let gu = (gn * dd - gd * n) / (dd * dd);
            Vector3::z() - gu * piece.dz
        };
        let n = match hit.via {
            Via::Floor => grad_h(),
            Via::Wall(k) => {
                let e = self.sections[piece.section].edges()[k];
                let g = hit
                    .grad
                    .unwrap_or_else(|| self.relief.gradient(p, amp, lambda));
                lh * e.n[0] + grad_h() * e.n[1] - g
            }
            Via::CapStart | Via::CapEnd => {
                let c = p - piece.v0;
                let a = c.x * piece.d[0] + c.y * piece.d[1];
                let (plane, sign, k) = if hit.via == Via::CapStart {
                    (0.0, 1.0, piece.k0)
                } else {
                    (piece.len, -1.0, piece.k1)
                };
                let q = p + dh * (plane - a);
                let g = self.relief.gradient(&q, amp, lambda);
                let gp = g - dh * g.dot(&dh);
                (dh - lh * k) * sign / (1.0 + k * k).sqrt() - gp
            }
            _ => Vector3::z(),
        };
        let len = n.norm();
        if len > 0.0 { n / len } else { Vector3::z() }
    }

    pub(super) fn hit_surface(&self, hit: &RockHit) -> (SurfaceKind, f64) {
        let s = &self.surfaces[hit.space];
        match hit.via {
            Via::Ground => (SurfaceKind::Ground, s.reflectivity),
            _ => (s.kind, s.reflectivity),
        }
    }
}

/// Leaving the open air: down through the ground (a surface) or out of a side (not one).
fn air_exit(air: &OpenAir, o: &Vector3<f64>, d: &Vector3<f64>, t_s: f64, limit: f64) -> (f64, Via) {
    let mut stop = limit;
    let mut via = Via::Limit;
    let tg = first_below_linear(o.z - air.ground, d.z, t_s, stop);
    if tg < stop {
        stop = tg;
        via = Via::Ground;
    }
    for (v0, s) in [
        (o.x - air.min_en[0], d.x),
        (air.max_en[0] - o.x, -d.x),
        (o.y - air.min_en[1], d.y),
        (air.max_en[1] - o.y, -d.y),
    ] {
        let te = first_below_linear(v0, s, t_s, stop);
        if te < stop {
            stop = te;
            via = Via::Open;
        }
    }
    (stop, via)
}
