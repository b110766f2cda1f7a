//! Free-space regions: straight roadway pieces (and niches) and the surface's open air.
//!
//! The world's free space is the union of these. A rock surface of one region that lies inside
//! another region is not a surface (junctions, crossings, niche openings, portals).

use nalgebra::Vector3;

use super::relief::ReliefField;
use super::section::Section;

/// Points closer than this to a region's boundary count as outside it: surfaces that coincide
/// (two floors at the same height at a junction) both stay solid instead of both vanishing.
pub const INSIDE_MARGIN: f64 = 1e-3;

/// A straight piece of roadway between two vertical end planes (mitre planes at bends,
/// perpendicular planes at the roadway's ends).
///
/// Coordinates of a point p: `a` along the horizontal direction `d` from `v0`, `y` along the
/// horizontal left `l`. The start plane is `a = k0·y`, the end plane `a = len + k1·y`; the
/// fraction `u` between them at that `y` sets the floor height `v0.z + u·dz`, so pieces that
/// meet at a mitre share their floor line exactly.
#[derive(Clone, Debug)]
pub struct Piece {
    pub v0: Vector3<f64>,
    pub d: [f64; 2],
    pub l: [f64; 2],
    pub len: f64,
    pub dz: f64,
    pub k0: f64,
    pub k1: f64,
    /// Index into the world's sections.
    pub section: usize,
    pub relief_amplitude: f64,
    pub relief_wavelength: f64,
}

/// Local coordinates of a point in a piece.
#[derive(Clone, Copy, Debug)]
pub struct PieceCoords {
    /// Fraction between start and end plane (0..1 inside).
    pub u: f64,
    /// Lateral offset, m (left positive).
    pub y: f64,
    /// Height above the floor, m.
    pub h: f64,
    /// Perpendicular distance to the nearer end plane, m (negative outside).
    pub end_depth: f64,
}

impl Piece {
    #[inline]
    pub fn coords(&self, p: &Vector3<f64>) -> PieceCoords {
        let qx = p.x - self.v0.x;
        let qy = p.y - self.v0.y;
        let a = qx * self.d[0] + qy * self.d[1];
        let y = qx * self.l[0] + qy * self.l[1];
        let a0 = self.k0 * y;
        let a1 = self.len + self.k1 * y;
        let u = (a - a0) / (a1 - a0);
        let h = p.z - (self.v0.z + u * self.dz);
        // Distance to the plane a = k·y is (a − k·y)/√(1 + k²).
        let end_depth = ((a - a0) / (1.0 + self.k0 * self.k0).sqrt())
            .min((a1 - a) / (1.0 + self.k1 * self.k1).sqrt());
        PieceCoords { u, y, h, end_depth }
    }

    /// World position of section point (y, h) at fraction u along the piece (nominal, no
    /// relief).
    #[inline]
    pub fn point(&self, u: f64, y: f64, h: f64) -> Vector3<f64> {
        let a = self.k0 * y + u * (self.len + (self.k1 - self.k0) * y);
        Vector3::new(
            self.v0.x + a * self.d[0] + y * self.l[0],
            self.v0.y + a * self.d[1] + y * self.l[1],
            self.v0.z + u * self.dz + h,
        )
    }

    /// Signed depth of p inside the piece's free space (relief included), m.
    #[inline]
    pub fn depth(&self, p: &Vector3<f64>, sections: &[Section], relief: &ReliefField) -> f64 {
        let c = self.coords(p);
        if c.end_depth < 0.0 {
            return c.end_depth;
        }
        let s = &sections[self.section];
        // Cheap reject before evaluating the relief field.
        let nominal = s.depth(c.y, c.h, 0.0);
        if nominal < -self.relief_amplitude {
            return nominal.min(c.end_depth);
        }
        let r = relief.displacement(p, self.relief_amplitude, self.relief_wavelength);
        s.depth(c.y, c.h, r).min(c.end_depth)
    }

    /// `self.depth(p, ..) > margin`, without the relief where the nominal depth decides.
    #[inline]
    pub fn inside(
        &self,
        p: &Vector3<f64>,
        sections: &[Section],
        relief: &ReliefField,
        margin: f64,
    ) -> bool {
        let c = self.coords(p);
        if c.end_depth <= margin {
            return false;
        }
        let s = &sections[self.section];
        let amp = self.relief_amplitude;
        let Some(nominal) = s.nominal_depth_above(c.y, c.h, margin - amp) else {
            return false;
        };
        if nominal - amp > margin {
            return true;
        }
        let r = relief.displacement(p, amp, self.relief_wavelength);
        s.depth(c.y, c.h, r) > margin
    }

    /// Horizontal bounding box corners of the nominal piece, grown by `pad`.
    pub fn bounds(&self, sections: &[Section], pad: f64) -> ([f64; 3], [f64; 3]) {
        let s = &sections[self.section];
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        let w = s.half_width * 1.5 + pad;
        for u in [0.0, 1.0] {
            for y in [-w, w] {
                for h in [-pad, s.height + pad] {
                    let p = self.point(u, y, h);
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                }
            }
        }
        (lo, hi)
    }
}

/// The surface area's open air: above the ground plane, within the rectangle.
#[derive(Clone, Debug)]
pub struct OpenAir {
    pub min_en: [f64; 2],
    pub max_en: [f64; 2],
    pub ground: f64,
}

impl OpenAir {
    #[inline]
    pub fn depth(&self, p: &Vector3<f64>) -> f64 {
        (p.z - self.ground)
            .min(p.x - self.min_en[0])
            .min(self.max_en[0] - p.x)
            .min(p.y - self.min_en[1])
            .min(self.max_en[1] - p.y)
    }
}

/// One free-space region.
#[derive(Clone, Debug)]
pub enum Space {
    Piece(Piece),
    Air(OpenAir),
}

impl Space {
    #[inline]
    pub fn depth(&self, p: &Vector3<f64>, sections: &[Section], relief: &ReliefField) -> f64 {
        match self {
            Space::Piece(piece) => piece.depth(p, sections, relief),
            Space::Air(air) => air.depth(p),
        }
    }

    /// `self.depth(p, ..) > margin`, faster.
    #[inline]
    pub fn inside(
        &self,
        p: &Vector3<f64>,
        sections: &[Section],
        relief: &ReliefField,
        margin: f64,
    ) -> bool {
        match self {
            Space::Piece(piece) => piece.inside(p, sections, relief, margin),
            Space::Air(air) => air.depth(p) > margin,
        }
    }

    pub fn bounds(&self, sections: &[Section], pad: f64) -> ([f64; 3], [f64; 3]) {
        match self {
            Space::Piece(piece) => piece.bounds(sections, pad),
            Space::Air(air) => (
                [air.min_en[0] - pad, air.min_en[1] - pad, air.ground - pad],
                [air.max_en[0] + pad, air.max_en[1] + pad, f64::INFINITY],
            ),
        }
    }
}

/// A uniform horizontal grid listing, per cell, the regions whose bounds overlap it: the
/// "is this wall inside another region" test looks at a handful of regions, not all.
#[derive(Clone, Debug)]
pub struct SpaceGrid {
    min: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    /// Cell → range in `items`.
    starts: Vec<u32>,
    items: Vec<u32>,
    /// Bounds per region, checked before the full depth test.
    boxes: Vec<([f64; 3], [f64; 3])>,
}

impl SpaceGrid {
    pub fn new(bounds: &[([f64; 3], [f64; 3])], cell: f64) -> Self {
        let mut min = [f64::INFINITY; 2];
        let mut max = [f64::NEG_INFINITY; 2];
        for (lo, hi) in bounds {
            for k in 0..2 {
                min[k] = min[k].min(lo[k]);
                max[k] = max[k].max(hi[k]);
            }
        }
        let nx = (((max[0] - min[0]) / cell).ceil() as usize).max(1);
        let ny = (((max[1] - min[1]) / cell).ceil() as usize).max(1);
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        for (i, (lo, hi)) in bounds.iter().enumerate() {
            let ix0 = ((lo[0] - min[0]) / cell).floor().max(0.0) as usize;
            let iy0 = ((lo[1] - min[1]) / cell).floor().max(0.0) as usize;
            let ix1 = (((hi[0] - min[0]) / cell).floor() as usize).min(nx - 1);
            let iy1 = (((hi[1] - min[1]) / cell).floor() as usize).min(ny - 1);
            for iy in iy0..=iy1 {
                for ix in ix0..=ix1 {
                    lists[iy * nx + ix].push(i as u32);
                }
            }
        }
        let mut starts = Vec::with_capacity(nx * ny + 1);
        let mut items = Vec::new();
        for l in &lists {
            starts.push(items.len() as u32);
            items.extend_from_slice(l);
        }
        starts.push(items.len() as u32);
        SpaceGrid {
            min,
            cell,
            nx,
            ny,
            starts,
            items,
            boxes: bounds.to_vec(),
        }
    }

    /// True if the bounds of some region other than `own` overlap the box [lo, hi].
    pub fn others_overlap(&self, lo: [f64; 3], hi: [f64; 3], own: usize) -> bool {
        let cell = |v: f64, min: f64, n: usize| {
            ((v - min) / self.cell).floor().clamp(0.0, (n - 1) as f64) as usize
        };
        let (ix0, ix1) = (
            cell(lo[0], self.min[0], self.nx),
            cell(hi[0], self.min[0], self.nx),
        );
        let (iy0, iy1) = (
            cell(lo[1], self.min[1], self.ny),
            cell(hi[1], self.min[1], self.ny),
        );
        (iy0..=iy1).any(|iy| {
            (ix0..=ix1).any(|ix| {
                let c = iy * self.nx + ix;
                self.items[self.starts[c] as usize..self.starts[c + 1] as usize]
                    .iter()
                    .any(|&i| {
                        let (blo, bhi) = &self.boxes[i as usize];
                        i as usize != own && (0..3).all(|k| lo[k] <= bhi[k] && hi[k] >= blo[k])
                    })
            })
        })
    }

    /// Regions whose bounds may contain p.
    #[inline]
    pub fn candidates(&self, p: &Vector3<f64>) -> impl Iterator<Item = usize> + '_ {
        let fx = (p.x - self.min[0]) / self.cell;
        let fy = (p.y - self.min[1]) / self.cell;
        let range = if fx >= 0.0 && fy >= 0.0 && (fx as usize) < self.nx && (fy as usize) < self.ny
        {
            let c = fy as usize * self.nx + fx as usize;
            self.starts[c] as usize..self.starts[c + 1] as usize
        } else {
            0..0
        };
        let q = [p.x, p.y, p.z];
        self.items[range]
            .iter()
            .map(|&i| i as usize)
            .filter(move |&i| {
                let (lo, hi) = &self.boxes[i];
                (0..3).all(|k| q[k] >= lo[k] && q[k] <= hi[k])
            })
    }
}
