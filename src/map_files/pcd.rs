//! `map.pcd` through pcd-rs: PCD 0.7, DATA binary (PCL, Open3D, CloudCompare read it). Fields
//! `x y z` (F 4, in G, m), `intensity` (F 4), `keyframe` (U 4), `time` (F 8, s since the
//! epoch); VIEWPOINT the identity; WIDTH = points, HEIGHT 1 (unorganised).

use crate::map::GlobalMap;
use anyhow::{Context, Result};
use pcd_rs::{DataKind, PcdSerialize, WriterInit};
use std::path::{Path, PathBuf};

#[derive(PcdSerialize)]
struct PcdPoint {
    x: f32,
    y: f32,
    z: f32,
    intensity: f32,
    keyframe: u32,
    time: f64,
}

pub fn write(path: &Path, map: &GlobalMap) -> Result<PathBuf> {
    let ctx = || format!("cannot write {}", path.display());
    let mut w = WriterInit {
        width: map.points().len() as u64,
        height: 1,
        viewpoint: Default::default(),
        data_kind: DataKind::Binary,
        schema: None,
        version: None,
    }
    .build_from_writer::<PcdPoint, _>(super::create(path)?)
    .with_context(ctx)?;
    for q in map.points() {
        w.push(&PcdPoint {
            x: q.p[0],
            y: q.p[1],
            z: q.p[2],
            intensity: q.intensity,
            keyframe: q.keyframe,
            time: map.time_of(q) as f64 * 1e-9,
        })
        .with_context(ctx)?;
    }
    w.finish().with_context(ctx)?;
    Ok(path.to_path_buf())
}
