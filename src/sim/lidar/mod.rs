//! Simulated LiDARs: Ouster OS1 (spinning) and a Livox HAP-like solid-state sensor.
//!
//! Every ray is cast from the sensor's pose at its own firing time (per column for the OS1,
//! per point for the HAP), so a moving vehicle's scans carry the real motion distortion; each
//! point is expressed in L at its firing time, with `t_offset_ns` after the scan's stamp.
//!
//! Ray patterns:
//! - OS1-128/64/32: beams uniformly spaced from +22.5° (ring 0, the top beam, as Ouster numbers
//!   them) to −22.5°. Column j of C fires at j·T/C after the scan start, at azimuth
//!   π + 2π·j/C about z_L: the sweep starts behind the sensor (−x_L, Ouster's connector side)
//!   and turns counter-clockwise seen from above. Ouster's per-beam azimuth offsets and the
//!   beam-to-origin offset are not modelled.
//! - HAP: 452 000 points/s in 6 interleaved lines (point k on line k mod 6). Each line traces
//!   triangle waves in azimuth (±60°) and elevation (±12.5°) around +x_L with frequencies
//!   incommensurate with each other and with the frame rate, driven by absolute time: the
//!   pattern never repeats, and coverage fills in as frames accumulate (non-repetitive
//!   scanning, like Livox's, though not Livox's exact pattern).
//!
//! Intensity model (documented for the target detector):
//!   intensity = 100 · ρ · g · min(1, (10 m / r)²)
//! with ρ the surface reflectivity (spec), r the range, and g = |cos incidence| for diffuse
//! surfaces (rock, clutter, ground) and g = 1 for retro-reflective ones (targets, decoys). The
//! receiver saturates inside 10 m and falls off as 1/r² beyond. With the defaults, rock gives
//! ≤ 20 and a target ≈ 90 within 10 m: targets are clearly brighter than rock at the ranges
//! where they are resolved.
//!
//! Range noise: Gaussian, σ = `range_noise_m`, along the ray. Returns outside
//! [min_range_m, max_range_m] are dropped, as are rays the vehicle's own body box blocks and a
//! random `dropout_probability` fraction.
//!
//! Determinism: the noise of OS1 column j (HAP chunk j of 64 points) comes from a ChaCha8
//! stream seeded with the scan's seed and stream id j, so the result does not depend on how
//! rayon splits the work.

pub mod spec;

use nalgebra::{Isometry3, Point3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

use crate::sensors::{LidarPoint, LidarScan, TimeNs};
use crate::sim::reality::{DUST_REFLECTIVITY, LidarReality, MoverBox, MoverSpec};
use crate::sim::world::bvh::PACKET;
use crate::sim::world::{Hit, HitObject, World};
use spec::{BodyBoxSpec, HAP_POINTS_PER_SECOND, LidarSpec};

/// Half the vertical field of view of the OS1 models, degrees.
pub const OS1_HALF_VFOV_DEG: f64 = 22.5;
/// HAP field of view, degrees (horizontal, vertical).
pub const HAP_FOV_DEG: (f64, f64) = (120.0, 25.0);
/// HAP laser lines.
const HAP_LINES: usize = 6;
/// HAP points per work chunk (one RNG stream each).
const HAP_CHUNK: usize = 64;
/// Range inside which the receiver saturates (intensity model).
const INTENSITY_REF_RANGE_M: f64 = 10.0;
/// Mixed-pixel draws use a stream seeded off the column's (see `os1_column`).
const MIXED_PIXEL_SALT: u64 = 0x4d49_5845_445f_5058;
/// Marks a ray without a return in the scan buffer.
const NO_RETURN: u16 = u16::MAX;

/// Per-scan choices that faults toggle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScanOptions {
    /// Whether the decoy spheres are present in this scan.
    pub decoys: bool,
}

impl Default for ScanOptions {
    fn default() -> Self {
        ScanOptions { decoys: true }
    }
}

/// The intensity a return gets (see the module doc).
#[inline]
pub fn intensity(hit: &Hit) -> f32 {
    let g = if hit.retro { 1.0 } else { hit.cos_incidence };
    let falloff = (INTENSITY_REF_RANGE_M / hit.range.max(1e-3))
        .powi(2)
        .min(1.0);
    (100.0 * hit.reflectivity * g * falloff) as f32
}

/// A LiDAR ready to scan: its spec with the ray pattern and the body mask precomputed.
pub struct Lidar {
    spec: LidarSpec,
    t_i_l: Isometry3<f64>,
    /// OS1: unit directions in L, column-major (column j, beam b at j·beams + b).
    directions: Vec<Vector3<f32>>,
    /// OS1: rays the vehicle's body blocks (same layout).
    blocked: Vec<bool>,
    beams: usize,
    columns: usize,
    period_ns: i64,
    /// `[reality]`: this LiDAR's dust and mixed pixels, and the movers (empty: none).
    reality: Option<LidarReality>,
    movers: Vec<MoverSpec>,
    /// Time of t = 0 (the movers' clock), ns.
    scenario_start_ns: TimeNs,
}

/// Most beams of a column (the OS1-128).
const MAX_BEAMS: usize = 128;

impl Lidar {
    /// Validates the spec (`path` names it in errors, e.g. `sensors.lidars[0]`).
    pub fn new(spec: &LidarSpec, path: &str) -> anyhow::Result<Lidar> {
        spec.validate(path)?;
        let t_i_l = spec.t_i_l();
        let (beams, columns) = spec.points_per_column_and_columns();
        let (beams, columns) = (beams as usize, columns as usize);
        let mut directions = Vec::new();
        let mut blocked = Vec::new();
        if spec.model.is_spinning() {
            directions.reserve(beams * columns);
            for j in 0..columns {
                let az = std::f64::consts::PI + std::f64::consts::TAU * j as f64 / columns as f64;
                for b in 0..beams {
                    let el = (OS1_HALF_VFOV_DEG
                        - 2.0 * OS1_HALF_VFOV_DEG * b as f64 / (beams - 1) as f64)
                        .to_radians();
                    let d = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
                    blocked.push(body_blocks(
                        spec.body_box.as_ref(),
                        &t_i_l,
                        &d,
                        spec.max_range_m,
                    ));
                    directions.push(d.cast::<f32>());
                }
            }
        }
        Ok(Lidar {
            spec: spec.clone(),
            t_i_l,
            directions,
            blocked,
            beams,
            columns,
            period_ns: spec.period_ns(),
            reality: None,
            movers: Vec::new(),
            scenario_start_ns: 0,
        })
    }

    /// Adds `[reality]`'s effects on this LiDAR: its own (dust, mixed pixels) and the movers,
    /// whose clock starts at `scenario_start_ns`.
    pub fn with_reality(
        mut self,
        own: Option<&LidarReality>,
        movers: &[MoverSpec],
        scenario_start_ns: TimeNs,
    ) -> Self {
        self.reality = own
            .filter(|r| r.dust_fraction > 0.0 || r.mixed_pixel_probability > 0.0)
            .cloned();
        self.movers = movers.to_vec();
        self.scenario_start_ns = scenario_start_ns;
        self
    }

    /// The movers' boxes at `t` (ns).
    fn movers_at(&self, t: TimeNs, out: &mut Vec<MoverBox>) {
        out.clear();
        let rel = (t - self.scenario_start_ns) as f64 * 1e-9;
        out.extend(self.movers.iter().map(|m| m.at(rel)));
    }

    pub fn spec(&self) -> &LidarSpec {
        &self.spec
    }

    /// Scan period, ns.
    pub fn period_ns(&self) -> i64 {
        self.period_ns
    }

    /// Rays cast per scan (before drops).
    pub fn rays_per_scan(&self) -> usize {
        if self.spec.model.is_spinning() {
            self.beams * self.columns
        } else {
            self.columns
        }
    }

    /// One scan starting at `t_start_ns`. `pose_at(t)` is the true T_G_I at time t (ns);
    /// `rng_seed` must differ per scan and sensor (e.g. from the scenario seed, sensor index
    /// and scan index).
    pub fn scan(
        &self,
        world: &World,
        t_start_ns: TimeNs,
        pose_at: &(dyn Fn(TimeNs) -> Isometry3<f64> + Sync),
        rng_seed: u64,
        options: ScanOptions,
    ) -> LidarScan {
        let n = self.rays_per_scan();
        let mut buffer = vec![
            LidarPoint {
                ring: NO_RETURN,
                ..LidarPoint::default()
            };
            n
        ];
        let chunk = if self.spec.model.is_spinning() {
            self.beams
        } else {
            HAP_CHUNK
        };
        buffer
            .par_chunks_mut(chunk)
            .enumerate()
            .for_each(|(j, out)| {
                let mut rng = ChaCha8Rng::seed_from_u64(rng_seed);
                rng.set_stream(j as u64);
                if self.spec.model.is_spinning() {
                    self.os1_column(world, t_start_ns, pose_at, j, out, &mut rng, options);
                } else {
                    self.hap_chunk(
                        world,
                        t_start_ns,
                        pose_at,
                        j * HAP_CHUNK,
                        out,
                        &mut rng,
                        options,
                    );
                }
            });
        buffer.retain(|p| p.ring != NO_RETURN);
        // The stamp is the first point's time (docs/formats.md); offsets are relative to it.
        let first = buffer.iter().map(|p| p.t_offset_ns).min().unwrap_or(0);
        for p in &mut buffer {
            p.t_offset_ns -= first;
        }
        LidarScan {
            t: t_start_ns + first as i64,
            sensor: self.spec.name.clone(),
            points: buffer,
        }
    }

    /// Noise, range gate and dropout for one ray cast to `hit`; writes the point if it
    /// survives. Draws the same randoms for every ray, hit or not, so one ray's outcome does
    /// not shift the next one's noise.
    #[inline]
    fn point(
        &self,
        hit: Option<Hit>,
        d_l: &Vector3<f64>,
        rng: &mut ChaCha8Rng,
        t_offset_ns: u32,
        ring: u16,
        out: &mut LidarPoint,
    ) {
        let noise: f64 = rng.sample(StandardNormal);
        let drop = rng.random::<f64>() < self.spec.dropout_probability;
        let hit = match &self.reality {
            Some(re) if re.dust_fraction > 0.0 => self.dust(hit, re, rng),
            _ => hit,
        };
        let Some(hit) = hit else {
            return;
        };
        let r = hit.range + self.spec.range_noise_m * noise;
        if drop || r < self.spec.min_range_m || r > self.spec.max_range_m {
            return;
        }
        let p = d_l * r;
        *out = LidarPoint {
            x: p.x as f32,
            y: p.y as f32,
            z: p.z as f32,
            intensity: intensity(&hit),
            t_offset_ns,
            ring,
        };
    }

    /// Airborne dust: a `dust_fraction` of the rays return from a particle cloud at a uniform
    /// range in [min_range, dust_max_range] when that is nearer than the surface (two draws per
    /// ray, after the noise and dropout draws).
    fn dust(&self, hit: Option<Hit>, re: &LidarReality, rng: &mut ChaCha8Rng) -> Option<Hit> {
        let (u, v) = (rng.random::<f64>(), rng.random::<f64>());
        let lo = self.spec.min_range_m;
        let range = lo + (re.dust_max_range_m - lo).max(0.0) * v;
        if u < re.dust_fraction && hit.is_none_or(|h| range < h.range) {
            return Some(Hit {
                range,
                reflectivity: DUST_REFLECTIVITY,
                cos_incidence: 1.0,
                retro: false,
                object: HitObject::Dust,
            });
        }
        hit
    }

    /// Mixed pixels along one OS1 column: where a beam's neighbour (the next beam) lies more
    /// than `mixed_pixel_edge_m` off in range, the footprint straddles the edge and with
    /// `mixed_pixel_probability` the return lands uniformly between the two ranges. Its own
    /// stream (`rng`) so the column's noise draws are untouched.
    fn mixed_pixels(&self, hits: &mut [Option<Hit>], rng: &mut ChaCha8Rng) {
        let Some(re) = self
            .reality
            .as_ref()
            .filter(|r| r.mixed_pixel_probability > 0.0)
        else {
            return;
        };
        for b in 0..hits.len().saturating_sub(1) {
            let (Some(a), Some(c)) = (hits[b], hits[b + 1]) else {
                continue;
            };
            let (u, w) = (rng.random::<f64>(), rng.random::<f64>());
            if (a.range - c.range).abs() > re.mixed_pixel_edge_m
                && u < re.mixed_pixel_probability
                && let Some(h) = hits[b].as_mut()
            {
                h.range = a.range + (c.range - a.range) * w;
            }
        }
    }

    /// The nearer of `hit` and the movers' boxes along the ray.
    fn with_movers(
        boxes: &[MoverBox],
        origin: &Vector3<f64>,
        dir: &Vector3<f64>,
        max_range: f64,
        hit: Option<Hit>,
    ) -> Option<Hit> {
        let mut best = hit;
        for (k, b) in boxes.iter().enumerate() {
            let limit = best.map_or(max_range, |h| h.range);
            if let Some((range, cos)) = b.intersect(origin, dir, limit) {
                best = Some(Hit {
                    range,
                    reflectivity: b.reflectivity,
                    cos_incidence: cos,
                    retro: false,
                    object: HitObject::Mover(k),
                });
            }
        }
        best
    }

    #[allow(clippy::too_many_arguments)]
    fn os1_column(
        &self,
        world: &World,
        t_start_ns: TimeNs,
        pose_at: &(dyn Fn(TimeNs) -> Isometry3<f64> + Sync),
        j: usize,
        out: &mut [LidarPoint],
        rng: &mut ChaCha8Rng,
        options: ScanOptions,
    ) {
        let t_off = (self.period_ns as i128 * j as i128 / self.columns as i128) as i64;
        let t_g_l = pose_at(t_start_ns + t_off) * self.t_i_l;
        let origin = t_g_l.translation.vector;
        let base = j * self.beams;
        let mut boxes = Vec::new();
        if !self.movers.is_empty() {
            self.movers_at(t_start_ns + t_off, &mut boxes);
        }
        // The column's beams fire together from one origin: cast them as fans of PACKET.
        let n_all = out.len().min(MAX_BEAMS);
        let mut dirs_l = [Vector3::zeros(); MAX_BEAMS];
        let mut hits = [None; MAX_BEAMS];
        let mut dirs = [Vector3::zeros(); PACKET];
        for k in 0..n_all.div_ceil(PACKET) {
            let first = k * PACKET;
            let n = PACKET.min(n_all - first);
            for i in 0..n {
                dirs_l[first + i] = self.directions[base + first + i].cast::<f64>();
                dirs[i] = t_g_l.rotation * dirs_l[first + i];
            }
            world.cast_fan(
                &origin,
                &dirs[..n],
                &self.blocked[base + first..base + first + n],
                self.spec.max_range_m,
                options.decoys,
                &mut hits[first..first + n],
            );
            if !boxes.is_empty() {
                for i in 0..n {
                    if !self.blocked[base + first + i] {
                        hits[first + i] = Self::with_movers(
                            &boxes,
                            &origin,
                            &dirs[i],
                            self.spec.max_range_m,
                            hits[first + i],
                        );
                    }
                }
            }
        }
        if self.reality.is_some() {
            let mut mixed = ChaCha8Rng::seed_from_u64(rng.random::<u64>() ^ MIXED_PIXEL_SALT);
            self.mixed_pixels(&mut hits[..n_all], &mut mixed);
        }
        // (A blocked ray has no hit: `point` still draws its randoms.)
        for (b, slot) in out.iter_mut().enumerate().take(n_all) {
            self.point(hits[b], &dirs_l[b], rng, t_off as u32, b as u16, slot);
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn hap_chunk(
        &self,
        world: &World,
        t_start_ns: TimeNs,
        pose_at: &(dyn Fn(TimeNs) -> Isometry3<f64> + Sync),
        first: usize,
        out: &mut [LidarPoint],
        rng: &mut ChaCha8Rng,
        options: ScanOptions,
    ) {
        for (i, slot) in out.iter_mut().enumerate() {
            let k = first + i;
            let t_off = (k as f64 * 1e9 / HAP_POINTS_PER_SECOND).round() as i64;
            let t = t_start_ns + t_off;
            let line = k % HAP_LINES;
            let d = hap_direction(t, line);
            let t_g_l = pose_at(t) * self.t_i_l;
            let blocked = body_blocks(
                self.spec.body_box.as_ref(),
                &self.t_i_l,
                &d,
                self.spec.max_range_m,
            );
            let hit = if blocked {
                None
            } else {
                let dir = t_g_l.rotation * d;
                let origin = t_g_l.translation.vector;
                let hit = world.cast_with(&origin, &dir, self.spec.max_range_m, options.decoys);
                if self.movers.is_empty() {
                    hit
                } else {
                    let mut boxes = Vec::new();
                    self.movers_at(t, &mut boxes);
                    Self::with_movers(&boxes, &origin, &dir, self.spec.max_range_m, hit)
                }
            };
            self.point(hit, &d, rng, t_off as u32, line as u16, slot);
        }
    }
}

/// Frequencies of the HAP-like pattern, Hz: irrational ratios to each other and to 10 Hz.
const HAP_AZIMUTH_HZ: f64 = 7.389_056;
const HAP_ELEVATION_HZ: f64 = 293.660_3;

/// Triangle wave in [−1, 1] with period 1 (uniform dwell, unlike a sine).
#[inline]
fn triangle(x: f64) -> f64 {
    let f = x - x.floor();
    4.0 * (f - 0.5).abs() - 1.0
}

/// Direction in L of the HAP-like line `line` at absolute time t.
pub fn hap_direction(t: TimeNs, line: usize) -> Vector3<f64> {
    // Seconds within a 10^4 s window keep f64 phase precision at the ns level.
    let tau = t.rem_euclid(10_000_000_000_000) as f64 * 1e-9;
    let phase = line as f64 / HAP_LINES as f64;
    let az = (HAP_FOV_DEG.0 / 2.0).to_radians() * triangle(HAP_AZIMUTH_HZ * tau + phase);
    let el = (HAP_FOV_DEG.1 / 2.0).to_radians() * triangle(HAP_ELEVATION_HZ * tau + phase);
    Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
}

/// True if the ray from L along d_l (in L) enters the body box (given in I) within max_range.
fn body_blocks(
    body: Option<&BodyBoxSpec>,
    t_i_l: &Isometry3<f64>,
    d_l: &Vector3<f64>,
    max_range: f64,
) -> bool {
    let Some(b) = body else {
        return false;
    };
    let o = t_i_l * Point3::origin();
    let d = t_i_l.rotation * d_l;
    let (mut t0, mut t1) = (0.0f64, max_range);
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            if o[k] < b.min_m[k] || o[k] > b.max_m[k] {
                return false;
            }
            continue;
        }
        let (a, c) = ((b.min_m[k] - o[k]) / d[k], (b.max_m[k] - o[k]) / d[k]);
        t0 = t0.max(a.min(c));
        t1 = t1.min(a.max(c));
        if t0 > t1 {
            return false;
        }
    }
    true
}

/// One scan with the spec's model, from scratch (builds the ray pattern each call; keep a
/// [`Lidar`] when scanning repeatedly). Decoys present.
pub fn scan(
    world: &World,
    spec: &LidarSpec,
    t_start_ns: TimeNs,
    pose_at: &(dyn Fn(TimeNs) -> Isometry3<f64> + Sync),
    rng_seed: u64,
) -> anyhow::Result<LidarScan> {
    Ok(Lidar::new(spec, "lidar")?.scan(
        world,
        t_start_ns,
        pose_at,
        rng_seed,
        ScanOptions::default(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hap_pattern_covers_its_field_of_view_and_does_not_repeat() {
        let dt = 1e9 / HAP_POINTS_PER_SECOND;
        let mut max_az: f64 = 0.0;
        let mut max_el: f64 = 0.0;
        let frame = |start: i64| -> Vec<Vector3<f64>> {
            (0..45_200)
                .map(|k| hap_direction(start + (k as f64 * dt) as i64, k % HAP_LINES))
                .collect()
        };
        let a = frame(0);
        let b = frame(100_000_000);
        for d in &a {
            max_az = max_az.max(d.y.atan2(d.x).abs().to_degrees());
            max_el = max_el.max(d.z.asin().abs().to_degrees());
        }
        assert!(max_az > 59.0 && max_az <= 60.0 + 1e-9, "{max_az}");
        assert!(max_el > 12.0 && max_el <= 12.5 + 1e-9, "{max_el}");
        let same = a
            .iter()
            .zip(&b)
            .filter(|(p, q)| (*p - *q).norm() < 1e-3)
            .count();
        assert!(
            same < 100,
            "consecutive frames differ: {same} equal directions"
        );
        // Coverage: a 2°×2° grid over the field of view is mostly visited in one frame.
        let mut cells = std::collections::HashSet::new();
        for d in &a {
            let az = d.y.atan2(d.x).to_degrees();
            let el = d.z.asin().to_degrees();
            cells.insert(((az / 2.0).floor() as i32, (el / 2.0).floor() as i32));
        }
        assert!(
            cells.len() > 60 * 13 * 8 / 10,
            "{} of ~780 cells",
            cells.len()
        );
    }

    #[test]
    fn body_box_blocks_rays_into_it_only() {
        let body = BodyBoxSpec {
            min_m: [-1.0, -0.5, -0.5],
            max_m: [1.0, 0.5, 0.2],
        };
        let t_i_l = Isometry3::translation(0.0, 0.0, 0.5);
        assert!(body_blocks(Some(&body), &t_i_l, &-Vector3::z(), 100.0));
        assert!(!body_blocks(Some(&body), &t_i_l, &Vector3::z(), 100.0));
        assert!(!body_blocks(Some(&body), &t_i_l, &Vector3::x(), 100.0));
        // 45° down towards the front: passes z = 0.2 at x = 0.3 (inside the box).
        assert!(body_blocks(
            Some(&body),
            &t_i_l,
            &Vector3::new(1.0, 0.0, -1.0).normalize(),
            100.0
        ));
        assert!(!body_blocks(None, &t_i_l, &-Vector3::z(), 100.0));
    }
}
