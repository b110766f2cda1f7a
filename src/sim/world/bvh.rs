//! The triangle BVH both casters trace: obvhs's compressed 8-wide BVH (CWBVH, SIMD traversal
//! of four children at a time), with the triangles and their per-triangle data stored in the
//! BVH's leaf order so that a leaf's triangles sit together in memory.
//!
//! Coordinates are f32 in the world's mesh frame (see `World`): the caller subtracts the mesh
//! origin before casting.

use std::time::Duration;

use glam::Vec3A;
use obvhs::BvhBuildParams;
use obvhs::cwbvh::CwBvh;
use obvhs::cwbvh::builder::build_cwbvh_from_tris;
use obvhs::ray::{Ray, RayHit};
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
    let c = tri.v0 - ray.origin;
    let r = ray.direction.cross(c);
    let det = tri.ng.dot(ray.direction);
    if det == 0.0 {
        return f32::INFINITY;
    }
    let inv_det = 1.0 / det;
    let u = r.dot(tri.e2) * inv_det;
    let v = r.dot(tri.e1) * inv_det;
    if u >= -EDGE_SLACK && v >= -EDGE_SLACK && u + v <= 1.0 + EDGE_SLACK {
        let t = tri.ng.dot(c) * inv_det;
        if t >= ray.tmin && t <= ray.tmax {
            return t;
        }
    }
    f32::INFINITY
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
    }
}
