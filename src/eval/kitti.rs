//! KITTI trajectory files (FORMATS.md "Trajectory"): per pose, the top 3×4 of the 4×4 matrix of
//! T_G_I, row-major, 12 numbers on one line. KITTI carries no time; the caller keeps the order.

use anyhow::{Context, Result};
use nalgebra::Isometry3;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

/// Streaming KITTI writer, buffered; [`KittiWriter::finish`] reports write errors.
pub struct KittiWriter<W: Write = BufWriter<File>> {
    out: Option<W>,
    name: String,
}

impl KittiWriter<BufWriter<File>> {
    pub fn create(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let file = File::create(path)
            .with_context(|| format!("cannot create KITTI file {}", path.display()))?;
        Ok(Self::new(
            BufWriter::with_capacity(1 << 16, file),
            path.display().to_string(),
        ))
    }
}

impl<W: Write> KittiWriter<W> {
    pub fn new(out: W, name: impl Into<String>) -> Self {
        Self {
            out: Some(out),
            name: name.into(),
        }
    }

    /// Appends one pose T_G_I.
    pub fn write(&mut self, pose: &Isometry3<f64>) -> Result<()> {
        let out = self.out.as_mut().context("KITTI writer already finished")?;
        let r = pose.rotation.to_rotation_matrix();
        let r = r.matrix();
        let t = &pose.translation.vector;
        writeln!(
            out,
            "{:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e}",
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            t.x,
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            t.y,
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
            t.z
        )
        .with_context(|| format!("cannot write to {}", self.name))
    }

    pub fn finish(mut self) -> Result<W> {
        let mut out = self.out.take().context("KITTI writer already finished")?;
        out.flush()
            .with_context(|| format!("cannot flush {}", self.name))?;
        Ok(out)
    }
}

impl<W: Write> Drop for KittiWriter<W> {
    fn drop(&mut self) {
        if let Some(out) = self.out.as_mut()
            && let Err(err) = out.flush()
        {
            tracing::error!(
                "{}: flushing on drop failed, poses may be lost: {err}",
                self.name
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    #[test]
    fn writes_top_three_rows_row_major() {
        // 90° about z: x → y. Matrix rows (0 -1 0), (1 0 0), (0 0 1).
        let pose = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        let mut w = KittiWriter::new(Vec::new(), "mem");
        w.write(&pose).unwrap();
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let v: Vec<f64> = text
            .split_whitespace()
            .map(|s| s.parse().unwrap())
            .collect();
        let expected = [0.0, -1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0];
        assert_eq!(v.len(), 12);
        for (a, b) in v.iter().zip(expected) {
            assert!((a - b).abs() < 1e-12, "{v:?}");
        }
    }
}
