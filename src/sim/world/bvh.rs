//! The triangle BVH both casters trace: obvhs's compressed 8-wide BVH (CWBVH, SIMD traversal
//! of four children at a time), with the triangles and their per-triangle data stored in the
//! BVH's leaf order so that a leaf's triangles sit together in memory.
//!
//! Coordinates are f32 in the world's mesh frame (see `World`): the caller subtracts the mesh
//! origin before casting.

use std::time::Duration;

use glam::UVec2;
use glam::Vec3A;
use obvhs::BvhBuildParams;
use obvhs::cwbvh::CwBvh;
use obvhs::cwbvh::builder::build_cwbvh_from_tris;
use obvhs::cwbvh::node::CwBvhNode;
use obvhs::ray::{Ray, RayHit, safe_inverse};
use obvhs::rt_triangle::RtTriangle;
use obvhs::triangle::Triangle;

/// Triangles with data of type `T` each, ready to cast rays against.
pub struct TriBvh<T> {
    bvh: CwBvh,
    /// Per BVH primitive (`bvh.primitive_indices` order): the triangle and its data.
    tris: Vec<RtTriangle>,
    data: Vec<T>,
}

impl<T: Copy> TriBvh<T> {
    /// Builds the BVH of `triangles` (indices into `vertices`), `data[i]` belonging to
    /// triangle i. None if there are no triangles.
    pub fn new(vertices: &[[f32; 3]], triangles: &[[u32; 3]], data: &[T]) -> Option<TriBvh<T>> {
        assert_eq!(triangles.len(), data.len(), "one datum per triangle");
        if triangles.is_empty() {
            return None;
        }
        let tris: Vec<Triangle> = triangles
            .iter()
            .map(|t| {
                let v = |i: u32| Vec3A::from_array(vertices[i as usize]);
                Triangle {
                    v0: v(t[0]),
                    v1: v(t[1]),
                    v2: v(t[2]),
                }
            })
            .collect();
        // The slowest preset (reinsertion over all nodes, spatial pre-splits): the fastest
        // traversal on benches/raycast.rs, and the build is a small part of a simulation.
        let bvh = build_cwbvh_from_tris(
            &tris,
            BvhBuildParams::very_slow_build(),
            &mut Duration::default(),
        );
        let (tris, data) = bvh
            .primitive_indices
            .iter()
            .map(|&i| (RtTriangle::from(&tris[i as usize]), data[i as usize]))
            .unzip();
        Some(TriBvh { bvh, tris, data })
    }

    /// Number of BVH primitives (triangles; more if the builder split large ones).
    pub fn len(&self) -> usize {
        self.tris.len()
    }

    /// The nearest triangle along `origin + t·dir` with `tmin ≤ t ≤ tmax` that `accept(data, t)`
    /// takes (a hit it refuses does not hide the ones behind it), with its data and t.
    #[inline]
    pub fn cast(
        &self,
        origin: [f32; 3],
        dir: [f32; 3],
        tmin: f32,
        tmax: f32,
        mut accept: impl FnMut(&T, f32) -> bool,
    ) -> Option<(T, f32)> {
        let ray = Ray::new(
            Vec3A::from_array(origin),
            Vec3A::from_array(dir),
            tmin,
            tmax,
        );
        let mut hit = RayHit::none();
        let found = self.bvh.ray_traverse(ray, &mut hit, |ray, id| {
            let t = intersect(&self.tris[id], ray);
            if t.is_finite() && accept(&self.data[id], t) {
                t
            } else {
                f32::INFINITY
            }
        });
        found.then(|| (self.data[hit.primitive_id as usize], hit.t))
    }

    /// [`cast`](Self::cast) for up to [`PACKET`] rays from one `origin` (a LiDAR column fires
    /// its beams together): ray i goes along `dirs[i]` over 0 ≤ t < `tmax[i]` (not cast if
    /// `tmax[i]` ≤ 0), `accept(i, data, t)` filters its hits, and `out[i]` receives what
    /// `cast` would give it. Rays of the same direction signs are traced as one packet, so a
    /// BVH node they all pass is visited once for all of them.
    pub fn cast_fan(
        &self,
        origin: [f32; 3],
        dirs: &[[f32; 3]],
        tmax: &[f32],
        mut accept: impl FnMut(usize, &T, f32) -> bool,
        out: &mut [Option<(T, f32)>],
    ) {
        let n = dirs.len();
        assert!(
            n <= PACKET && tmax.len() == n && out.len() == n,
            "one packet"
        );
        out.fill(None);
        let mut done = 0u32;
        for first in 0..n {
            if done & (1 << first) != 0 || tmax[first] <= 0.0 {
                continue;
            }
            // The rays from `first` on that share its octant form one packet.
            let oct = octant(&dirs[first]);
            let mut lanes = [usize::MAX; PACKET];
            let mut m = 0;
            for i in first..n {
                if done & (1 << i) == 0 && tmax[i] > 0.0 && octant(&dirs[i]) == oct {
                    lanes[m] = i;
                    m += 1;
                    done |= 1 << i;
                }
            }
            if m == 1 {
                out[first] = self.cast(origin, dirs[first], 0.0, tmax[first], |d, t| {
                    accept(first, d, t)
                });
            } else {
                self.trace_packet(origin, dirs, tmax, &lanes[..m], &mut accept, out);
            }
        }
    }

    /// Traces the rays `lanes` (2..=PACKET of them, one octant) as one packet.
    fn trace_packet(
        &self,
        origin: [f32; 3],
        dirs: &[[f32; 3]],
        tmax: &[f32],
        lanes: &[usize],
        accept: &mut impl FnMut(usize, &T, f32) -> bool,
        out: &mut [Option<(T, f32)>],
    ) {
        let d0 = dirs[lanes[0]];
        let mut p = Packet {
            origin: Vec3A::from_array(origin),
            dir: [[d0[0]; PACKET], [d0[1]; PACKET], [d0[2]; PACKET]],
            tmax: [-1.0; PACKET],
            inv_lo: [f32::INFINITY; 3],
            inv_hi: [f32::NEG_INFINITY; 3],
            negative: [false; 3],
        };
        for (l, &i) in lanes.iter().enumerate() {
            p.tmax[l] = tmax[i];
            for axis in 0..3 {
                p.dir[axis][l] = dirs[i][axis];
                let inv = safe_inverse(dirs[i][axis]);
                p.inv_lo[axis] = p.inv_lo[axis].min(inv);
                p.inv_hi[axis] = p.inv_hi[axis].max(inv);
            }
        }
        for axis in 0..3 {
            p.negative[axis] = p.inv_hi[axis] < 0.0;
        }
        let mut best = [u32::MAX; PACKET];
        let mut packet_tmax = p.reach();
        let mut state = self.bvh.new_traversal(Vec3A::from_array(d0));
        let mut node;
        obvhs::traverse!(
            self.bvh,
            node,
            state,
            p.node_hits(node, packet_tmax, state.oct_inv4),
            {
                let id = state.primitive_id as usize;
                let t = p.intersect(&self.tris[id]);
                let mut improved = false;
                for (l, &i) in lanes.iter().enumerate() {
                    if t[l] < p.tmax[l] && accept(i, &self.data[id], t[l]) {
                        p.tmax[l] = t[l];
                        best[l] = id as u32;
                        improved = true;
                    }
                }
                if improved {
                    packet_tmax = p.reach();
                }
            }
        );
        for (l, &i) in lanes.iter().enumerate() {
            if best[l] != u32::MAX {
                out[i] = Some((self.data[best[l] as usize], p.tmax[l]));
            }
        }
    }
}

/// Barycentric slack of [`intersect`]: neighbouring triangles overlap by this fraction of
/// their size, more than the f32 rounding of the barycentrics of a hit 100 m away
/// (~1e-7 × range / triangle size).
const EDGE_SLACK: f32 = 1e-4;

/// Möller–Trumbore as `RtTriangle::intersect`, but watertight: obvhs's test refuses a zero
/// barycentric with its sign bit set, so a ray through a shared edge or vertex (a LiDAR in a
/// roadway meshed on a regular grid sends many) can miss both triangles and leave the tube.
/// Here the barycentrics may be `EDGE_SLACK` below zero: such a ray hits both.
/// INFINITY for a miss or a hit outside [tmin, tmax].
#[inline(always)]
fn intersect(tri: &RtTriangle, ray: &Ray) -> f32 {
    let c = (tri.v0 - ray.origin).to_array();
    let t = moller_trumbore(
        tri,
        c,
        tri.ng.dot(Vec3A::from_array(c)),
        ray.direction.to_array(),
    );
    if t >= ray.tmin && t <= ray.tmax {
        t
    } else {
        f32::INFINITY
    }
}

/// The watertight Möller–Trumbore test of [`intersect`] for the ray from `v0 - c` along `d`
/// (`ng_c` = ng·c, the same for every ray from one origin): t, or INFINITY for a miss. Written
/// without branches so that the packet caster's loop over rays vectorises; the single-ray and
/// packet casters share it, so both give the same bits.
#[inline(always)]
fn moller_trumbore(tri: &RtTriangle, c: [f32; 3], ng_c: f32, d: [f32; 3]) -> f32 {
    let r = [
        d[1] * c[2] - d[2] * c[1],
        d[2] * c[0] - d[0] * c[2],
        d[0] * c[1] - d[1] * c[0],
    ];
    let det = tri.ng.x * d[0] + tri.ng.y * d[1] + tri.ng.z * d[2];
    let inv_det = 1.0 / det;
    let u = (r[0] * tri.e2.x + r[1] * tri.e2.y + r[2] * tri.e2.z) * inv_det;
    let v = (r[0] * tri.e1.x + r[1] * tri.e1.y + r[2] * tri.e1.z) * inv_det;
    let hit = det != 0.0 && u >= -EDGE_SLACK && v >= -EDGE_SLACK && u + v <= 1.0 + EDGE_SLACK;
    if hit { ng_c * inv_det } else { f32::INFINITY }
}

/// Rays per packet of [`TriBvh::cast_fan`]: 8 casts an OS1 column 1.7× faster than one ray at
/// a time on benches/raycast.rs; 4 gains less, 16 no more.
pub const PACKET: usize = 8;
const _: () = assert!(
    PACKET <= 32,
    "cast_fan keeps the rays it has traced in a u32"
);

/// A packet of up to [`PACKET`] rays from one origin whose directions have the same signs on
/// every axis, traced together: a node is entered when the packet's bounding fan may reach it,
/// a triangle is tested against every ray of the packet.
struct Packet {
    origin: Vec3A,
    /// Directions, one array per axis (structure of arrays, so the lane loops vectorise).
    dir: [[f32; PACKET]; 3],
    /// Each ray's current tmax; −1 for an unused lane (every hit is at t ≥ 0).
    tmax: [f32; PACKET],
    /// Per axis, the smallest and the largest `safe_inverse` of the rays' direction components
    /// (the same sign for all), and whether that sign is negative.
    inv_lo: [f32; 3],
    inv_hi: [f32; 3],
    negative: [bool; 3],
}

impl Packet {
    /// Entered-child mask of `node` for the packet, in the layout `traverse!` expects (as
    /// `CwBvhNode::intersect_ray`). For each child box and axis, a ray's slab distances are
    /// linear in its inverse direction component, so their extremes over the packet come from
    /// the two ends of the packet's range: a child is entered if the latest entry is not after
    /// the earliest exit, within [0, the largest tmax]. That is a superset of the children any
    /// one of the rays enters; the small relative margin covers the rounding that differs from
    /// the single-ray test's.
    #[inline(always)]
    fn node_hits(&self, node: &CwBvhNode, tmax: f32, oct_inv4: u32) -> u32 {
        let extent = node.compute_extent();
        let rel = Vec3A::from(node.p) - self.origin;
        let mut t_near = [f32::EPSILON; 8];
        let mut t_far = [tmax; 8];
        let q = [
            (&node.child_min_x, &node.child_max_x),
            (&node.child_min_y, &node.child_max_y),
            (&node.child_min_z, &node.child_max_z),
        ];
        for axis in 0..3 {
            let (q_near, q_far) = if self.negative[axis] {
                (q[axis].1, q[axis].0)
            } else {
                (q[axis].0, q[axis].1)
            };
            let (lo, hi) = (self.inv_lo[axis], self.inv_hi[axis]);
            let (e_lo, e_hi) = (extent[axis] * lo, extent[axis] * hi);
            let (r_lo, r_hi) = (rel[axis] * lo, rel[axis] * hi);
            for i in 0..8 {
                let (n, f) = (q_near[i] as f32, q_far[i] as f32);
                let near = (n * e_lo + r_lo).min(n * e_hi + r_hi);
                let far = (f * e_lo + r_lo).max(f * e_hi + r_hi);
                t_near[i] = t_near[i].max(near);
                t_far[i] = t_far[i].min(far);
            }
        }
        let (child_bits8, bit_index8) = node.get_child_and_index_bits(oct_inv4);
        let mut hit_mask = 0u32;
        for i in 0..8 {
            if t_near[i] <= t_far[i] * (1.0 + 1e-5) + 1e-5 {
                let child_bits = ((child_bits8 >> (i * 8)) & 0xff) as u32;
                let bit_index = ((bit_index8 >> (i * 8)) & 0xff) as u32;
                hit_mask |= child_bits << bit_index;
            }
        }
        hit_mask
    }

    /// How far the packet still reaches: the largest tmax of its rays.
    #[inline(always)]
    fn reach(&self) -> f32 {
        self.tmax.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b))
    }

    /// t of every lane's ray with `tri` ([`moller_trumbore`]; INFINITY for a miss or t < 0).
    #[inline(always)]
    fn intersect(&self, tri: &RtTriangle) -> [f32; PACKET] {
        let c = (tri.v0 - self.origin).to_array();
        let ng_c = tri.ng.dot(Vec3A::from_array(c));
        let mut t = [f32::INFINITY; PACKET];
        for (l, t) in t.iter_mut().enumerate() {
            let d = [self.dir[0][l], self.dir[1][l], self.dir[2][l]];
            let hit = moller_trumbore(tri, c, ng_c, d);
            *t = if hit >= 0.0 { hit } else { f32::INFINITY };
        }
        t
    }
}

/// The sign pattern of a direction (bit k: component k is negative, −0 included, as
/// `safe_inverse` gives it a negative inverse).
fn octant(d: &[f32; 3]) -> u8 {
    (d[0].is_sign_negative() as u8)
        | (d[1].is_sign_negative() as u8) << 1
        | (d[2].is_sign_negative() as u8) << 2
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A closed-around rectangular tube 5 m × 4 m, 100 m along x, meshed as the roadways are:
    /// rings every 0.25 m (the floor one edge), quads of two triangles between them.
    fn tube() -> TriBvh<u32> {
        let mut ring = vec![[-2.5f32, -2.0]];
        ring.extend((0..16).map(|k| [2.5, -2.0 + k as f32 * 0.25]));
        ring.extend((0..20).map(|k| [2.5 - k as f32 * 0.25, 2.0]));
        ring.extend((0..16).map(|k| [-2.5, 2.0 - k as f32 * 0.25]));
        let n = ring.len() as u32;
        let mut v = Vec::new();
        for i in 0..=400 {
            v.extend(ring.iter().map(|p| [i as f32 * 0.25 - 50.0, p[0], p[1]]));
        }
        let mut t = Vec::new();
        for i in 0..400u32 {
            let (a, b) = (i * n, (i + 1) * n);
            for j in 0..n {
                let j1 = (j + 1) % n;
                t.push([a + j, a + j1, b + j1]);
                t.push([a + j, b + j1, b + j]);
            }
        }
        let data: Vec<u32> = (0..t.len() as u32).collect();
        TriBvh::new(&v, &t, &data).expect("triangles")
    }

    #[test]
    fn rays_through_shared_edges_and_vertices_hit() {
        let w = tube();
        // From points on the mesh's grid lines, along the axes and obliquely through grid
        // vertices: every ray must find the wall, roof or floor.
        let dirs = [
            [0.0, 1.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, -1.0],
            [0.6, 0.8, 0.0],
            [0.0, 0.6, 0.8],
        ];
        let mut leaks = Vec::new();
        for i in 0..40 {
            for k in -7..=7 {
                let o = [i as f32 * 0.25 - 20.0, 0.0, k as f32 * 0.25];
                for d in dirs {
                    if w.cast(o, d, 0.0, 500.0, |_, _| true).is_none() {
                        leaks.push((o, d));
                    }
                }
                // The same rays as fans: packets of one octant (+y with +z, the others alone)
                // and a packet of rays fanned in the x–y plane through the grid vertices.
                let mut fan = dirs.to_vec();
                fan.extend((1..=2).map(|j| {
                    let a = j as f32 * 0.2;
                    [a.sin(), a.cos(), 0.0]
                }));
                let mut out = vec![None; fan.len()];
                w.cast_fan(o, &fan, &vec![500.0; fan.len()], |_, _, _| true, &mut out);
                for (d, hit) in fan.iter().zip(&out) {
                    if hit.is_none() {
                        leaks.push((o, *d));
                    }
                }
            }
        }
        assert!(
            leaks.is_empty(),
            "{} rays leak, e.g. {:?}",
            leaks.len(),
            &leaks[..leaks.len().min(4)]
        );
        let (_, t) = w
            .cast([-20.0, 0.0, 0.0], [0.0, 1.0, 0.0], 0.0, 500.0, |_, _| true)
            .expect("hit");
        assert!((t - 2.5).abs() < 1e-6, "t {t}");
    }

    #[test]
    fn refused_hits_do_not_hide_the_ones_behind() {
        // Two parallel walls: refusing the nearer one gives the farther.
        let mut v = Vec::new();
        for y in [1.0f32, 3.0] {
            v.extend([[-1.0, y, -1.0], [1.0, y, -1.0], [0.0, y, 1.0]]);
        }
        let b = TriBvh::new(&v, &[[0, 1, 2], [3, 4, 5]], &["near", "far"]).expect("triangles");
        let all = b.cast([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], 0.0, 10.0, |_, _| true);
        assert_eq!(all, Some(("near", 1.0)));
        let far = b.cast([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], 0.0, 10.0, |d, _| {
            *d != "near"
        });
        assert_eq!(far, Some(("far", 3.0)));
        let none = b.cast([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], 0.0, 2.0, |d, _| {
            *d != "near"
        });
        assert_eq!(none, None);
        // In a fan, each ray's own filter: ray 0 takes all, ray 1 refuses "near".
        let mut out = [None; 2];
        let dirs = [[0.0, 1.0, 0.0], [0.01, 1.0, 0.0]];
        b.cast_fan(
            [0.0; 3],
            &dirs,
            &[10.0, 10.0],
            |i, d, _| i == 0 || *d != "near",
            &mut out,
        );
        assert_eq!(out[0], Some(("near", 1.0)));
        assert_eq!(out[1].map(|h| h.0), Some("far"));
    }
}
