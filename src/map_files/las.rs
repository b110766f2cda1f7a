//! `map.las` / `map.laz` through las-rs (LAZ by its laz-rs backend): LAS 1.4, point data
//! record format 6 (x y z, intensity, GPS time) with 4 extra bytes, `keyframe_id` (u32,
//! described in an Extra Bytes VLR), and the CRS as a WKT VLR (global encoding bit 4), so a GIS
//! (QGIS, PDAL, laspy + pyproj) places the cloud on the Earth:
//! - `Frame::Enu`: x y z in G, mm resolution; the CRS is G itself, the topocentric ENU frame at
//!   the origin (WKT2, EPSG method 9837 "Geographic/topocentric conversions" on WGS-84);
//! - `Frame::Wgs84`: x = longitude, y = latitude (°, 1e-9° resolution), z = ellipsoidal height
//!   (m), EPSG:4979 (WGS 84, geographic 3D).
//!
//! GPS time is adjusted standard GPS time (GPS seconds − 10⁹), as LAS 1.4 asks for format 6.
//! Intensity: the LiDAR's value rounded to u16 (LAS has no float intensity).

use super::{Frame, MapScene};
use crate::earth::Geodetic;
use anyhow::{Context, Result};
use las::point::Format;
use las::{Builder, GpsTimeType, Point, Transform, Vector, Vlr, Writer};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

/// Seconds from the Unix epoch to the GPS epoch (1980-01-06T00:00:00Z).
const GPS_EPOCH_UNIX_S: f64 = 315_964_800.0;
/// GPS − UTC, s: 18 since 2017-01-01 (IERS Bulletin C; no leap second since).
const GPS_MINUS_UTC_S: f64 = 18.0;

/// Adjusted standard GPS time of a Unix time in ns.
pub fn adjusted_gps_time(t_ns: i64) -> f64 {
    t_ns as f64 * 1e-9 - GPS_EPOCH_UNIX_S + GPS_MINUS_UTC_S - 1e9
}

/// G as a WKT2 topocentric CRS at `o`.
pub fn enu_wkt(o: &Geodetic) -> String {
    let deg = r#"ANGLEUNIT["degree",0.0174532925199433]"#;
    format!(
        r#"PROJCRS["minenav G: ENU at {lat:.9} {lon:.9} {h:.3} m",BASEGEOGCRS["WGS 84",DATUM["World Geodetic System 1984",ELLIPSOID["WGS 84",6378137,298.257223563,LENGTHUNIT["metre",1]]],PRIMEM["Greenwich",0,{deg}],ID["EPSG",4979]],CONVERSION["ENU at the origin",METHOD["Geographic/topocentric conversions",ID["EPSG",9837]],PARAMETER["Latitude of topocentric origin",{lat:.12},{deg},ID["EPSG",8834]],PARAMETER["Longitude of topocentric origin",{lon:.12},{deg},ID["EPSG",8835]],PARAMETER["Ellipsoidal height of topocentric origin",{h:.4},LENGTHUNIT["metre",1],ID["EPSG",8836]]],CS[Cartesian,3],AXIS["topocentric East (U)",east,ORDER[1],LENGTHUNIT["metre",1]],AXIS["topocentric North (V)",north,ORDER[2],LENGTHUNIT["metre",1]],AXIS["topocentric height (W)",up,ORDER[3],LENGTHUNIT["metre",1]]]"#,
        lat = o.lat_deg(),
        lon = o.lon_deg(),
        h = o.h,
    )
}

/// EPSG:4979, WGS 84 geographic 3D (latitude, longitude, ellipsoidal height).
const WGS84_3D_WKT: &str = r#"GEOGCRS["WGS 84",DATUM["World Geodetic System 1984",ELLIPSOID["WGS 84",6378137,298.257223563,LENGTHUNIT["metre",1]]],PRIMEM["Greenwich",0,ANGLEUNIT["degree",0.0174532925199433]],CS[ellipsoidal,3],AXIS["geodetic latitude (Lat)",north,ORDER[1],ANGLEUNIT["degree",0.0174532925199433]],AXIS["geodetic longitude (Lon)",east,ORDER[2],ANGLEUNIT["degree",0.0174532925199433]],AXIS["ellipsoidal height (h)",up,ORDER[3],LENGTHUNIT["metre",1]],ID["EPSG",4979]]"#;

/// One Extra Bytes VLR entry (LAS 1.4 R15, Table 24: 192 bytes) for a u32 field.
fn extra_bytes_u32(name: &str, description: &str) -> Vec<u8> {
    let mut e = vec![0u8; 192];
    e[2] = 6; // data_type 6: unsigned long (u32)
    let n = name.as_bytes();
    e[4..4 + n.len().min(32)].copy_from_slice(&n[..n.len().min(32)]);
    let d = description.as_bytes();
    e[160..160 + d.len().min(32)].copy_from_slice(&d[..d.len().min(32)]);
    e
}

pub fn write(path: &Path, scene: &MapScene, frame: Frame) -> Result<PathBuf> {
    let compressed = path.extension().is_some_and(|e| e == "laz");
    let map = scene.map;
    let mut b = Builder::from((1, 4));
    b.point_format = Format::new(6).context("LAS point format 6")?;
    b.point_format.extra_bytes = 4;
    b.point_format.is_compressed = compressed;
    b.gps_time_type = GpsTimeType::Standard;
    b.generating_software = format!("minenav {}", env!("CARGO_PKG_VERSION"));
    b.system_identifier = "minenav global map".into();
    b.vlrs.push(Vlr {
        user_id: "LASF_Spec".into(),
        record_id: 4,
        description: "keyframe id".into(),
        data: extra_bytes_u32("keyframe_id", "index of the keyframe"),
    });
    let e = map.extent();
    let origin = *scene.enu.origin();
    let (wkt, transforms) = match frame {
        Frame::Enu => {
            let off = if e.is_empty() {
                Vector3::zeros()
            } else {
                e.min.map(f64::floor)
            };
            let t = |o: f64| Transform {
                scale: 0.001,
                offset: o,
            };
            (
                enu_wkt(&origin),
                Vector {
                    x: t(off.x),
                    y: t(off.y),
                    z: t(off.z),
                },
            )
        }
        Frame::Wgs84 => {
            // 1e-9° is 0.1 mm; an i32 then spans ±2.1° about the offset (the origin).
            let t = |scale: f64, o: f64| Transform { scale, offset: o };
            (
                WGS84_3D_WKT.to_string(),
                Vector {
                    x: t(1e-9, origin.lon_deg().round()),
                    y: t(1e-9, origin.lat_deg().round()),
                    z: t(0.001, origin.h.round()),
                },
            )
        }
    };
    b.transforms = transforms;
    let mut header = b.into_header().context("LAS header")?;
    header
        .set_wkt_crs(wkt.into_bytes())
        .context("LAS WKT CRS")?;
    let ctx = || format!("cannot write {}", path.display());
    let mut w = Writer::new(super::create(path)?, header).with_context(ctx)?;
    for q in map.points() {
        let (x, y, z) = match frame {
            Frame::Enu => (f64::from(q.p[0]), f64::from(q.p[1]), f64::from(q.p[2])),
            Frame::Wgs84 => {
                let g = scene.enu.to_geodetic(&Vector3::new(
                    f64::from(q.p[0]),
                    f64::from(q.p[1]),
                    f64::from(q.p[2]),
                ));
                (g.lon_deg(), g.lat_deg(), g.h)
            }
        };
        w.write_point(Point {
            x,
            y,
            z,
            intensity: q.intensity.round().clamp(0.0, 65_535.0) as u16,
            return_number: 1,
            number_of_returns: 1,
            gps_time: Some(adjusted_gps_time(map.time_of(q))),
            extra_bytes: q.keyframe.to_le_bytes().to_vec(),
            ..Default::default()
        })
        .with_context(ctx)?;
    }
    w.close().with_context(ctx)?;
    Ok(path.to_path_buf())
}
