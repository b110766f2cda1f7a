//! The map's files (docs/formats.md): the run's map inputs, kept so that `minenav map export`
//! and `map info` rebuild the map without the log (`keyframes.ply`, `map.json`, with the
//! replay's `keyframes.tum` and `trajectory.tum`), and the files people open: `map.pcd`,
//! `map.ply`, `map.las`/`map.laz`, `trajectory.geojson`, `targets.geojson`, `map.png`,
//! `map.svg`. The map itself is built by `crate::map` (no I/O).

mod geojson;
mod las;
mod pcd;
mod picture;
mod ply;
mod store;

pub use store::{MAP_JSON, MapInputs, RunMap};

use crate::earth::{EnuFrame, Geodetic};
use crate::map::picture::Picture;
use crate::map::{GlobalMap, KeyframeCloud, MapConfig, MapFormat, MapSummary, MapTarget};
use crate::sensors::TimeNs;
use anyhow::{Context, Result};
use nalgebra::Isometry3;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The frame the point files' coordinates are in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Frame {
    /// G: ENU at the config's origin, m (LAS: its CRS is that topocentric frame, WKT2).
    Enu,
    /// LAS: longitude, latitude (°, WGS-84) and ellipsoidal height (m), EPSG:4979. PCD and
    /// PLY have no CRS and stay in G.
    Wgs84,
}

/// What was written, and how long the map took.
#[derive(Debug, Default)]
pub struct Written {
    pub files: Vec<PathBuf>,
    pub summary: Option<MapSummary>,
    /// Seconds to merge the map (the part a loop closure redoes).
    pub build_s: f64,
    /// Seconds to write the files.
    pub write_s: f64,
    /// Heap the map held, MB.
    pub map_mb: f64,
}

/// Everything a map's files are made from.
pub struct MapScene<'a> {
    pub map: &'a GlobalMap,
    /// The run's trajectory (T_G_I), time-ordered.
    pub trajectory: &'a [(TimeNs, Isometry3<f64>)],
    pub targets: &'a [MapTarget],
    pub enu: &'a EnuFrame,
}

/// The replay's map: keeps the inputs in `out` (so the map can be rebuilt and exported later),
/// builds the map from `keyframes` under `poses` (one per keyframe: the run's best), and writes
/// the files `cfg.formats` names. The trajectory is `out/trajectory.tum` (the published one).
pub fn write_run(
    out: &Path,
    keyframes: Vec<KeyframeCloud>,
    poses: &[Isometry3<f64>],
    targets: &[MapTarget],
    origin: &Geodetic,
    cfg: &MapConfig,
) -> Result<Written> {
    if cfg.formats.is_empty() {
        return Ok(Written::default());
    }
    let inputs = MapInputs {
        origin: *origin,
        voxel_m: cfg.voxel_m,
        targets: targets.to_vec(),
        keyframe_times: keyframes.iter().map(|k| k.t).collect(),
    };
    anyhow::ensure!(
        poses.len() == keyframes.len(),
        "{} poses for {} keyframes: the map needs one pose per keyframe",
        poses.len(),
        keyframes.len()
    );
    store::write_keyframes(out, &keyframes)?;
    store::write_keyframe_poses(out, &keyframes, poses)?;
    inputs.write(out)?;
    let trajectory = store::read_trajectory(&out.join("trajectory.tum"))?;
    let started = Instant::now();
    let map = GlobalMap::build(keyframes, poses, cfg.voxel_m).context("cannot build the map")?;
    let build_s = started.elapsed().as_secs_f64();
    let enu = EnuFrame::new(*origin);
    let scene = MapScene {
        map: &map,
        trajectory: &trajectory,
        targets,
        enu: &enu,
    };
    let mut written = write_files(out, &scene, &cfg.formats, Frame::Enu, cfg.picture_px)?;
    written.build_s = build_s;
    written.map_mb = map.heap_bytes() as f64 / 1e6;
    Ok(written)
}

/// Writes the files of `formats` for `scene` into `dir`.
pub fn write_files(
    dir: &Path,
    scene: &MapScene,
    formats: &[MapFormat],
    frame: Frame,
    picture_px: u32,
) -> Result<Written> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let started = Instant::now();
    let mut files = Vec::new();
    let mut picture = None;
    for &f in formats {
        match f {
            MapFormat::Pcd => files.push(pcd::write(&dir.join("map.pcd"), scene.map)?),
            MapFormat::Ply => files.push(ply::write_map(&dir.join("map.ply"), scene.map)?),
            MapFormat::Las => files.push(las::write(&dir.join("map.las"), scene, frame)?),
            MapFormat::Laz => files.push(las::write(&dir.join("map.laz"), scene, frame)?),
            MapFormat::Geojson => files.extend(geojson::write(dir, scene)?),
            MapFormat::Png | MapFormat::Svg => {
                let pic = picture.get_or_insert_with(|| {
                    let poses: Vec<Isometry3<f64>> =
                        scene.trajectory.iter().map(|(_, p)| *p).collect();
                    Picture::new(scene.map, &poses, scene.targets, picture_px)
                });
                let path = if f == MapFormat::Png {
                    picture::write_png(&dir.join("map.png"), pic)?
                } else {
                    picture::write_svg(&dir.join("map.svg"), pic)?
                };
                files.push(path);
            }
        }
    }
    Ok(Written {
        files,
        summary: Some(MapSummary::new(scene.map, scene.trajectory, scene.targets)),
        write_s: started.elapsed().as_secs_f64(),
        ..Written::default()
    })
}

/// The config's surveyed targets (`[[target]]`), in G.
pub fn surveyed_targets(cfg: &crate::config::Config) -> Vec<MapTarget> {
    let enu = EnuFrame::new(cfg.origin_geodetic());
    cfg.targets
        .iter()
        .map(|t| MapTarget {
            id: t.id,
            p_g: enu
                .to_enu(&Geodetic::from_degrees(
                    t.latitude_deg,
                    t.longitude_deg,
                    t.height_m,
                ))
                .into(),
            source: crate::map::TargetSource::Surveyed,
        })
        .collect()
}

/// Creates `path` for writing, buffered, with an error naming it.
fn create(path: &Path) -> Result<std::io::BufWriter<std::fs::File>> {
    let f =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    Ok(std::io::BufWriter::with_capacity(1 << 20, f))
}
