//! `trajectory.geojson` and `targets.geojson` through the geojson crate: RFC 7946 feature
//! collections in WGS-84, positions `[longitude°, latitude°, ellipsoidal height m]` (lon first,
//! as § 3.1.1 requires), 1e-8° (~1 mm) of precision.
//! - trajectory: one LineString (the run's trajectory, a vertex every 0.25 m of travel and the
//!   last), properties `kind = "trajectory"`, `length_m`, `start_time_s`, `end_time_s`; then one
//!   Point per keyframe, `kind = "keyframe"`, `id`, `time_s`;
//! - targets: one Point per target, `id`, `source` (`surveyed` or `estimated`).

use super::MapScene;
use crate::earth::EnuFrame;
use anyhow::{Context, Result};
use geojson::{Feature, FeatureCollection, Geometry, GeometryValue, JsonObject, Position};
use nalgebra::Vector3;
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Trajectory vertices at least this far apart, m.
const VERTEX_SPACING_M: f64 = 0.25;

fn position(enu: &EnuFrame, p: &Vector3<f64>) -> Position {
    let g = enu.to_geodetic(p);
    let r = |v: f64, d: f64| (v * d).round() / d;
    Position::from(vec![r(g.lon_deg(), 1e8), r(g.lat_deg(), 1e8), r(g.h, 1e3)])
}

fn feature(value: GeometryValue, props: serde_json::Value) -> Feature {
    let properties: Option<JsonObject> = props.as_object().cloned();
    Feature {
        bbox: None,
        geometry: Some(Geometry::new(value)),
        id: None,
        properties,
        foreign_members: None,
    }
}

fn write_collection(path: &Path, features: Vec<Feature>) -> Result<PathBuf> {
    let fc = FeatureCollection {
        bbox: None,
        features,
        foreign_members: None,
    };
    let mut out = super::create(path)?;
    serde_json::to_writer(&mut out, &fc)
        .with_context(|| format!("cannot write {}", path.display()))?;
    out.write_all(b"\n")
        .and_then(|()| out.flush())
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path.to_path_buf())
}

pub fn write(dir: &Path, scene: &MapScene) -> Result<Vec<PathBuf>> {
    let enu = scene.enu;
    let mut line = Vec::new();
    let mut last: Option<Vector3<f64>> = None;
    let mut length = 0.0;
    for (k, (_, pose)) in scene.trajectory.iter().enumerate() {
        let p = pose.translation.vector;
        if let Some(prev) = &last {
            length += (p - prev).norm();
        }
        last = Some(p);
        let keep = line.is_empty()
            || k + 1 == scene.trajectory.len()
            || length - line.last().map_or(0.0, |l: &(f64, Vector3<f64>)| l.0) >= VERTEX_SPACING_M;
        if keep {
            line.push((length, p));
        }
    }
    let mut features = Vec::new();
    if line.len() >= 2 {
        let (t0, t1) = (
            scene.trajectory[0].0,
            scene.trajectory[scene.trajectory.len() - 1].0,
        );
        features.push(feature(
            GeometryValue::LineString {
                coordinates: line.iter().map(|(_, p)| position(enu, p)).collect(),
            },
            json!({"kind": "trajectory", "length_m": (length * 1e3).round() / 1e3,
                   "start_time_s": t0 as f64 * 1e-9, "end_time_s": t1 as f64 * 1e-9}),
        ));
    }
    for (id, (cloud, pose)) in scene
        .map
        .keyframes()
        .iter()
        .zip(scene.map.poses())
        .enumerate()
    {
        features.push(feature(
            GeometryValue::Point {
                coordinates: position(enu, &pose.translation.vector),
            },
            json!({"kind": "keyframe", "id": id, "time_s": cloud.t as f64 * 1e-9}),
        ));
    }
    let trajectory = write_collection(&dir.join("trajectory.geojson"), features)?;
    let targets = scene
        .targets
        .iter()
        .map(|t| {
            feature(
                GeometryValue::Point {
                    coordinates: position(enu, &Vector3::from(t.p_g)),
                },
                json!({"kind": "target", "id": t.id, "source": t.source}),
            )
        })
        .collect();
    let targets = write_collection(&dir.join("targets.geojson"), targets)?;
    Ok(vec![trajectory, targets])
}
