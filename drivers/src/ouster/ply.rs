//! One LiDAR frame as a binary little-endian PLY (x y z intensity as float, t as uint: ns after
//! the frame start), the layout CloudCompare and Open3D read. Shared by Ouster and Livox.

use super::frame::Point;
use anyhow::{Context, Result};
use std::io::{BufWriter, Write};
use std::path::Path;

pub fn write_ply(path: &Path, points: &[Point]) -> Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = BufWriter::new(file);
    write!(
        w,
        "ply\nformat binary_little_endian 1.0\ncomment minenav decode: sensor frame, metres; t = ns \
         after the frame start\nelement vertex {}\nproperty float x\nproperty float y\nproperty \
         float z\nproperty float intensity\nproperty uint t\nend_header\n",
        points.len()
    )?;
    let mut rec = [0u8; 20];
    for p in points {
        rec[0..4].copy_from_slice(&p.x.to_le_bytes());
        rec[4..8].copy_from_slice(&p.y.to_le_bytes());
        rec[8..12].copy_from_slice(&p.z.to_le_bytes());
        rec[12..16].copy_from_slice(&p.intensity.to_le_bytes());
        rec[16..20].copy_from_slice(&p.t_ns.to_le_bytes());
        w.write_all(&rec)?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))
}
