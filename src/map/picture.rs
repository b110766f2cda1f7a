//! The top-down picture's layout (no I/O, no drawing library): which pixel shows which part of
//! G, the map rasterised and coloured by height, and where the trajectory, the targets, the
//! scale bar, the north arrow and the height legend go. `map_files::png` and `map_files::svg`
//! draw the same layout.
//!
//! G is ENU at the origin (docs/conventions.md): +y is north there, so north is up.

use super::{GlobalMap, MapTarget};
use nalgebra::{Isometry3, Vector2};

/// Margin around the drawn extent, px.
const MARGIN_PX: f64 = 40.0;
/// Band below the map for the scale bar and the height legend, px.
const FOOTER_PX: f64 = 60.0;

/// The picture of a map.
#[derive(Clone, Debug)]
pub struct Picture {
    pub width: u32,
    pub height: u32,
    /// Pixels per metre.
    pub scale: f64,
    /// G's (x, y) of pixel (0, 0)'s top-left corner.
    top_left: Vector2<f64>,
    /// Row-major RGB of the map layer; `None` where no map point falls (background).
    pub map_rgb: Vec<Option<[u8; 3]>>,
    /// Heights the colours span (2nd and 98th percentile of the pixels' highest points), m in G.
    pub height_range: (f64, f64),
    /// The trajectory in pixels.
    pub trajectory: Vec<(f64, f64)>,
    /// Targets: pixel, id, surveyed (else estimated).
    pub targets: Vec<((f64, f64), u32, bool)>,
    /// Scale bar: left end (px), length (px), what it stands for (m).
    pub scale_bar: ((f64, f64), f64, f64),
    /// North arrow: tip (px) and length (px).
    pub north_arrow: ((f64, f64), f64),
}

/// A round length (1, 2 or 5 × 10ⁿ m) close to `target` m.
fn round_length(target: f64) -> f64 {
    let p = 10f64.powf(target.max(1e-3).log10().floor());
    [5.0, 2.0, 1.0]
        .into_iter()
        .map(|m| m * p)
        .find(|&l| l <= target)
        .unwrap_or(p)
}

/// The colour of a height in [0, 1] (viridis: perceptually uniform, legible to the colour-blind).
pub fn height_colour(u: f64) -> [u8; 3] {
    let c = colorous::VIRIDIS.eval_continuous(u.clamp(0.0, 1.0));
    [c.r, c.g, c.b]
}

impl Picture {
    /// Lays out `map` with the trajectory and the targets on a picture whose longest side is
    /// `longest_px`.
    pub fn new(
        map: &GlobalMap,
        trajectory: &[Isometry3<f64>],
        targets: &[MapTarget],
        longest_px: u32,
    ) -> Self {
        // The drawn extent: map, trajectory and targets.
        let (mut lo, mut hi) = (
            Vector2::repeat(f64::INFINITY),
            Vector2::repeat(f64::NEG_INFINITY),
        );
        let mut grow = |x: f64, y: f64| {
            lo = lo.inf(&Vector2::new(x, y));
            hi = hi.sup(&Vector2::new(x, y));
        };
        for q in map.points() {
            grow(f64::from(q.p[0]), f64::from(q.p[1]));
        }
        for p in trajectory {
            grow(p.translation.x, p.translation.y);
        }
        for t in targets {
            grow(t.p_g[0], t.p_g[1]);
        }
        if lo.x > hi.x {
            // Nothing to draw: a 10 m square at the origin.
            lo = Vector2::repeat(-5.0);
            hi = Vector2::repeat(5.0);
        }
        let span = (hi - lo).sup(&Vector2::repeat(1.0));
        let inner = f64::from(longest_px) - 2.0 * MARGIN_PX;
        let scale = (inner / span.x.max(span.y)).max(1e-6);
        let width = (span.x * scale + 2.0 * MARGIN_PX).ceil() as u32;
        let height = (span.y * scale + 2.0 * MARGIN_PX + FOOTER_PX).ceil() as u32;
        let top_left = Vector2::new(lo.x - MARGIN_PX / scale, hi.y + MARGIN_PX / scale);
        let mut pic = Self {
            width,
            height,
            scale,
            top_left,
            map_rgb: Vec::new(),
            height_range: (0.0, 0.0),
            trajectory: Vec::new(),
            targets: Vec::new(),
            scale_bar: ((0.0, 0.0), 0.0, 0.0),
            north_arrow: ((0.0, 0.0), 0.0),
        };
        pic.trajectory = trajectory
            .iter()
            .map(|p| pic.to_px(p.translation.x, p.translation.y))
            .collect();
        pic.targets = targets
            .iter()
            .map(|t| {
                (
                    pic.to_px(t.p_g[0], t.p_g[1]),
                    t.id,
                    t.source == super::TargetSource::Surveyed,
                )
            })
            .collect();
        pic.rasterise(map);
        // In the footer band, clear of the map: the scale bar (about a fifth of the width)
        // bottom left, the north arrow in the middle (the legend goes bottom right).
        let bar_m = round_length(f64::from(width) / 5.0 / scale);
        pic.scale_bar = (
            (MARGIN_PX, f64::from(height) - FOOTER_PX / 2.0),
            bar_m * scale,
            bar_m,
        );
        pic.north_arrow = (
            (f64::from(width) / 2.0, f64::from(height) - FOOTER_PX - 8.0),
            36.0,
        );
        pic
    }

    /// Pixel (column, row) of G's (x, y).
    pub fn to_px(&self, x: f64, y: f64) -> (f64, f64) {
        (
            (x - self.top_left.x) * self.scale,
            (self.top_left.y - y) * self.scale,
        )
    }

    /// Each pixel shows the highest map point above it, coloured by its height.
    fn rasterise(&mut self, map: &GlobalMap) {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut top = vec![f32::NEG_INFINITY; w * h];
        // A point covers its voxel's footprint (at least a pixel), so that a surface reads as a
        // surface when a voxel is wider than a pixel.
        let side = (map.voxel_m() * self.scale).round().max(1.0) as usize;
        for q in map.points() {
            let (c, r) = self.to_px(f64::from(q.p[0]), f64::from(q.p[1]));
            let (c0, r0) = (c - side as f64 / 2.0, r - side as f64 / 2.0);
            for dr in 0..side {
                for dc in 0..side {
                    let (x, y) = (c0 + dc as f64, r0 + dr as f64);
                    if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
                        continue;
                    }
                    let i = y as usize * w + x as usize;
                    top[i] = top[i].max(q.p[2]);
                }
            }
        }
        let mut heights: Vec<f32> = top.iter().copied().filter(|z| z.is_finite()).collect();
        heights.sort_unstable_by(f32::total_cmp);
        let pick = |q: f64| {
            heights
                .get(((heights.len().max(1) - 1) as f64 * q).round() as usize)
                .map_or(0.0, |&z| f64::from(z))
        };
        let (z0, z1) = (pick(0.02), pick(0.98));
        self.height_range = (z0, z1);
        let span = (z1 - z0).max(1e-3);
        self.map_rgb = top
            .iter()
            .map(|&z| {
                z.is_finite()
                    .then(|| height_colour((f64::from(z) - z0) / span))
            })
            .collect();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_lengths_are_1_2_5() {
        assert_eq!(round_length(130.0), 100.0);
        assert_eq!(round_length(260.0), 200.0);
        assert_eq!(round_length(7.0), 5.0);
        assert_eq!(round_length(0.9), 0.5);
    }
}
