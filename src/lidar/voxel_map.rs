//! The local map: an incremental hashed voxel map, as iVox (Bai et al. 2022) — no tree, so
//! nothing is ever rebuilt on the hot path.
//!
//! Each voxel of `filter_size_map` holds at most `map_points_per_voxel` points, a new point only
//! if it is at least `map_min_point_distance_m` from those already there (the map stays as sparse
//! as the planes need). The k nearest neighbours of a query come from its voxel and the six that
//! share a face (iVox's NEARBY7). Voxels beyond `map_radius_m` of the vehicle are evicted every
//! tenth of that radius driven, so memory is bounded by the roadway within the radius, not by the
//! distance driven.

use super::config::{MAX_PLANE_NEIGHBOURS, MAX_POINTS_PER_VOXEL};
use super::{OdometryConfig, voxel_coords, voxel_key};
use nalgebra::Vector3;
use rustc_hash::FxHashMap;

#[derive(Clone, Copy)]
struct Voxel {
    /// Integer coordinates (for eviction by distance).
    coords: [i32; 3],
    len: u8,
    points: [[f64; 3]; MAX_POINTS_PER_VOXEL],
}

/// Neighbours found for a query: squared distances and points, nearest first.
#[derive(Clone, Copy, Debug)]
pub struct Neighbours {
    pub len: usize,
    pub dist2: [f64; MAX_PLANE_NEIGHBOURS],
    pub points: [[f64; 3]; MAX_PLANE_NEIGHBOURS],
}

impl Default for Neighbours {
    fn default() -> Self {
        Self {
            len: 0,
            dist2: [f64::INFINITY; MAX_PLANE_NEIGHBOURS],
            points: [[0.0; 3]; MAX_PLANE_NEIGHBOURS],
        }
    }
}

impl Neighbours {
    /// Keeps the `k` nearest (insertion into a short sorted array).
    #[inline]
    fn offer(&mut self, k: usize, d2: f64, p: &[f64; 3]) {
        if self.len == k && d2 >= self.dist2[k - 1] {
            return;
        }
        let mut i = self.len.min(k - 1);
        if self.len < k {
            self.len += 1;
        }
        while i > 0 && self.dist2[i - 1] > d2 {
            self.dist2[i] = self.dist2[i - 1];
            self.points[i] = self.points[i - 1];
            i -= 1;
        }
        self.dist2[i] = d2;
        self.points[i] = *p;
    }
}

const NEARBY7: [[i64; 3]; 7] = [
    [0, 0, 0],
    [1, 0, 0],
    [-1, 0, 0],
    [0, 1, 0],
    [0, -1, 0],
    [0, 0, 1],
    [0, 0, -1],
];

pub struct VoxelMap {
    size: f64,
    inv_size: f64,
    per_voxel: usize,
    min_dist2: f64,
    radius: f64,
    voxels: FxHashMap<u64, Voxel>,
    /// Where the last eviction pass was centred.
    evicted_at: Option<Vector3<f64>>,
    points: usize,
}

impl VoxelMap {
    pub fn new(cfg: &OdometryConfig) -> Self {
        Self {
            size: cfg.filter_size_map,
            inv_size: 1.0 / cfg.filter_size_map,
            per_voxel: cfg.map_points_per_voxel.clamp(1, MAX_POINTS_PER_VOXEL),
            min_dist2: cfg.map_min_point_distance_m.powi(2),
            radius: cfg.map_radius_m,
            voxels: FxHashMap::default(),
            evicted_at: None,
            points: 0,
        }
    }

    /// Forgets every point (a new local map); keeps the allocation.
    pub fn clear(&mut self) {
        self.voxels.clear();
        self.evicted_at = None;
        self.points = 0;
    }

    pub fn is_empty(&self) -> bool {
        self.points == 0
    }

    pub fn voxel_count(&self) -> usize {
        self.voxels.len()
    }

    pub fn point_count(&self) -> usize {
        self.points
    }

    /// Every point of the map (in no particular order).
    pub fn points(&self) -> impl Iterator<Item = Vector3<f64>> + '_ {
        self.voxels
            .values()
            .flat_map(|v| v.points[..v.len as usize].iter().map(|p| Vector3::from(*p)))
    }

    /// Inserts a point in G; returns whether it was kept.
    pub fn insert(&mut self, p: &Vector3<f64>) -> bool {
        let q = [p.x, p.y, p.z];
        let [ix, iy, iz] = voxel_coords(&q, self.inv_size);
        let v = self.voxels.entry(voxel_key(ix, iy, iz)).or_insert(Voxel {
            coords: [ix as i32, iy as i32, iz as i32],
            len: 0,
            points: [[0.0; 3]; MAX_POINTS_PER_VOXEL],
        });
        let n = v.len as usize;
        if n >= self.per_voxel {
            return false;
        }
        if v.points[..n].iter().any(|o| dist2(o, &q) < self.min_dist2) {
            return false;
        }
        v.points[n] = q;
        v.len += 1;
        self.points += 1;
        true
    }

    /// The `k` (≤ 10) nearest map points to `q` within its voxel and the six face neighbours.
    #[inline]
    pub fn nearest(&self, q: &Vector3<f64>, k: usize, out: &mut Neighbours) {
        let k = k.clamp(1, MAX_PLANE_NEIGHBOURS);
        *out = Neighbours::default();
        let q = [q.x, q.y, q.z];
        let [ix, iy, iz] = voxel_coords(&q, self.inv_size);
        for d in &NEARBY7 {
            if let Some(v) = self.voxels.get(&voxel_key(ix + d[0], iy + d[1], iz + d[2])) {
                for p in &v.points[..v.len as usize] {
                    out.offer(k, dist2(p, &q), p);
                }
            }
        }
    }

    /// Evicts the voxels farther than the radius from `centre` once the vehicle has moved a
    /// tenth of the radius since the last pass; returns the voxels removed.
    pub fn evict_far(&mut self, centre: &Vector3<f64>) -> usize {
        if let Some(c) = self.evicted_at
            && (centre - c).norm() < 0.1 * self.radius
        {
            return 0;
        }
        self.evicted_at = Some(*centre);
        self.evict_beyond(centre)
    }

    /// Evicts the voxels farther than the radius from `centre` now; returns the voxels removed.
    pub fn evict_beyond(&mut self, centre: &Vector3<f64>) -> usize {
        let (size, r2) = (self.size, self.radius * self.radius);
        let before = self.voxels.len();
        let mut removed_points = 0;
        self.voxels.retain(|_, v| {
            let c = Vector3::new(
                (v.coords[0] as f64 + 0.5) * size,
                (v.coords[1] as f64 + 0.5) * size,
                (v.coords[2] as f64 + 0.5) * size,
            );
            let keep = (c - centre).norm_squared() <= r2;
            if !keep {
                removed_points += v.len as usize;
            }
            keep
        });
        self.points -= removed_points;
        before - self.voxels.len()
    }
}

#[inline]
fn dist2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    x * x + y * y + z * z
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> VoxelMap {
        VoxelMap::new(&OdometryConfig {
            filter_size_map: 0.5,
            map_points_per_voxel: 4,
            map_min_point_distance_m: 0.05,
            map_radius_m: 20.0,
            ..OdometryConfig::default()
        })
    }

    #[test]
    fn bounded_voxels_and_the_nearest_neighbours_of_a_brute_force_search() {
        let mut m = map();
        let mut all = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let p = Vector3::new(
                    i as f64 * 0.11,
                    j as f64 * 0.13,
                    0.02 * ((i * j) % 7) as f64,
                );
                if m.insert(&p) {
                    all.push(p);
                }
            }
        }
        assert_eq!(m.point_count(), all.len());
        // A near duplicate is refused; so is a fifth point in a full voxel.
        assert!(!m.insert(&(all[0] + Vector3::new(0.01, 0.0, 0.0))));
        let q = Vector3::new(2.03, 2.51, 0.05);
        let mut n = Neighbours::default();
        m.nearest(&q, 5, &mut n);
        assert_eq!(n.len, 5);
        let mut brute: Vec<f64> = all.iter().map(|p| (p - q).norm_squared()).collect();
        brute.sort_by(f64::total_cmp);
        for k in 0..5 {
            assert!(
                (n.dist2[k] - brute[k]).abs() < 1e-12,
                "{k}: {} vs {}",
                n.dist2[k],
                brute[k]
            );
        }
    }

    #[test]
    fn voxels_beyond_the_radius_are_evicted() {
        let mut m = map();
        for x in 0..200 {
            m.insert(&Vector3::new(x as f64, 0.0, 0.0));
        }
        assert_eq!(m.voxel_count(), 200);
        let removed = m.evict_far(&Vector3::new(150.0, 0.0, 0.0));
        assert_eq!(m.voxel_count(), 40);
        assert_eq!(removed, 160);
        assert_eq!(m.point_count(), 40);
        // Moved less than a tenth of the radius: no pass.
        assert_eq!(m.evict_far(&Vector3::new(151.0, 0.0, 0.0)), 0);
    }
}
