//! `minenav decode ouster FILE.pcap --metadata M.json [--points-dir DIR]`: one JSON line per
//! assembled frame, and each frame as PLY when asked.

use super::frame::Point;
use super::ply::write_ply;
use super::source::LidarSource;
use super::{FrameAssembler, PcapLidarSource, SensorInfo};
use crate::clock::ClockConfig;
use crate::decode::{DecodeOptions, DecodeSummary};
use anyhow::{Context, Result, anyhow};
use serde::Serialize;
use std::io::Write;
use std::path::Path;

/// Ouster's default lidar port, for metadata that does not say.
const DEFAULT_LIDAR_PORT: u16 = 7502;

#[derive(Serialize)]
struct FrameLine {
    /// First column's time on the host clock (the capture's clock here), ns.
    t_ns: i64,
    frame_id: u16,
    sensor_time_ns: Option<u64>,
    /// Pixels in the frame (width × height) and those with a return.
    points: usize,
    valid: usize,
    packets_received: u32,
    packets_expected: u32,
    partial: bool,
    shot_limiting: u8,
    thermal_shutdown: u8,
    health: crate::health::HealthSnapshot,
}

pub fn decode_pcap(
    file: &Path,
    opts: &DecodeOptions,
    out: &mut dyn Write,
) -> Result<DecodeSummary> {
    let meta = opts.metadata.as_deref().ok_or_else(|| {
        anyhow!("decode ouster needs --metadata SENSOR.json (the sensor's metadata)")
    })?;
    let info = SensorInfo::from_file(meta)?;
    let port = Some(info.udp_port_lidar.unwrap_or(DEFAULT_LIDAR_PORT));
    let with_xyz = opts.points_dir.is_some();
    if let Some(dir) = &opts.points_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let asm = FrameAssembler::new(&info, with_xyz);
    let mut src = PcapLidarSource::open(file, port, asm, ClockConfig::default())?;
    let mut points: Vec<Point> = Vec::new();
    let mut n = 0u64;
    while let Some(f) = src.next_frame()? {
        let line = FrameLine {
            t_ns: f.time_ns,
            frame_id: f.frame_id,
            sensor_time_ns: f.start_time_ns(),
            points: f.range_mm.len(),
            valid: f.valid_pixel_count(),
            packets_received: f.packets_received,
            packets_expected: f.packets_expected,
            partial: !f.is_complete(),
            shot_limiting: f.shot_limiting,
            thermal_shutdown: f.thermal_shutdown,
            health: src.health(),
        };
        serde_json::to_writer(&mut *out, &line).context("writing JSON")?;
        out.write_all(b"\n").context("writing JSON")?;
        if let Some(dir) = &opts.points_dir {
            f.points(&mut points);
            write_ply(
                &dir.join(format!("ouster_{n:06}_frame{}.ply", f.frame_id)),
                &points,
            )?;
        }
        n += 1;
        src.recycle(f);
    }
    Ok(DecodeSummary {
        kind: "ouster".into(),
        measurements: n,
        health: src.health(),
    })
}
