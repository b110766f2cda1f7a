//! Ouster sensor metadata (the JSON the sensor serves at `/api/v1/sensor/metadata`, and that the
//! SDK stores next to every recording) → the numbers the decoder and the XYZ table need.
//!
//! Two layouts exist and both are read:
//! - firmware 2.x: flat keys (`beam_altitude_angles`, `lidar_origin_to_beam_origin_mm`,
//!   `lidar_to_sensor_transform`, `data_format { … }`, `initialization_id`, `prod_sn`);
//! - firmware 3.x: nested sections (`beam_intrinsics { …, beam_to_lidar_transform }`,
//!   `lidar_intrinsics`, `lidar_data_format`, `config_params`, `sensor_info`).
//!
//! The 2.x layout has no `beam_to_lidar_transform`; the SDK then uses the identity with the
//! x translation set to `lidar_origin_to_beam_origin_mm`, and so do we.

use super::profile::LidarProfile;
use anyhow::{Context, Result, anyhow, bail, ensure};
use serde_json::Value;
use std::path::Path;

/// Everything about one sensor that decoding and projection need. Lengths in millimetres as in
/// the metadata (the XYZ table converts to metres), angles in degrees.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorInfo {
    pub prod_line: String,
    pub prod_sn: String,
    pub firmware: String,
    /// Changes on every sensor re-initialisation; packets carry it (non-LEGACY profiles).
    pub init_id: Option<u32>,
    pub profile: LidarProfile,
    pub columns_per_frame: usize,
    pub pixels_per_column: usize,
    pub columns_per_packet: usize,
    /// First and last measurement id the sensor sends (inclusive; may wrap past 0).
    pub column_window: (usize, usize),
    /// Frames per second (from `fps` or the `lidar_mode` string "WxF").
    pub fps: u32,
    pub beam_altitude_deg: Vec<f64>,
    pub beam_azimuth_deg: Vec<f64>,
    /// Row-major 4×4, translation in mm.
    pub beam_to_lidar_transform: [f64; 16],
    /// Row-major 4×4, translation in mm: `T_sensor_lidar`.
    pub lidar_to_sensor_transform: [f64; 16],
    /// Row-major 4×4, translation in mm: `T_sensor_imu`.
    pub imu_to_sensor_transform: [f64; 16],
    /// Per row: destaggered column = staggered column + shift (mod width).
    pub pixel_shift_by_row: Vec<i32>,
    pub udp_port_lidar: Option<u16>,
    pub udp_port_imu: Option<u16>,
}

impl SensorInfo {
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading Ouster metadata {}", path.display()))?;
        Self::from_json_str(&text).with_context(|| format!("in Ouster metadata {}", path.display()))
    }

    pub fn from_json_str(text: &str) -> Result<Self> {
        let v: Value = serde_json::from_str(text).context("not valid JSON")?;
        let info = if v.get("beam_intrinsics").is_some() {
            parse_fw3(&v)?
        } else {
            parse_fw2(&v)?
        };
        info.validate()?;
        Ok(info)
    }

    /// Number of packets that carry the columns of `column_window`.
    pub fn packets_per_frame(&self) -> usize {
        let cpp = self.columns_per_packet;
        let n_packets = self.columns_per_frame.div_ceil(cpp);
        (0..n_packets)
            .filter(|&k| (k * cpp..(k + 1) * cpp).any(|c| self.column_in_window(c)))
            .count()
    }

    /// Whether the sensor sends measurement id `col` (the window may wrap through 0).
    pub fn column_in_window(&self, col: usize) -> bool {
        let (a, b) = self.column_window;
        if a <= b {
            (a..=b).contains(&col)
        } else {
            col >= a || col <= b
        }
    }

    /// Destaggered column of staggered column `col` in `row`, as the SDK's `destagger`.
    pub fn destaggered_column(&self, row: usize, col: usize) -> usize {
        let w = self.columns_per_frame as i64;
        (col as i64 + self.pixel_shift_by_row[row] as i64).rem_euclid(w) as usize
    }

    fn validate(&self) -> Result<()> {
        let h = self.pixels_per_column;
        let w = self.columns_per_frame;
        ensure!(
            (1..=256).contains(&h),
            "pixels_per_column {h} is not in 1..=256"
        );
        ensure!(
            (1..=4096).contains(&w),
            "columns_per_frame {w} is not in 1..=4096"
        );
        let cpp = self.columns_per_packet;
        ensure!(
            cpp >= 1 && w.is_multiple_of(cpp),
            "columns_per_packet {cpp} must be ≥ 1 and divide columns_per_frame {w}"
        );
        for (name, n) in [
            ("beam_altitude_angles", self.beam_altitude_deg.len()),
            ("beam_azimuth_angles", self.beam_azimuth_deg.len()),
            ("pixel_shift_by_row", self.pixel_shift_by_row.len()),
        ] {
            ensure!(n == h, "{name} has {n} entries, pixels_per_column is {h}");
        }
        let (a, b) = self.column_window;
        ensure!(a < w && b < w, "column_window [{a}, {b}] outside 0..{w}");
        let finite = |xs: &[f64]| xs.iter().all(|x| x.is_finite());
        ensure!(
            finite(&self.beam_altitude_deg)
                && finite(&self.beam_azimuth_deg)
                && finite(&self.beam_to_lidar_transform)
                && finite(&self.lidar_to_sensor_transform),
            "beam angles and transforms must be finite numbers"
        );
        let size = self.profile.format(h, cpp).packet_size;
        ensure!(
            size <= 65_507,
            "a {:?} packet of {h} pixels × {cpp} columns would be {size} bytes, more than UDP carries",
            self.profile
        );
        Ok(())
    }
}

fn parse_fw2(v: &Value) -> Result<SensorInfo> {
    let df = v
        .get("data_format")
        .ok_or_else(|| anyhow!("key `data_format` missing (neither fw 2.x nor 3.x layout)"))?;
    let profile = match df.get("udp_profile_lidar") {
        // Firmware before 2.2 has no profile key: it only speaks LEGACY.
        None => LidarProfile::Legacy,
        Some(p) => LidarProfile::from_name(as_str(p, "data_format.udp_profile_lidar")?)?,
    };
    let origin_mm = f64_at(v, "lidar_origin_to_beam_origin_mm")?;
    let mut beam_to_lidar = IDENTITY;
    beam_to_lidar[3] = origin_mm;
    let lidar_mode = str_at(v, "lidar_mode")?;
    Ok(SensorInfo {
        prod_line: opt_str(v, "prod_line"),
        prod_sn: opt_str(v, "prod_sn"),
        firmware: opt_str(v, "build_rev"),
        init_id: opt_u32(v, "initialization_id")?,
        profile,
        columns_per_frame: usize_at(df, "columns_per_frame", "data_format.")?,
        pixels_per_column: usize_at(df, "pixels_per_column", "data_format.")?,
        columns_per_packet: usize_at(df, "columns_per_packet", "data_format.")?,
        column_window: window_at(df, "data_format.")?,
        fps: fps_from_mode(lidar_mode)?,
        beam_altitude_deg: f64s_at(v, "beam_altitude_angles")?,
        beam_azimuth_deg: f64s_at(v, "beam_azimuth_angles")?,
        beam_to_lidar_transform: beam_to_lidar,
        lidar_to_sensor_transform: mat4_at(v, "lidar_to_sensor_transform")?,
        imu_to_sensor_transform: mat4_at(v, "imu_to_sensor_transform").unwrap_or(IDENTITY),
        pixel_shift_by_row: i32s_at(df, "pixel_shift_by_row", "data_format.")?,
        udp_port_lidar: opt_u16(v, "udp_port_lidar")?,
        udp_port_imu: opt_u16(v, "udp_port_imu")?,
    })
}

fn parse_fw3(v: &Value) -> Result<SensorInfo> {
    let section = |k: &str| {
        v.get(k)
            .ok_or_else(|| anyhow!("fw 3.x layout: section `{k}` missing"))
    };
    let bi = section("beam_intrinsics")?;
    let li = section("lidar_intrinsics")?;
    let df = section("lidar_data_format")?;
    let si = v.get("sensor_info").unwrap_or(&Value::Null);
    let cp = v.get("config_params").unwrap_or(&Value::Null);
    let profile = match df.get("udp_profile_lidar") {
        Some(p) => p,
        None => cp
            .get("udp_profile_lidar")
            .ok_or_else(|| anyhow!("key `lidar_data_format.udp_profile_lidar` missing"))?,
    };
    let profile = LidarProfile::from_name(as_str(profile, "lidar_data_format.udp_profile_lidar")?)?;
    let fps = match df.get("fps") {
        Some(f) => u32::try_from(
            f.as_u64()
                .ok_or_else(|| anyhow!("`lidar_data_format.fps` must be an integer"))?,
        )?,
        None => fps_from_mode(str_at(cp, "lidar_mode")?)?,
    };
    let beam_to_lidar = match bi.get("beam_to_lidar_transform") {
        Some(_) => mat4_at(bi, "beam_to_lidar_transform")?,
        None => {
            let mut m = IDENTITY;
            m[3] = f64_at(bi, "lidar_origin_to_beam_origin_mm")?;
            m
        }
    };
    let imu_to_sensor = v
        .get("imu_intrinsics")
        .and_then(|s| mat4_at(s, "imu_to_sensor_transform").ok())
        .unwrap_or(IDENTITY);
    Ok(SensorInfo {
        prod_line: opt_str(si, "prod_line"),
        prod_sn: opt_str(si, "prod_sn"),
        firmware: opt_str(si, "image_rev"),
        init_id: opt_u32(si, "initialization_id")?,
        profile,
        columns_per_frame: usize_at(df, "columns_per_frame", "lidar_data_format.")?,
        pixels_per_column: usize_at(df, "pixels_per_column", "lidar_data_format.")?,
        columns_per_packet: usize_at(df, "columns_per_packet", "lidar_data_format.")?,
        column_window: window_at(df, "lidar_data_format.")?,
        fps,
        beam_altitude_deg: f64s_at(bi, "beam_altitude_angles")?,
        beam_azimuth_deg: f64s_at(bi, "beam_azimuth_angles")?,
        beam_to_lidar_transform: beam_to_lidar,
        lidar_to_sensor_transform: mat4_at(li, "lidar_to_sensor_transform")?,
        imu_to_sensor_transform: imu_to_sensor,
        pixel_shift_by_row: i32s_at(df, "pixel_shift_by_row", "lidar_data_format.")?,
        udp_port_lidar: opt_u16(cp, "udp_port_lidar")?,
        udp_port_imu: opt_u16(cp, "udp_port_imu")?,
    })
}

pub(crate) const IDENTITY: [f64; 16] = [
    1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
];

/// "1024x10" → 10.
fn fps_from_mode(mode: &str) -> Result<u32> {
    let (_, f) = mode
        .split_once('x')
        .ok_or_else(|| anyhow!("lidar_mode `{mode}` is not of the form WIDTHxFPS"))?;
    f.parse()
        .with_context(|| format!("lidar_mode `{mode}`: frame rate is not an integer"))
}

fn field<'a>(v: &'a Value, key: &str, prefix: &str) -> Result<&'a Value> {
    v.get(key)
        .ok_or_else(|| anyhow!("key `{prefix}{key}` missing"))
}

fn as_str<'a>(v: &'a Value, name: &str) -> Result<&'a str> {
    v.as_str()
        .ok_or_else(|| anyhow!("`{name}` must be a string"))
}

fn str_at<'a>(v: &'a Value, key: &str) -> Result<&'a str> {
    as_str(field(v, key, "")?, key)
}

fn opt_str(v: &Value, key: &str) -> String {
    v.get(key)
        .and_then(Value::as_str)
        .unwrap_or_default()
        .to_owned()
}

fn opt_u32(v: &Value, key: &str) -> Result<Option<u32>> {
    match v.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(x) => {
            let n = x
                .as_u64()
                .ok_or_else(|| anyhow!("`{key}` must be a non-negative integer"))?;
            Ok(Some(
                u32::try_from(n).with_context(|| format!("`{key}` too large"))?,
            ))
        }
    }
}

fn opt_u16(v: &Value, key: &str) -> Result<Option<u16>> {
    match opt_u32(v, key)? {
        None => Ok(None),
        Some(n) => {
            Ok(Some(u16::try_from(n).with_context(|| {
                format!("`{key}` = {n} is not a UDP port")
            })?))
        }
    }
}

fn f64_at(v: &Value, key: &str) -> Result<f64> {
    field(v, key, "")?
        .as_f64()
        .ok_or_else(|| anyhow!("`{key}` must be a number"))
}

fn usize_at(v: &Value, key: &str, prefix: &str) -> Result<usize> {
    let n = field(v, key, prefix)?
        .as_u64()
        .ok_or_else(|| anyhow!("`{prefix}{key}` must be a non-negative integer"))?;
    usize::try_from(n).with_context(|| format!("`{prefix}{key}` too large"))
}

fn f64s_at(v: &Value, key: &str) -> Result<Vec<f64>> {
    let arr = field(v, key, "")?
        .as_array()
        .ok_or_else(|| anyhow!("`{key}` must be an array of numbers"))?;
    arr.iter()
        .enumerate()
        .map(|(i, x)| {
            x.as_f64()
                .ok_or_else(|| anyhow!("`{key}[{i}]` must be a number"))
        })
        .collect()
}

fn i32s_at(v: &Value, key: &str, prefix: &str) -> Result<Vec<i32>> {
    let arr = field(v, key, prefix)?
        .as_array()
        .ok_or_else(|| anyhow!("`{prefix}{key}` must be an array of integers"))?;
    arr.iter()
        .enumerate()
        .map(|(i, x)| {
            x.as_i64()
                .and_then(|n| i32::try_from(n).ok())
                .ok_or_else(|| anyhow!("`{prefix}{key}[{i}]` must be a 32-bit integer"))
        })
        .collect()
}

fn mat4_at(v: &Value, key: &str) -> Result<[f64; 16]> {
    let xs = f64s_at(v, key)?;
    xs.try_into()
        .map_err(|xs: Vec<f64>| anyhow!("`{key}` has {} numbers, a 4×4 matrix needs 16", xs.len()))
}

fn window_at(v: &Value, prefix: &str) -> Result<(usize, usize)> {
    let Some(w) = v.get("column_window") else {
        // Absent on very old firmware: the whole circle is sent.
        let n = usize_at(v, "columns_per_frame", prefix)?;
        return Ok((0, n.saturating_sub(1)));
    };
    let arr = w
        .as_array()
        .ok_or_else(|| anyhow!("`{prefix}column_window` must be [first, last]"))?;
    if arr.len() != 2 {
        bail!(
            "`{prefix}column_window` must have 2 entries, has {}",
            arr.len()
        );
    }
    let get = |i: usize| {
        arr[i]
            .as_u64()
            .and_then(|n| usize::try_from(n).ok())
            .ok_or_else(|| anyhow!("`{prefix}column_window[{i}]` must be a non-negative integer"))
    };
    Ok((get(0)?, get(1)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/data/ouster")
            .join(name)
    }

    #[test]
    fn reads_fw2_layout() {
        let info = SensorInfo::from_file(&data("OS-2-128-U1_v2.3.0_1024x10.json")).unwrap();
        assert_eq!(info.profile, LidarProfile::Rng19Rfl8Sig16Nir16);
        assert_eq!(
            (info.columns_per_frame, info.pixels_per_column),
            (1024, 128)
        );
        assert_eq!(info.init_id, Some(5_431_293));
        assert_eq!(info.beam_to_lidar_transform[3], 13.762);
        assert_eq!(info.lidar_to_sensor_transform[11], 78.296);
        assert_eq!(info.pixel_shift_by_row[..4], [12, 8, 4, 0]);
        assert_eq!(info.packets_per_frame(), 64);
        assert_eq!(info.fps, 10);
    }

    #[test]
    fn reads_legacy_without_profile_key() {
        let info = SensorInfo::from_file(&data("OS-1-32-G_v2.1.1_1024x10.json")).unwrap();
        assert_eq!(info.profile, LidarProfile::Legacy);
        assert_eq!(info.pixels_per_column, 32);
        assert_eq!(info.init_id, None);
    }

    #[test]
    fn reads_fw3_layout() {
        let info = SensorInfo::from_file(&data("crc_test.json")).unwrap();
        assert_eq!(info.profile, LidarProfile::Rng15Rfl8Nir8);
        assert_eq!((info.columns_per_frame, info.pixels_per_column), (512, 128));
        assert_eq!(info.beam_to_lidar_transform[3], 27.116);
        assert_eq!(info.lidar_to_sensor_transform[11], 38.195);
        assert_eq!(info.init_id, Some(11_394_290));
        assert_eq!(info.pixel_shift_by_row[..4], [15, 5, -5, -15]);
        assert_eq!(info.destaggered_column(3, 2), 512 - 13);
        assert_eq!(info.packets_per_frame(), 32);
    }

    #[test]
    fn wrapped_window_counts_packets_on_both_sides() {
        let mut info = SensorInfo::from_file(&data("crc_test.json")).unwrap();
        info.column_window = (500, 20); // 12 columns before 0, 21 after
        assert_eq!(info.packets_per_frame(), 1 + 2);
        assert!(
            info.column_in_window(511) && info.column_in_window(0) && !info.column_in_window(21)
        );
    }

    #[test]
    fn errors_name_the_key() {
        let text = std::fs::read_to_string(data("OS-1-32-G_v2.1.1_1024x10.json")).unwrap();
        let mut v: Value = serde_json::from_str(&text).unwrap();
        v["beam_altitude_angles"].as_array_mut().unwrap().pop();
        let e = SensorInfo::from_json_str(&v.to_string()).unwrap_err();
        assert!(
            format!("{e:#}").contains("beam_altitude_angles has 31 entries"),
            "{e:#}"
        );
        v.as_object_mut()
            .unwrap()
            .remove("lidar_to_sensor_transform");
        let e = SensorInfo::from_json_str(&v.to_string()).unwrap_err();
        assert!(
            format!("{e:#}").contains("`lidar_to_sensor_transform` missing"),
            "{e:#}"
        );
        assert!(SensorInfo::from_json_str("{").is_err());
        assert!(SensorInfo::from_json_str("[]").is_err());
    }
}
