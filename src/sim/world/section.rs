//! A roadway cross-section as a convex polygon in (y, h): y horizontal to the left of the
//! roadway's direction, h up from the floor. The same polygon makes the mesh rings and answers
//! "how deep inside is this point", so the mesh and the free-space test agree.

use super::spec::{SectionShape, SectionSpec};

/// One polygon edge with its inward unit normal and whether it carries relief (the floor does
/// not: the vehicle drives on it).
#[derive(Clone, Copy, Debug)]
pub struct Edge {
    /// A point on the edge.
    pub p: [f64; 2],
    /// Inward unit normal.
    pub n: [f64; 2],
    pub relief: bool,
}

/// A point of the perimeter used as a mesh ring vertex.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RingVertex {
    pub y: f64,
    pub h: f64,
    /// Inward direction along which relief displaces it, per metre of relief: the unit
    /// normal, horizontal at the floor corners, zero on the floor.
    pub ny: f64,
    pub nh: f64,
}

/// Convex cross-section polygon, counter-clockwise seen from behind (looking along the
/// roadway): floor from right (−y) to left (+y), up the left wall, over the roof, down the right.
#[derive(Clone, Debug)]
pub struct Section {
    /// Corners, counter-clockwise, starting at the right floor corner.
    corners: Vec<[f64; 2]>,
    edges: Vec<Edge>,
    /// The relief-carrying edges (all but the floor) as a·y + b·h + g (inward distance), for
    /// the ray caster's loops.
    pub wall_a: Vec<f64>,
    pub wall_b: Vec<f64>,
    pub wall_g: Vec<f64>,
    /// Floor width / 2.
    pub half_width: f64,
    /// Height at the centre line.
    pub height: f64,
    /// Half the width of the roof (the flat part, or the arch's span).
    pub roof_half_width: f64,
}

impl Section {
    /// The polygon of a (validated) section spec. Arches are cut into chords of at most
    /// `step` m (the chord sagitta is ≤ step²/(8R), a few mm).
    pub fn new(spec: &SectionSpec, step: f64) -> Section {
        let w2 = spec.width_m / 2.0;
        let h = spec.height_m;
        let mut corners = vec![[-w2, 0.0], [w2, 0.0]];
        let mut roof_half_width = w2;
        match spec.shape {
            SectionShape::Rectangle => {
                corners.push([w2, h]);
                corners.push([-w2, h]);
            }
            SectionShape::Trapezoid => {
                let t2 = spec.top_width_m.unwrap_or(0.8 * spec.width_m) / 2.0;
                roof_half_width = t2;
                corners.push([t2, h]);
                corners.push([-t2, h]);
            }
            SectionShape::Arch => {
                let wall = arch_wall_height(spec);
                let rise = h - wall;
                // Circle through (±w2, wall) and (0, h): radius R, centre at h − R.
                let r = (w2 * w2 + rise * rise) / (2.0 * rise);
                let zc = h - r;
                let half_angle = (w2 / r).asin();
                // Counter-clockwise over the roof runs from the left springing (+y) to the right.
                let arc_len = 2.0 * half_angle * r;
                let n = ((arc_len / step).ceil() as usize).max(4);
                corners.push([w2, wall]);
                for k in 1..n {
                    // Angle measured from +h axis, positive towards +y.
                    let a = half_angle * (1.0 - 2.0 * k as f64 / n as f64);
                    corners.push([r * a.sin(), zc + r * a.cos()]);
                }
                corners.push([-w2, wall]);
            }
        }
        let mut edges = Vec::with_capacity(corners.len());
        for i in 0..corners.len() {
            let a = corners[i];
            let b = corners[(i + 1) % corners.len()];
            let (dy, dh) = (b[0] - a[0], b[1] - a[1]);
            let len = (dy * dy + dh * dh).sqrt();
            // Counter-clockwise polygon: inward normal is the edge direction turned left.
            edges.push(Edge {
                p: a,
                n: [-dh / len, dy / len],
                relief: i != 0,
            });
        }
        let walls = &edges[1..];
        Section {
            wall_a: walls.iter().map(|e| e.n[0]).collect(),
            wall_b: walls.iter().map(|e| e.n[1]).collect(),
            wall_g: walls
                .iter()
                .map(|e| -(e.p[0] * e.n[0] + e.p[1] * e.n[1]))
                .collect(),
            corners,
            edges,
            half_width: w2,
            height: h,
            roof_half_width,
        }
    }

    /// Signed depth of (y, h) inside the polygon after each wall moves inward by `relief`
    /// (the floor never moves): > 0 inside, < 0 outside. Min over edges (exact inside, a lower
    /// bound on the distance outside, which is all the callers need).
    #[inline]
    pub fn depth(&self, y: f64, h: f64, relief: f64) -> f64 {
        let mut d = f64::INFINITY;
        for e in &self.edges {
            let dist = (y - e.p[0]) * e.n[0] + (h - e.p[1]) * e.n[1];
            let dist = if e.relief { dist - relief } else { dist };
            d = d.min(dist);
        }
        d
    }

    /// Nominal depth (no relief) if it is above `floor_at`, else None (stops at the first
    /// edge below it).
    #[inline]
    pub fn nominal_depth_above(&self, y: f64, h: f64, floor_at: f64) -> Option<f64> {
        if h <= floor_at {
            return None;
        }
        let mut d = h;
        for k in 0..self.wall_a.len() {
            let v = self.wall_a[k] * y + self.wall_b[k] * h + self.wall_g[k];
            if v <= floor_at {
                return None;
            }
            if v < d {
                d = v;
            }
        }
        Some(d)
    }

    /// The polygon's edges, counter-clockwise from the floor (edge 0, the only one without
    /// relief).
    pub fn edges(&self) -> &[Edge] {
        &self.edges
    }

    /// Perimeter vertices for mesh rings: every edge with relief cut into pieces of at most
    /// `step` m, and the flat floor too if `split_floor` (a tube's floor needs no vertices
    /// inside: a third fewer triangles for the ray caster; a cap's rings do, for its relief).
    /// Corner normals are the edge normals averaged, except the two floor corners, which move
    /// sideways along the floor to where the moved wall meets it (the floor stays flat).
    pub fn ring(&self, step: f64, split_floor: bool) -> Vec<RingVertex> {
        let n = self.corners.len();
        let mut out = Vec::new();
        for i in 0..n {
            let a = self.corners[i];
            let b = self.corners[(i + 1) % n];
            let e = self.edges[i];
            let prev = self.edges[(i + n - 1) % n];
            // Normal at corner a: shared by the previous edge and this one. A floor corner
            // moves along the floor to where the wall, moved by r along its normal n, meets
            // it: by r / n_y (the floor stays flat, and the corner is the exact one).
            let (ny, nh) = match (prev.relief, e.relief) {
                (false, _) => (1.0 / e.n[0], 0.0),
                (_, false) => (1.0 / prev.n[0], 0.0),
                _ => {
                    let (sy, sh) = (prev.n[0] + e.n[0], prev.n[1] + e.n[1]);
                    let l = (sy * sy + sh * sh).sqrt();
                    (sy / l, sh / l)
                }
            };
            out.push(RingVertex {
                y: a[0],
                h: a[1],
                ny,
                nh,
            });
            let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
            let pieces = if e.relief || split_floor {
                ((len / step).ceil() as usize).max(1)
            } else {
                1
            };
            let (ny, nh) = if e.relief {
                (e.n[0], e.n[1])
            } else {
                (0.0, 0.0)
            };
            for k in 1..pieces {
                let t = k as f64 / pieces as f64;
                out.push(RingVertex {
                    y: a[0] + t * (b[0] - a[0]),
                    h: a[1] + t * (b[1] - a[1]),
                    ny,
                    nh,
                });
            }
        }
        out
    }

    /// Centroid of the corners (strictly inside a convex polygon): the cap's centre.
    pub fn centroid(&self) -> [f64; 2] {
        let n = self.corners.len() as f64;
        let (sy, sh) = self
            .corners
            .iter()
            .fold((0.0, 0.0), |(a, b), c| (a + c[0], b + c[1]));
        [sy / n, sh / n]
    }

    /// Nominal roof height above the floor at lateral offset `y` (None outside the width).
    pub fn roof_at(&self, y: f64) -> Option<f64> {
        // Highest h on the polygon boundary at this y: intersect the vertical line with edges
        // that are not the floor.
        let mut best: Option<f64> = None;
        let n = self.corners.len();
        for i in 1..n {
            let a = self.corners[i];
            let b = self.corners[(i + 1) % n];
            let (lo, hi) = if a[0] < b[0] { (a, b) } else { (b, a) };
            if y < lo[0] || y > hi[0] || hi[0] == lo[0] {
                continue;
            }
            let t = (y - lo[0]) / (hi[0] - lo[0]);
            let h = lo[1] + t * (hi[1] - lo[1]);
            best = Some(best.map_or(h, |b: f64| b.max(h)));
        }
        best
    }

    /// Half-width of the free space at height `h` above the floor (None above the roof).
    pub fn half_width_at(&self, h: f64) -> Option<f64> {
        if !(0.0..=self.height).contains(&h) {
            return None;
        }
        // Bisection on y: the polygon is convex and symmetric, so depth(y, h) falls with |y|.
        let (mut lo, mut hi) = (0.0, self.half_width * 3.0);
        if self.depth(0.0, h, 0.0) < 0.0 && h > 0.0 {
            return None;
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            // The floor edge gives depth = h at h ≥ 0, so only walls/roof decide.
            if self.depth(mid, h.max(1e-9), 0.0) >= 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(lo)
    }

    #[cfg(test)]
    fn corner_count(&self) -> usize {
        self.corners.len()
    }
}

/// Wall height of an arch section, with the documented default.
pub fn arch_wall_height(spec: &SectionSpec) -> f64 {
    spec.wall_height_m.unwrap_or_else(|| {
        let semicircle = spec.height_m - spec.width_m / 2.0;
        if semicircle > 0.0 {
            semicircle
        } else {
            spec.height_m * 2.0 / 3.0
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(shape: SectionShape) -> SectionSpec {
        SectionSpec {
            shape,
            width_m: 5.0,
            height_m: 4.0,
            wall_height_m: None,
            top_width_m: None,
        }
    }

    #[test]
    fn rectangle_depth_is_distance_to_nearest_side() {
        let s = Section::new(&spec(SectionShape::Rectangle), 0.25);
        assert!((s.depth(0.0, 1.0, 0.0) - 1.0).abs() < 1e-12); // floor is nearest
        assert!((s.depth(2.0, 2.0, 0.0) - 0.5).abs() < 1e-12); // left wall
        assert!((s.depth(2.0, 2.0, 0.1) - 0.4).abs() < 1e-12); // relief moves walls only
        assert!((s.depth(0.0, 0.3, 0.1) - 0.3).abs() < 1e-12); // floor does not move
        assert!(s.depth(2.6, 2.0, 0.0) < 0.0);
        assert!(s.depth(0.0, 4.1, 0.0) < 0.0);
    }

    #[test]
    fn semicircular_arch_has_wall_height_h_minus_half_width() {
        let s = Section::new(&spec(SectionShape::Arch), 0.25);
        // wall 1.5 m, semicircle radius 2.5 centred at h = 1.5.
        assert!((s.roof_at(0.0).unwrap() - 4.0).abs() < 1e-9);
        let y = 2.5 * (0.6f64).sin();
        let expect = 1.5 + 2.5 * (0.6f64).cos();
        assert!(
            (s.roof_at(y).unwrap() - expect).abs() < 0.01,
            "chord error is small"
        );
        assert!((s.half_width_at(1.0).unwrap() - 2.5).abs() < 1e-9);
        assert!(s.corner_count() > 20);
    }

    #[test]
    fn trapezoid_half_width_narrows_linearly() {
        let s = Section::new(&spec(SectionShape::Trapezoid), 0.25);
        // floor 5 m, roof 4 m, at h = 2 the half-width is 2.25.
        assert!((s.half_width_at(2.0).unwrap() - 2.25).abs() < 1e-9);
        assert!(s.half_width_at(4.5).is_none());
    }

    #[test]
    fn ring_floor_is_one_piece_and_its_corners_point_sideways() {
        let s = Section::new(&spec(SectionShape::Rectangle), 0.5);
        let ring = s.ring(0.5, false);
        let c0 = ring[0];
        assert_eq!((c0.y, c0.h), (-2.5, 0.0));
        assert!((c0.ny - 1.0).abs() < 1e-12 && c0.nh.abs() < 1e-12);
        // The floor has no vertex inside: the next one is the other floor corner.
        let c1 = ring[1];
        assert_eq!((c1.y, c1.h), (2.5, 0.0));
        assert!((c1.ny + 1.0).abs() < 1e-12 && c1.nh.abs() < 1e-12);
        // Walls and roof 4 + 5 + 4 = 13 m in 0.5 m pieces, plus the floor's one.
        assert_eq!(ring.len(), 27);
        // Split, the floor's 5 m are 10 pieces: its inner vertices have no relief normal.
        let split = s.ring(0.5, true);
        assert_eq!(split.len(), 36);
        assert_eq!((split[1].y, split[1].h), (-2.0, 0.0));
        assert_eq!((split[1].ny, split[1].nh), (0.0, 0.0));
        assert_eq!((split[10].y, split[10].h), (2.5, 0.0));
        assert_eq!(&split[10..], &ring[1..]);
    }
}
