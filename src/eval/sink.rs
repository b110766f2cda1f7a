//! A buffered text sink for the trajectory writers (TUM, KITTI): write errors carry the file's
//! name, `finish` reports a failed flush, and a sink dropped without `finish` still flushes
//! (and can then only log a failure).

use anyhow::{Context, Result};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

pub struct Sink<W: Write = BufWriter<File>> {
    out: Option<W>,
    /// The file's name, in errors.
    pub name: String,
    /// "TUM", "KITTI": in errors.
    kind: &'static str,
}

impl Sink<BufWriter<File>> {
    /// Creates (truncates) `path`.
    pub fn create(path: &Path, kind: &'static str) -> Result<Self> {
        let file = File::create(path)
            .with_context(|| format!("cannot create {kind} file {}", path.display()))?;
        Ok(Self::new(
            BufWriter::with_capacity(1 << 16, file),
            path.display().to_string(),
            kind,
        ))
    }
}

impl<W: Write> Sink<W> {
    pub fn new(out: W, name: impl Into<String>, kind: &'static str) -> Self {
        Self {
            out: Some(out),
            name: name.into(),
            kind,
        }
    }

    /// Writes formatted text.
    pub fn write_fmt(&mut self, args: std::fmt::Arguments<'_>) -> Result<()> {
        let kind = self.kind;
        let out = self
            .out
            .as_mut()
            .with_context(|| format!("{kind} writer already finished"))?;
        out.write_fmt(args)
            .with_context(|| format!("cannot write to {}", self.name))
    }

    /// Flushes buffered lines to the OS.
    pub fn flush(&mut self) -> Result<()> {
        let kind = self.kind;
        let out = self
            .out
            .as_mut()
            .with_context(|| format!("{kind} writer already finished"))?;
        out.flush()
            .with_context(|| format!("cannot flush {}", self.name))
    }

    /// Flushes and closes; returns the inner writer so a caller can, e.g., fsync a file.
    pub fn finish(mut self) -> Result<W> {
        let kind = self.kind;
        let mut out = self
            .out
            .take()
            .with_context(|| format!("{kind} writer already finished"))?;
        out.flush()
            .with_context(|| format!("cannot flush {}", self.name))?;
        Ok(out)
    }
}

impl<W: Write> Drop for Sink<W> {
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
