//! Euclidean clustering: points closer than `distance` (directly or through a chain of such
//! points) form one cluster. A hash grid of cells `distance` wide limits each point's
//! neighbour search to the 27 cells around it; union-find joins.

use nalgebra::Vector3;
use std::collections::HashMap;

/// Clusters as lists of point indices, each list ascending, the lists in order of their first
/// index (deterministic).
pub fn euclidean_clusters(points: &[Vector3<f64>], distance: f64) -> Vec<Vec<usize>> {
    if points.is_empty() || !(distance > 0.0) {
        return Vec::new();
    }
    let cell = |p: &Vector3<f64>| {
        (
            (p.x / distance).floor() as i64,
            (p.y / distance).floor() as i64,
            (p.z / distance).floor() as i64,
        )
    };
    let mut grid: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        grid.entry(cell(p)).or_default().push(i);
    }
    let mut parent: Vec<usize> = (0..points.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let d2 = distance * distance;
    for (i, p) in points.iter().enumerate() {
        let (cx, cy, cz) = cell(p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(list) = grid.get(&(cx + dx, cy + dy, cz + dz)) else {
                        continue;
                    };
                    for &j in list {
                        if j > i && (points[j] - p).norm_squared() < d2 {
                            let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                            if a != b {
                                parent[a.max(b)] = a.min(b);
                            }
                        }
                    }
                }
            }
        }
    }
    let mut index_of_root: HashMap<usize, usize> = HashMap::new();
    let mut clusters: Vec<Vec<usize>> = Vec::new();
    for i in 0..points.len() {
        let r = root(&mut parent, i);
        let k = *index_of_root.entry(r).or_insert_with(|| {
            clusters.push(Vec::new());
            clusters.len() - 1
        });
        clusters[k].push(i);
    }
    clusters
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chains_join_and_gaps_split() {
        let pts: Vec<_> = [0.0, 0.2, 0.4, 1.0, 1.25, 5.0]
            .iter()
            .map(|&x| Vector3::new(x, 0.0, 0.0))
            .collect();
        assert_eq!(
            euclidean_clusters(&pts, 0.3),
            vec![vec![0, 1, 2], vec![3, 4], vec![5]]
        );
        // Across a cell boundary and negative coordinates.
        let pts = vec![Vector3::new(-0.01, 0.0, 0.0), Vector3::new(0.01, 0.0, 0.0)];
        assert_eq!(euclidean_clusters(&pts, 0.3), vec![vec![0, 1]]);
        assert!(euclidean_clusters(&[], 0.3).is_empty());
    }
}
