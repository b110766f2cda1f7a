//! The saved map of localization (`crate::localize`), paged into the frontend's voxel map: the
//! whole map is kept compact in tiles (f32 points), and only what lies within the local map's
//! radius (`lidar_odometry.map_radius_m`) is in the voxel map, as when mapping. A whole mine in
//! the voxel map would hold every voxel at its full size and make each neighbour search a
//! walk through a table far larger than the caches; paged, memory and search stay those of the
//! mapping frontend.

use crate::lidar::VoxelMap;
use nalgebra::Vector3;
use rustc_hash::{FxHashMap, FxHashSet};

pub struct SavedMap {
    tile_m: f64,
    radius: f64,
    tiles: FxHashMap<[i32; 3], Vec<[f32; 3]>>,
    /// Tiles wholly within the radius at the last paging, so wholly in the voxel map.
    loaded: FxHashSet<[i32; 3]>,
    paged_at: Option<Vector3<f64>>,
    points: usize,
}

impl SavedMap {
    /// `points` in G; `radius` the local map's, m.
    pub fn new(points: &[Vector3<f64>], radius: f64) -> Self {
        // A fifth of the radius: the tiles crossing the radius (paged each time) stay a thin
        // shell of the sphere.
        let tile_m = (radius / 5.0).max(1.0);
        let mut tiles: FxHashMap<[i32; 3], Vec<[f32; 3]>> = FxHashMap::default();
        for p in points {
            let key = [0, 1, 2].map(|k| (p[k] / tile_m).floor() as i32);
            tiles
                .entry(key)
                .or_default()
                .push([p.x as f32, p.y as f32, p.z as f32]);
        }
        Self {
            tile_m,
            radius,
            tiles,
            loaded: FxHashSet::default(),
            paged_at: None,
            points: points.len(),
        }
    }

    pub fn len(&self) -> usize {
        self.points
    }

    pub fn is_empty(&self) -> bool {
        self.points == 0
    }

    /// Once the vehicle (at `centre`, in G) has moved a tenth of the radius since the last
    /// paging: the voxels beyond the radius leave `map`, the saved points within it come in
    /// (a point already there is not inserted twice: `VoxelMap::insert` keeps points apart).
    /// Returns whether it paged.
    pub fn page(&mut self, map: &mut VoxelMap, centre: &Vector3<f64>) -> bool {
        if let Some(c) = self.paged_at
            && (centre - c).norm() < 0.1 * self.radius
        {
            return false;
        }
        self.paged_at = Some(*centre);
        map.evict_beyond(centre);
        let half_diagonal = self.tile_m * 3f64.sqrt() / 2.0;
        let (r, tile_m) = (self.radius, self.tile_m);
        let centre_of = |t: &[i32; 3]| Vector3::from(t.map(|v| (f64::from(v) + 0.5) * tile_m));
        // A tile reaching beyond the radius may have lost voxels to the eviction.
        self.loaded
            .retain(|t| (centre_of(t) - centre).norm() <= r - half_diagonal);
        for (t, points) in &self.tiles {
            if self.loaded.contains(t) {
                continue;
            }
            let d = (centre_of(t) - centre).norm();
            if d > r + half_diagonal {
                continue;
            }
            for p in points {
                let q = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                if (q - centre).norm_squared() <= r * r {
                    map.insert(&q);
                }
            }
            if d <= r - half_diagonal {
                self.loaded.insert(*t);
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lidar::OdometryConfig;

    #[test]
    fn only_the_radius_is_in_the_voxel_map_and_what_comes_back_is_whole() {
        let cfg = OdometryConfig {
            map_radius_m: 50.0,
            ..OdometryConfig::default()
        };
        // A 400 m line of points every 0.2 m along x.
        let points: Vec<_> = (0..2000)
            .map(|i| Vector3::new(i as f64 * 0.2, 0.0, 0.0))
            .collect();
        let mut saved = SavedMap::new(&points, cfg.map_radius_m);
        let mut map = VoxelMap::new(&cfg);
        let in_radius = |c: f64| points.iter().filter(|p| (p.x - c).abs() <= 50.0).count();
        assert!(saved.page(&mut map, &Vector3::zeros()));
        assert_eq!(map.point_count(), in_radius(0.0));
        // Not again before a tenth of the radius.
        assert!(!saved.page(&mut map, &Vector3::new(4.0, 0.0, 0.0)));
        // Out to 200 m and back: the same points as at the start.
        for x in (0..=200).step_by(5) {
            saved.page(&mut map, &Vector3::new(x as f64, 0.0, 0.0));
        }
        assert!(map.point_count() <= in_radius(200.0) + 10);
        let mut x = 200;
        while x > 0 {
            x -= 5;
            saved.page(&mut map, &Vector3::new(x as f64, 0.0, 0.0));
        }
        assert_eq!(map.point_count(), in_radius(0.0));
        assert_eq!(saved.len(), 2000);
    }
}
