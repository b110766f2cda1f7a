//! From a validated [`NetworkSpec`] to free-space regions and one triangle soup.
//!
//! Roadways become chains of straight pieces meeting on mitre planes; their walls, roof and
//! floor are meshed ring by ring (consecutive pieces share the mitre ring, so the tube is
//! watertight) with the relief baked into the vertices; dead ends get a rock face. Niches are
//! short capped pieces across a roadway wall. Clutter is meshed as solid objects.

use std::ops::Range;

use anyhow::Context;
use nalgebra::Vector3;

use super::relief::ReliefField;
use super::section::Section;
use super::space::{INSIDE_MARGIN, OpenAir, Piece, Space, SpaceGrid};
use super::spec::{BoxSpec, NetworkSpec, RoadwaySpec, SectionShape, SectionSpec, Side, SpecError};
use super::validate::MAX_TURN_DEG;

/// What kind of surface a triangle is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SurfaceKind {
    /// Roadway / niche walls, roof, floor and dead-end faces.
    Rock,
    /// The surface area's ground.
    Ground,
    /// Pipes, cables, roof bolts, boxes.
    Clutter,
    /// Buildings on the surface.
    Building,
}

/// Triangles of solid objects belong to no free-space region.
pub const NO_SPACE: u32 = u32::MAX;

/// Per-triangle data the ray caster needs after the BVH reports a hit.
#[derive(Clone, Copy, Debug)]
pub struct TriInfo {
    /// The region whose boundary this triangle is (NO_SPACE for solids).
    pub space: u32,
    /// Another region's bounds reach this triangle: a hit on it is a real surface only if it
    /// lies in no other region (a junction's walls, a niche's opening are not). False for
    /// solids and for the (most) triangles no other region comes near.
    pub shared: bool,
    pub kind: SurfaceKind,
    pub reflectivity: f32,
    /// Unit normal (either side).
    pub normal: [f32; 3],
}

/// A roadway as the world remembers it, for chainage and floor queries.
#[derive(Clone, Debug)]
pub struct RoadwayInfo {
    pub name: String,
    /// Its pieces in `spaces`.
    pub pieces: Range<usize>,
    /// Horizontal chainage at the start of each piece, plus the total at the end.
    pub chainage: Vec<f64>,
}

/// What the analytic ray caster needs to know about one region's surfaces.
#[derive(Clone, Copy, Debug)]
pub struct SpaceSurface {
    pub kind: SurfaceKind,
    pub reflectivity: f64,
    /// A rock face closes the piece at u = 0 / u = 1 (dead ends, niche ends). Ends without
    /// a face (mitres, open ends, the air's sides) are not surfaces.
    pub cap_start: bool,
    pub cap_end: bool,
    /// √(1 + k²) of the start and end planes (pieces), for the distance to them.
    pub end_scale: [f64; 2],
}

/// Everything `World` is made of, before the BVH.
pub struct Built {
    pub sections: Vec<Section>,
    pub spaces: Vec<Space>,
    /// Per region, parallel to `spaces`.
    pub surfaces: Vec<SpaceSurface>,
    pub grid: SpaceGrid,
    pub roadways: Vec<RoadwayInfo>,
    pub vertices: Vec<Vector3<f64>>,
    pub triangles: Vec<[u32; 3]>,
    pub infos: Vec<TriInfo>,
}

/// Floor-centre polyline of a validated roadway.
fn centreline(r: &RoadwaySpec) -> Vec<Vector3<f64>> {
    if let Some(points) = &r.points {
        return points.iter().map(|p| Vector3::from(*p)).collect();
    }
    let mut p = Vector3::from(r.start.unwrap_or_default());
    let mut out = vec![p];
    for s in r.segments.as_deref().unwrap_or_default() {
        let h = s.heading_deg.to_radians();
        p += Vector3::new(
            s.length_m * h.cos(),
            s.length_m * h.sin(),
            s.length_m * s.slope_deg.to_radians().tan(),
        );
        out.push(p);
    }
    out
}

/// Largest |y| of a section (trapezoids may be wider at the roof).
fn max_half_extent(spec: &SectionSpec) -> f64 {
    match spec.shape {
        SectionShape::Trapezoid => {
            (spec
                .width_m
                .max(spec.top_width_m.unwrap_or(0.8 * spec.width_m)))
                / 2.0
        }
        _ => spec.width_m / 2.0,
    }
}

/// The straight pieces of one roadway, with mitre coefficients at the bends.
fn pieces_of(r: &RoadwaySpec, path: &str, section: usize) -> Result<Vec<Piece>, SpecError> {
    let pts = centreline(r);
    let field = if r.points.is_some() {
        "points"
    } else {
        "segments"
    };
    let n = pts.len() - 1;
    let mut dirs = Vec::with_capacity(n);
    for i in 0..n {
        let (dx, dy) = (pts[i + 1].x - pts[i].x, pts[i + 1].y - pts[i].y);
        let len = (dx * dx + dy * dy).sqrt();
        let dz = pts[i + 1].z - pts[i].z;
        if len < 0.01 {
            return Err(SpecError::new(
                format!("{path}.{field}[{}]", i + 1),
                "this point is within 1 cm horizontally of the previous one: vertical or \
                 zero-length pieces are not supported",
            ));
        }
        if dz.abs() > len {
            return Err(SpecError::new(
                format!("{path}.{field}[{}]", i + 1),
                format!(
                    "slope of {:.1}° from the previous point: at most 45°",
                    (dz / len).atan().to_degrees()
                ),
            ));
        }
        dirs.push(([dx / len, dy / len], len, dz));
    }
    // k at the joint between piece i−1 and piece i, on each side.
    let mut k_start = vec![0.0; n];
    let mut k_end = vec![0.0; n];
    for i in 1..n {
        let (d0, _, _) = dirs[i - 1];
        let (d1, _, _) = dirs[i];
        let l0 = [-d0[1], d0[0]];
        let l1 = [-d1[1], d1[0]];
        let cos_turn = d0[0] * d1[0] + d0[1] * d1[1];
        if cos_turn < MAX_TURN_DEG.to_radians().cos() {
            return Err(SpecError::new(
                format!("{path}.{field}[{i}]"),
                format!(
                    "the roadway turns by {:.0}° here: at most {MAX_TURN_DEG}° (split it into \
                     two roadways that meet instead)",
                    cos_turn.clamp(-1.0, 1.0).acos().to_degrees()
                ),
            ));
        }
        let (mx, my) = (l0[0] + l1[0], l0[1] + l1[1]);
        let m_len = (mx * mx + my * my).sqrt();
        let m = [mx / m_len, my / m_len];
        let cos_half = m[0] * l1[0] + m[1] * l1[1];
        k_end[i - 1] = (m[0] * d0[0] + m[1] * d0[1]) / cos_half;
        k_start[i] = (m[0] * d1[0] + m[1] * d1[1]) / cos_half;
    }
    let w = max_half_extent(&r.section);
    let mut pieces = Vec::with_capacity(n);
    for i in 0..n {
        let (d, len, dz) = dirs[i];
        // The two mitre planes must not cross inside the section.
        let needed = (k_start[i].abs() + k_end[i].abs()) * w + 0.05;
        if len <= needed {
            return Err(SpecError::new(
                format!("{path}.{field}[{}]", i + 1),
                format!(
                    "piece {i} is {len:.2} m long but its bends need at least {needed:.2} m for a \
                     {:.2} m wide section",
                    2.0 * w
                ),
            ));
        }
        pieces.push(Piece {
            v0: pts[i],
            d,
            l: [-d[1], d[0]],
            len,
            dz,
            k0: k_start[i],
            k1: k_end[i],
            section,
            relief_amplitude: r.relief.amplitude_m,
            relief_wavelength: r.relief.wavelength_m,
        });
    }
    Ok(pieces)
}

/// Accumulates the triangle soup.
struct Mesh {
    vertices: Vec<Vector3<f64>>,
    triangles: Vec<[u32; 3]>,
    infos: Vec<TriInfo>,
}

impl Mesh {
    fn vertex(&mut self, p: Vector3<f64>) -> u32 {
        self.vertices.push(p);
        (self.vertices.len() - 1) as u32
    }

    fn triangle(&mut self, a: u32, b: u32, c: u32, space: u32, kind: SurfaceKind, refl: f64) {
        let (pa, pb, pc) = (
            self.vertices[a as usize],
            self.vertices[b as usize],
            self.vertices[c as usize],
        );
        let n = (pb - pa).cross(&(pc - pa));
        let norm = n.norm();
        if norm < 1e-12 {
            return; // degenerate sliver (e.g. a ring collapsing at a cap centre)
        }
        let n = n / norm;
        self.triangles.push([a, b, c]);
        self.infos.push(TriInfo {
            space,
            shared: space != NO_SPACE,
            kind,
            reflectivity: refl as f32,
            normal: [n.x as f32, n.y as f32, n.z as f32],
        });
    }

    fn quad(&mut self, a: u32, b: u32, c: u32, d: u32, space: u32, kind: SurfaceKind, refl: f64) {
        self.triangle(a, b, c, space, kind, refl);
        self.triangle(a, c, d, space, kind, refl);
    }

    /// The rock quads between two rings of `n` vertices each, from `a` and from `b`.
    fn rock_band(&mut self, a: u32, b: u32, n: u32, space: u32, refl: f64) {
        for j in 0..n {
            let j1 = (j + 1) % n;
            self.quad(a + j, a + j1, b + j1, b + j, space, SurfaceKind::Rock, refl);
        }
    }

    /// A box from its centre, its three half-axes (orthogonal).
    fn solid_box(&mut self, c: Vector3<f64>, ax: [Vector3<f64>; 3], kind: SurfaceKind, refl: f64) {
        let mut v = [0u32; 8];
        for (i, slot) in v.iter_mut().enumerate() {
            let s = |bit: usize| if i & (1 << bit) != 0 { 1.0 } else { -1.0 };
            *slot = self.vertex(c + ax[0] * s(0) + ax[1] * s(1) + ax[2] * s(2));
        }
        // Faces by fixing one axis bit.
        for (a, b, cc, d) in [
            (0, 2, 6, 4),
            (1, 5, 7, 3),
            (0, 4, 5, 1),
            (2, 3, 7, 6),
            (0, 1, 3, 2),
            (4, 6, 7, 5),
        ] {
            self.quad(v[a], v[b], v[cc], v[d], NO_SPACE, kind, refl);
        }
    }

    /// An open cylinder between two axis points.
    fn cylinder(&mut self, p0: Vector3<f64>, p1: Vector3<f64>, radius: f64, refl: f64) {
        const SIDES: usize = 8;
        let axis = (p1 - p0).normalize();
        let helper = if axis.z.abs() < 0.9 {
            Vector3::z()
        } else {
            Vector3::x()
        };
        let e1 = axis.cross(&helper).normalize();
        let e2 = axis.cross(&e1);
        let base = self.vertices.len() as u32;
        for end in [p0, p1] {
            for k in 0..SIDES {
                let a = std::f64::consts::TAU * k as f64 / SIDES as f64;
                self.vertex(end + (e1 * a.cos() + e2 * a.sin()) * radius);
            }
        }
        for k in 0..SIDES as u32 {
            let k1 = (k + 1) % SIDES as u32;
            let s = SIDES as u32;
            self.quad(
                base + k,
                base + k1,
                base + s + k1,
                base + s + k,
                NO_SPACE,
                SurfaceKind::Clutter,
                refl,
            );
        }
    }
}

/// Geometry context shared by the meshing steps.
struct Ctx<'a> {
    sections: &'a [Section],
    spaces: &'a [Space],
    grid: &'a SpaceGrid,
    relief: &'a ReliefField,
    step: f64,
}

impl Ctx<'_> {
    /// True if p is strictly inside a region other than those in `own`.
    fn inside_other(&self, p: &Vector3<f64>, own: &Range<usize>) -> bool {
        self.grid.candidates(p).any(|i| {
            !own.contains(&i) && self.spaces[i].depth(p, self.sections, self.relief) > INSIDE_MARGIN
        })
    }
}

/// Meshes a chain of pieces sharing one section as one watertight tube, with optional caps.
fn mesh_tube(
    m: &mut Mesh,
    ctx: &Ctx,
    pieces: Range<usize>,
    cap_start: bool,
    cap_end: bool,
    refl: f64,
) {
    let first = match &ctx.spaces[pieces.start] {
        Space::Piece(p) => p.clone(),
        Space::Air(_) => return,
    };
    let section = &ctx.sections[first.section];
    let ring = section.ring(ctx.step, false);
    let nr = ring.len() as u32;
    let max_y = ring.iter().fold(0.0f64, |a, v| a.max(v.y.abs()));
    let mut prev_ring: Option<u32> = None;
    let mut first_ring = 0;
    let mut last_ring = 0;
    for (idx, space_index) in pieces.clone().enumerate() {
        let Space::Piece(piece) = &ctx.spaces[space_index] else {
            continue;
        };
        let longest = piece.len + (piece.k0.abs() + piece.k1.abs()) * max_y;
        let steps = ((longest / ctx.step).ceil() as usize).max(1);
        for k in 0..=steps {
            if k == 0 && prev_ring.is_some() {
                continue; // the mitre ring is the previous piece's last ring
            }
            let u = k as f64 / steps as f64;
            let lateral = [
                piece.l[0] + (piece.k0 + u * (piece.k1 - piece.k0)) * piece.d[0],
                piece.l[1] + (piece.k0 + u * (piece.k1 - piece.k0)) * piece.d[1],
            ];
            let start = m.vertices.len() as u32;
            for v in &ring {
                let p = piece.point(u, v.y, v.h);
                let disp = if v.ny == 0.0 && v.nh == 0.0 {
                    0.0
                } else {
                    ctx.relief
                        .displacement(&p, piece.relief_amplitude, piece.relief_wavelength)
                };
                let dir = Vector3::new(v.ny * lateral[0], v.ny * lateral[1], v.nh);
                m.vertex(p + dir * disp);
            }
            if idx == 0 && k == 0 {
                first_ring = start;
            }
            if let Some(prev) = prev_ring {
                m.rock_band(prev, start, nr, space_index as u32, refl);
            }
            prev_ring = Some(start);
            last_ring = start;
        }
    }
    let last_space = pieces.end - 1;
    if cap_start {
        mesh_cap(m, ctx, pieces.start, 0.0, first_ring, nr, refl);
    }
    if cap_end {
        mesh_cap(m, ctx, last_space, 1.0, last_ring, nr, refl);
    }
}

/// A rock face closing a piece at u = 0 or 1: concentric rings shrinking towards the
/// section's centroid, relief along the roadway axis. The boundary is the tube's last ring
/// (`nr` vertices from `boundary`, its floor one edge); the inner rings have the floor split
/// too, so that the cap's relief is sampled every `step` across it.
fn mesh_cap(m: &mut Mesh, ctx: &Ctx, space: usize, u: f64, boundary: u32, nr: u32, refl: f64) {
    let Space::Piece(piece) = &ctx.spaces[space] else {
        return;
    };
    let section = &ctx.sections[piece.section];
    let ring = section.ring(ctx.step, true);
    let n = ring.len() as u32;
    // The split ring is the tube's ring with the floor's inner vertices 1..floor inserted.
    let floor = n + 1 - nr;
    let c = section.centroid();
    let reach = ring.iter().fold(0.0f64, |a, v| {
        a.max(((v.y - c[0]).powi(2) + (v.h - c[1]).powi(2)).sqrt())
    });
    let levels = ((reach / ctx.step).ceil() as usize).max(1);
    // Inward axis: into the piece.
    let sign = if u == 0.0 { 1.0 } else { -1.0 };
    let axis = Vector3::new(piece.d[0], piece.d[1], 0.0) * sign;
    let rock = |m: &mut Mesh, a: u32, b: u32, c: u32| {
        m.triangle(a, b, c, space as u32, SurfaceKind::Rock, refl);
    };
    let mut outer: Option<u32> = None;
    for level in 1..levels {
        let s = 1.0 - level as f64 / levels as f64;
        let start = m.vertices.len() as u32;
        for v in &ring {
            let (y, h) = (c[0] + s * (v.y - c[0]), c[1] + s * (v.h - c[1]));
            let p = piece.point(u, y, h);
            let disp = ctx
                .relief
                .displacement(&p, piece.relief_amplitude, piece.relief_wavelength);
            m.vertex(p + axis * disp);
        }
        match outer {
            Some(outer) => m.rock_band(outer, start, n, space as u32, refl),
            None => {
                // From the boundary: its floor edge (0 → 1) to the split floor 0..=floor, fanned
                // from both ends; the other edges map one to one (boundary j ↔ split j + floor − 1).
                let (o0, o1) = (boundary, boundary + 1);
                let half = floor / 2;
                for k in 1..=half {
                    rock(m, o0, start + k, start + k - 1);
                }
                rock(m, o0, o1, start + half);
                for k in half + 1..=floor {
                    rock(m, o1, start + k, start + k - 1);
                }
                for j in 1..nr {
                    let j1 = (j + 1) % nr;
                    let (i, i1) = (j + floor - 1, if j1 == 0 { 0 } else { j1 + floor - 1 });
                    m.quad(
                        boundary + j,
                        boundary + j1,
                        start + i1,
                        start + i,
                        space as u32,
                        SurfaceKind::Rock,
                        refl,
                    );
                }
            }
        }
        outer = Some(start);
    }
    let p = piece.point(u, c[0], c[1]);
    let disp = ctx
        .relief
        .displacement(&p, piece.relief_amplitude, piece.relief_wavelength);
    let centre = m.vertex(p + axis * disp);
    match outer {
        Some(outer) => {
            for j in 0..n {
                rock(m, outer + j, outer + (j + 1) % n, centre);
            }
        }
        None => {
            for j in 0..nr {
                rock(m, boundary + j, boundary + (j + 1) % nr, centre);
            }
        }
    }
}

/// Piece index and fraction for a chainage along a roadway.
pub fn locate(info: &RoadwayInfo, chainage: f64) -> Option<(usize, f64)> {
    let total = *info.chainage.last()?;
    if !(0.0..=total).contains(&chainage) {
        return None;
    }
    let n = info.chainage.len() - 1;
    let i = info.chainage[..n]
        .iter()
        .rposition(|&s| s <= chainage)
        .unwrap_or(0);
    let len = info.chainage[i + 1] - info.chainage[i];
    Some((info.pieces.start + i, (chainage - info.chainage[i]) / len))
}

fn piece_at(spaces: &[Space], i: usize) -> &Piece {
    match &spaces[i] {
        Space::Piece(p) => p,
        Space::Air(_) => unreachable!("roadway ranges hold pieces only"),
    }
}

fn box_axes(b: &BoxSpec) -> (Vector3<f64>, [Vector3<f64>; 3]) {
    let yaw = b.yaw_deg.to_radians();
    let (c, s) = (yaw.cos(), yaw.sin());
    let centre = Vector3::from(b.base_centre) + Vector3::new(0.0, 0.0, b.size_m[2] / 2.0);
    (
        centre,
        [
            Vector3::new(c, s, 0.0) * (b.size_m[0] / 2.0),
            Vector3::new(-s, c, 0.0) * (b.size_m[1] / 2.0),
            Vector3::new(0.0, 0.0, b.size_m[2] / 2.0),
        ],
    )
}

/// A wall triangle whose corners and centre all lie this deep inside one other region is
/// dropped: it is a junction's wall or a niche's opening, never a surface. (Regions are convex
/// prisms up to the smooth relief, so a triangle this deep at its corners is inside throughout.)
const CULL_DEPTH: f64 = 0.02;

/// Drops the region triangles that lie inside another region (see `CULL_DEPTH`), and clears
/// `shared` on those whose box no other region's bounds overlap: the caster's
/// inside-another-region test (which starts from the same bounds) could never pass them
/// through, so it is skipped for them.
fn cull_inner_walls(m: &mut Mesh, ctx: &Ctx) {
    // f32 rounding of the mesh and of the hit point: a little slack on the triangle's box.
    const SLACK: f64 = 0.01;
    let mut keep = vec![true; m.triangles.len()];
    for ((t, info), keep) in m.triangles.iter().zip(m.infos.iter_mut()).zip(&mut keep) {
        if info.space == NO_SPACE {
            continue;
        }
        let own = info.space as usize;
        let corners = t.map(|v| m.vertices[v as usize]);
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in &corners {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k] - SLACK);
                hi[k] = hi[k].max(p[k] + SLACK);
            }
        }
        info.shared = ctx.grid.others_overlap(lo, hi, own);
        if !info.shared {
            continue;
        }
        let centre = (corners[0] + corners[1] + corners[2]) / 3.0;
        *keep = !ctx.grid.candidates(&centre).any(|j| {
            j != own
                && [centre, corners[0], corners[1], corners[2]]
                    .iter()
                    .all(|p| ctx.spaces[j].depth(p, ctx.sections, ctx.relief) > CULL_DEPTH)
        });
    }
    let mut k = keep.iter();
    m.triangles.retain(|_| *k.next().unwrap_or(&true));
    let mut k = keep.iter();
    m.infos.retain(|_| *k.next().unwrap_or(&true));
}

/// Builds regions and meshes. The spec must have passed `validate()`. With `mesh_rock` false
/// only the solids (clutter, buildings) are meshed: the roadways, niches and ground are cast
/// analytically from the regions (`cast.rs`); the full mesh is kept for the reference caster.
pub fn build(spec: &NetworkSpec, relief: &ReliefField, mesh_rock: bool) -> anyhow::Result<Built> {
    let step = spec.mesh_step_m;
    let mut sections = Vec::new();
    let mut spaces = Vec::new();
    let mut surfaces = Vec::new();
    let mut roadways = Vec::new();
    for (i, r) in spec.roadways.iter().enumerate() {
        let path = format!("network.roadways[{i}]");
        sections.push(Section::new(&r.section, step));
        let pieces = pieces_of(r, &path, sections.len() - 1)?;
        let start = spaces.len();
        let n = pieces.len();
        let mut chainage = vec![0.0];
        for (k, p) in pieces.into_iter().enumerate() {
            let (k0, k1) = (p.k0, p.k1);
            chainage.push(chainage.last().copied().unwrap_or(0.0) + p.len);
            spaces.push(Space::Piece(p));
            surfaces.push(SpaceSurface {
                kind: SurfaceKind::Rock,
                reflectivity: r.reflectivity,
                cap_start: k == 0 && !r.open_start,
                cap_end: k + 1 == n && !r.open_end,
                end_scale: [(1.0 + k0 * k0).sqrt(), (1.0 + k1 * k1).sqrt()],
            });
        }
        roadways.push(RoadwayInfo {
            name: r.name.clone(),
            pieces: start..spaces.len(),
            chainage,
        });
    }
    // Niches: a capped piece from the roadway's centre line out through the wall.
    let mut chamber_spaces = Vec::new();
    for (i, c) in spec.chambers.iter().enumerate() {
        let path = format!("network.chambers[{i}]");
        let ri = spec
            .roadways
            .iter()
            .position(|r| r.name == c.roadway)
            .context("validated chamber roadway")?;
        let info = &roadways[ri];
        let (pi, u) = locate(info, c.chainage_m).ok_or_else(|| {
            SpecError::new(
                format!("{path}.chainage_m"),
                format!(
                    "{} m is beyond roadway {:?}, which is {:.1} m long",
                    c.chainage_m,
                    c.roadway,
                    info.chainage.last().copied().unwrap_or(0.0)
                ),
            )
        })?;
        let road = piece_at(&spaces, pi).clone();
        let (road_height, road_half_width) = (
            sections[road.section].height,
            sections[road.section].half_width,
        );
        if c.height_m > road_height - 0.01 {
            return Err(SpecError::new(
                format!("{path}.height_m"),
                format!(
                    "{} m: a niche must be lower than its roadway's centre height ({} m)",
                    c.height_m, road_height
                ),
            )
            .into());
        }
        let sign = if c.side == Side::Left { 1.0 } else { -1.0 };
        let d = [road.l[0] * sign, road.l[1] * sign];
        sections.push(Section::new(
            &SectionSpec {
                shape: SectionShape::Rectangle,
                width_m: c.width_m,
                height_m: c.height_m,
                wall_height_m: None,
                top_width_m: None,
            },
            step,
        ));
        chamber_spaces.push((spaces.len(), c.reflectivity));
        surfaces.push(SpaceSurface {
            kind: SurfaceKind::Rock,
            reflectivity: c.reflectivity,
            cap_start: true,
            cap_end: true,
            end_scale: [1.0, 1.0],
        });
        spaces.push(Space::Piece(Piece {
            v0: road.point(u, 0.0, 0.0),
            d,
            l: [-d[1], d[0]],
            len: road_half_width + c.depth_m,
            dz: 0.0,
            k0: 0.0,
            k1: 0.0,
            section: sections.len() - 1,
            relief_amplitude: c.relief.amplitude_m,
            relief_wavelength: c.relief.wavelength_m,
        }));
    }
    let air_space = spec.surface.as_ref().map(|s| {
        surfaces.push(SpaceSurface {
            kind: SurfaceKind::Ground,
            reflectivity: s.reflectivity,
            cap_start: false,
            cap_end: false,
            end_scale: [1.0, 1.0],
        });
        spaces.push(Space::Air(OpenAir {
            min_en: s.min_en,
            max_en: s.max_en,
            ground: s.height_m,
        }));
        spaces.len() - 1
    });
    let bounds: Vec<_> = spaces.iter().map(|s| s.bounds(&sections, 0.5)).collect();
    let grid = SpaceGrid::new(&bounds, 10.0);
    let ctx = Ctx {
        sections: &sections,
        spaces: &spaces,
        grid: &grid,
        relief,
        step,
    };
    let mut m = Mesh {
        vertices: Vec::new(),
        triangles: Vec::new(),
        infos: Vec::new(),
    };
    if mesh_rock {
        for (r, info) in spec.roadways.iter().zip(&roadways) {
            mesh_tube(
                &mut m,
                &ctx,
                info.pieces.clone(),
                !r.open_start,
                !r.open_end,
                r.reflectivity,
            );
        }
        for &(space, refl) in &chamber_spaces {
            mesh_tube(&mut m, &ctx, space..space + 1, true, true, refl);
        }
    }
    mesh_clutter(&mut m, &ctx, spec, &roadways);
    if let (Some(s), Some(air)) = (&spec.surface, air_space) {
        // Flat ground as a grid of ~5 m cells; ground inside a roadway is not drawn by the
        // ray caster (portal), which needs no hole in the mesh.
        let nx = (((s.max_en[0] - s.min_en[0]) / 5.0).ceil() as usize).clamp(1, 2000);
        let ny = (((s.max_en[1] - s.min_en[1]) / 5.0).ceil() as usize).clamp(1, 2000);
        if mesh_rock {
            let base = m.vertices.len() as u32;
            for iy in 0..=ny {
                for ix in 0..=nx {
                    m.vertex(Vector3::new(
                        s.min_en[0] + (s.max_en[0] - s.min_en[0]) * ix as f64 / nx as f64,
                        s.min_en[1] + (s.max_en[1] - s.min_en[1]) * iy as f64 / ny as f64,
                        s.height_m,
                    ));
                }
            }
            let w = nx as u32 + 1;
            for iy in 0..ny as u32 {
                for ix in 0..nx as u32 {
                    let a = base + iy * w + ix;
                    m.quad(
                        a,
                        a + 1,
                        a + w + 1,
                        a + w,
                        air as u32,
                        SurfaceKind::Ground,
                        s.reflectivity,
                    );
                }
            }
        }
        for b in &s.buildings {
            let (c, ax) = box_axes(b);
            m.solid_box(c, ax, SurfaceKind::Building, b.reflectivity);
        }
    }
    cull_inner_walls(&mut m, &ctx);
    Ok(Built {
        sections,
        spaces,
        surfaces,
        grid,
        roadways,
        vertices: m.vertices,
        triangles: m.triangles,
        infos: m.infos,
    })
}

/// Pipes, roof bolts and boxes. Pieces of pipe and bolts that would float inside another
/// roadway (junction mouths, niche openings) are left out, as they are in a real roadway.
fn mesh_clutter(m: &mut Mesh, ctx: &Ctx, spec: &NetworkSpec, roadways: &[RoadwayInfo]) {
    let info_of = |name: &str| roadways.iter().find(|r| r.name == name);
    for pipe in &spec.clutter.pipes {
        let Some(info) = info_of(&pipe.roadway) else {
            continue;
        };
        let total = *info.chainage.last().unwrap_or(&0.0);
        let (from, to) = (
            pipe.from_m.min(total),
            pipe.to_m.unwrap_or(total).min(total),
        );
        let radius = pipe.diameter_m / 2.0;
        for pi in info.pieces.clone() {
            let piece = piece_at(ctx.spaces, pi);
            let section = &ctx.sections[piece.section];
            let Some(half) = section.half_width_at(pipe.height_m + radius) else {
                continue;
            };
            let side = if pipe.side == Side::Left { 1.0 } else { -1.0 };
            let y = side * (half - pipe.wall_gap_m - radius);
            let c0 = info.chainage[pi - info.pieces.start];
            let (s0, s1) = (from.max(c0), to.min(c0 + piece.len));
            if s1 <= s0 {
                continue;
            }
            // ~1 m lengths, so the junction clipping is fine-grained.
            let parts = ((s1 - s0).ceil() as usize).max(1);
            for k in 0..parts {
                let ua = (s0 + (s1 - s0) * k as f64 / parts as f64 - c0) / piece.len;
                let ub = (s0 + (s1 - s0) * (k + 1) as f64 / parts as f64 - c0) / piece.len;
                let pa = piece.point(ua, y, pipe.height_m);
                let pb = piece.point(ub, y, pipe.height_m);
                if ctx.inside_other(&((pa + pb) * 0.5), &info.pieces) {
                    continue;
                }
                m.cylinder(pa, pb, radius, pipe.reflectivity);
            }
        }
    }
    for bolts in &spec.clutter.roof_bolts {
        let Some(info) = info_of(&bolts.roadway) else {
            continue;
        };
        let total = *info.chainage.last().unwrap_or(&0.0);
        let to = bolts.to_m.unwrap_or(total).min(total);
        let mut s = bolts.from_m;
        while s <= to {
            if let Some((pi, u)) = locate(info, s) {
                let piece = piece_at(ctx.spaces, pi);
                let section = &ctx.sections[piece.section];
                let roof_w = 2.0 * section.roof_half_width;
                let n = bolts.per_row as usize;
                for j in 0..n {
                    let y = -0.4 * roof_w + (j as f64 + 0.5) * 0.8 * roof_w / n as f64;
                    mesh_bolt(
                        m,
                        ctx,
                        piece,
                        u,
                        y,
                        bolts.plate_m,
                        bolts.standoff_m,
                        bolts.reflectivity,
                        &info.pieces,
                    );
                }
            }
            s += bolts.spacing_m;
        }
    }
    for b in &spec.clutter.boxes {
        let (c, ax) = box_axes(b);
        m.solid_box(c, ax, SurfaceKind::Clutter, b.reflectivity);
    }
}

/// One roof-bolt plate: a small box hanging `standoff` below the (relief-displaced) roof,
/// reaching up into the rock so no gap shows on a sloping arch.
#[allow(clippy::too_many_arguments)]
fn mesh_bolt(
    m: &mut Mesh,
    ctx: &Ctx,
    piece: &Piece,
    u: f64,
    y: f64,
    plate: f64,
    standoff: f64,
    refl: f64,
    own: &Range<usize>,
) {
    let section = &ctx.sections[piece.section];
    let half = plate / 2.0;
    let mut lowest = f64::INFINITY;
    let mut highest = f64::NEG_INFINITY;
    for dy in [-half, half] {
        let Some(h) = section.roof_at(y + dy) else {
            return;
        };
        let p = piece.point(u, y + dy, h);
        let disp = ctx
            .relief
            .displacement(&p, piece.relief_amplitude, piece.relief_wavelength);
        lowest = lowest.min(h - disp);
        highest = highest.max(h + piece.relief_amplitude + 0.02);
    }
    let bottom = lowest - standoff;
    let centre = piece.point(u, y, 0.5 * (bottom + highest));
    if ctx.inside_other(&piece.point(u, y, bottom), own) {
        return;
    }
    let d = Vector3::new(piece.d[0], piece.d[1], 0.0);
    let l = Vector3::new(piece.l[0], piece.l[1], 0.0);
    m.solid_box(
        centre,
        [
            d * half,
            l * half,
            Vector3::z() * (0.5 * (highest - bottom)),
        ],
        SurfaceKind::Clutter,
        refl,
    );
}
