//! Range image → XYZ in the Ouster *sensor* frame, with the SDK's formula (`make_xyz_lut`,
//! `cartesian` in ouster-sdk `xyzlut.cpp`), precomputed per pixel so that projecting a frame is
//! one multiply-add per coordinate.
//!
//! For pixel (row u, staggered column v) of a w-column sensor, with beam_to_lidar translation
//! (n_x, n_z) and n = |(n_x, n_z)| (n = n_x when n_z = 0):
//! ```text
//! θ_e = 2π − 2π·v/w            (encoder angle)      θ_a = −azimuth[u]   φ = altitude[u]
//! d   = (cos(θ_e+θ_a)·cos φ, sin(θ_e+θ_a)·cos φ, sin φ)
//! o   = (cos θ_e·n_x − d_x·n, sin θ_e·n_x − d_y·n, −d_z·n + n_z)
//! p_lidar  = r·d + o       (mm; r = 0 means no return and gives the point (0,0,0))
//! p_sensor = R·p_lidar + t (lidar_to_sensor_transform), then × 0.001 → metres
//! ```
//! Computed in f64, stored in f32 metres: at 500 m the f32 rounding is below 0.05 mm.

use super::metadata::SensorInfo;
use std::f64::consts::PI;

/// Per-pixel unit direction (scaled to metres per mm of range) and offset (m), stored
/// column-major (`col * h + row`) because packets deliver whole columns.
#[derive(Clone, Debug)]
pub struct XyzLut {
    pub w: usize,
    pub h: usize,
    /// Structure of arrays (dx, dy, dz, ox, oy, oz): contiguous lanes for the multiply-add.
    d: [Vec<f32>; 3],
    o: [Vec<f32>; 3],
}

const RANGE_UNIT_M: f64 = 0.001;

impl XyzLut {
    pub fn new(info: &SensorInfo) -> Self {
        let (w, h) = (info.columns_per_frame, info.pixels_per_column);
        let b = &info.beam_to_lidar_transform;
        let (n_x, n_z) = (b[3], b[11]);
        let n = if n_z != 0.0 { n_x.hypot(n_z) } else { n_x };
        let t = &info.lidar_to_sensor_transform;
        let rot = |p: [f64; 3]| {
            [
                t[0] * p[0] + t[1] * p[1] + t[2] * p[2],
                t[4] * p[0] + t[5] * p[1] + t[6] * p[2],
                t[8] * p[0] + t[9] * p[1] + t[10] * p[2],
            ]
        };
        let mut dd: [Vec<f32>; 3] = std::array::from_fn(|_| Vec::with_capacity(w * h));
        let mut oo: [Vec<f32>; 3] = std::array::from_fn(|_| Vec::with_capacity(w * h));
        for v in 0..w {
            let enc = 2.0 * PI - (v as f64) * (2.0 * PI / w as f64);
            for u in 0..h {
                let az = -info.beam_azimuth_deg[u] * PI / 180.0;
                let alt = info.beam_altitude_deg[u] * PI / 180.0;
                let d = [
                    (enc + az).cos() * alt.cos(),
                    (enc + az).sin() * alt.cos(),
                    alt.sin(),
                ];
                let o = [
                    enc.cos() * n_x - d[0] * n,
                    enc.sin() * n_x - d[1] * n,
                    -d[2] * n + n_z,
                ];
                let (dv, o) = (rot(d), rot(o));
                let o = [o[0] + t[3], o[1] + t[7], o[2] + t[11]];
                for k in 0..3 {
                    dd[k].push((dv[k] * RANGE_UNIT_M) as f32);
                    oo[k].push((o[k] * RANGE_UNIT_M) as f32);
                }
            }
        }
        Self { w, h, d: dd, o: oo }
    }

    /// XYZ (m) of one column's ranges (mm) into `out` (`h` long); zero range → origin.
    /// `col` must be `< w` (callers have checked the measurement id).
    #[inline]
    pub fn project_column(&self, col: usize, range_mm: &[u32], out: &mut [[f32; 3]]) {
        let h = self.h;
        let s = col * h..(col + 1) * h;
        let (dx, dy, dz) = (
            &self.d[0][s.clone()],
            &self.d[1][s.clone()],
            &self.d[2][s.clone()],
        );
        let (ox, oy, oz) = (&self.o[0][s.clone()], &self.o[1][s.clone()], &self.o[2][s]);
        let n = h.min(range_mm.len()).min(out.len());
        for i in 0..n {
            let r = range_mm[i];
            let rf = r as f32;
            // Branch-free select keeps the loop vectorisable.
            let keep = if r == 0 { 0.0 } else { 1.0 };
            out[i] = [
                (dx[i] * rf + ox[i]) * keep,
                (dy[i] * rf + oy[i]) * keep,
                (dz[i] * rf + oz[i]) * keep,
            ];
        }
    }

    /// Whole column-major range image (`w·h`) → XYZ.
    pub fn project(&self, range_mm: &[u32], out: &mut Vec<[f32; 3]>) {
        out.clear();
        out.resize(self.w * self.h, [0.0; 3]);
        let columns = range_mm
            .chunks_exact(self.h)
            .zip(out.chunks_exact_mut(self.h));
        for (col, (r, p)) in columns.enumerate() {
            self.project_column(col, r, p);
        }
    }
}
