//! `[map]`: the global map's resolution and the files a run writes (docs/formats.md).

use serde::{Deserialize, Serialize};

/// A file the map can be written as.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MapFormat {
    /// `map.pcd`: binary PCD (PCL, Open3D, CloudCompare).
    Pcd,
    /// `map.ply`: binary little-endian PLY.
    Ply,
    /// `map.las`: LAS 1.4, point format 6, with its CRS as WKT.
    Las,
    /// `map.laz`: the same, LAZ-compressed.
    Laz,
    /// `trajectory.geojson` (trajectory and keyframes) and `targets.geojson`, WGS-84.
    Geojson,
    /// `map.png`: the top-down picture.
    Png,
    /// `map.svg`: the same picture as SVG.
    Svg,
}

impl MapFormat {
    pub const ALL: [MapFormat; 7] = [
        MapFormat::Pcd,
        MapFormat::Ply,
        MapFormat::Las,
        MapFormat::Laz,
        MapFormat::Geojson,
        MapFormat::Png,
        MapFormat::Svg,
    ];

    pub fn name(self) -> &'static str {
        match self {
            MapFormat::Pcd => "pcd",
            MapFormat::Ply => "ply",
            MapFormat::Las => "las",
            MapFormat::Laz => "laz",
            MapFormat::Geojson => "geojson",
            MapFormat::Png => "png",
            MapFormat::Svg => "svg",
        }
    }

    pub fn parse(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown map format `{s}` (known: {})",
                    Self::ALL.map(MapFormat::name).join(", ")
                )
            })
    }
}

/// `[map]` of the config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapConfig {
    /// Voxel edge of the global map, m: one point per voxel.
    pub voxel_m: f64,
    /// The files `minenav replay` writes; empty: no map at all (and its keyframes are not kept).
    pub formats: Vec<MapFormat>,
    /// Longest side of the picture (PNG, SVG), pixels.
    pub picture_px: u32,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            // 10 cm: above the OS1's ±3 cm range precision (datasheet), which a finer grid
            // would only repeat, and fine enough to keep pipes and cables on a 5 m roadway.
            voxel_m: 0.1,
            formats: vec![
                MapFormat::Pcd,
                MapFormat::Las,
                MapFormat::Ply,
                MapFormat::Geojson,
                MapFormat::Png,
                MapFormat::Svg,
            ],
            picture_px: 2000,
        }
    }
}
