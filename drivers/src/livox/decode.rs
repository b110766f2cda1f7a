//! `minenav decode livox FILE.pcap [--points-dir DIR]`: one JSON line per 100 ms frame, and
//! each frame as PLY when asked. Every UDP datagram in the capture is offered to the decoder;
//! anything that is not a sample packet (control traffic) is counted as `bad_frame`.

use super::LivoxAssembler;
use crate::clock::ClockConfig;
use crate::decode::{DecodeOptions, DecodeSummary};
use crate::ouster::ply::write_ply;
use crate::ouster::source::{LidarSource, PcapLidarSource};
use anyhow::{Context, Result};
use serde::Serialize;
use std::io::Write;
use std::path::Path;

/// A HAP's default frame rate is 10 Hz.
const FRAME_PERIOD_NS: u64 = 100_000_000;

#[derive(Serialize)]
struct FrameLine {
    t_ns: i64,
    sensor_time_ns: u64,
    time_type: u8,
    points: usize,
    valid: usize,
    packets: u32,
    packets_lost: u32,
    health: crate::health::HealthSnapshot,
}

pub fn decode_pcap(
    file: &Path,
    opts: &DecodeOptions,
    out: &mut dyn Write,
) -> Result<DecodeSummary> {
    if let Some(dir) = &opts.points_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let asm = LivoxAssembler::new(FRAME_PERIOD_NS, true);
    let mut src = PcapLidarSource::open(file, None, asm, ClockConfig::default())?;
    let mut n = 0u64;
    while let Some(f) = src.next_frame()? {
        let line = FrameLine {
            t_ns: f.time_ns,
            sensor_time_ns: f.start_time_ns,
            time_type: f.time_type,
            points: f.points.len(),
            valid: f.valid_count(),
            packets: f.packets,
            packets_lost: f.packets_lost,
            health: src.health(),
        };
        serde_json::to_writer(&mut *out, &line).context("writing JSON")?;
        out.write_all(b"\n").context("writing JSON")?;
        if let Some(dir) = &opts.points_dir {
            write_ply(&dir.join(format!("livox_{n:06}.ply")), &f.points)?;
        }
        n += 1;
    }
    Ok(DecodeSummary {
        kind: "livox".into(),
        measurements: n,
        health: src.health(),
    })
}
