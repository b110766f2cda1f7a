//! The recorder's files: their names, the disk budget (the oldest removed first), and the
//! durable sink one file is written through.
//!
//! A file is `rec-<t>.mcap`, `<t>` the measurement time of its first message in ns, 20 digits:
//! names sort by age, and only such names are ever counted or removed.

use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Where the sink's bytes end: a file (`File`), or an injected one in tests.
pub trait Disk: Write + Send {
    /// Data reaches the device (fdatasync(2) for a file).
    fn sync(&mut self) -> io::Result<()>;
}

impl Disk for std::fs::File {
    fn sync(&mut self) -> io::Result<()> {
        self.sync_data()
    }
}

/// Creates the files (the real file system, or a failing one in tests).
pub trait Storage: Send {
    fn create(&mut self, path: &Path) -> io::Result<Box<dyn Disk>>;
}

/// The file system.
pub struct Files;
impl Storage for Files {
    fn create(&mut self, path: &Path) -> io::Result<Box<dyn Disk>> {
        Ok(Box::new(
            std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(path)?,
        ))
    }
}

pub fn file_name(first_t_ns: i64) -> String {
    format!("rec-{:020}.mcap", first_t_ns.max(0))
}

fn is_recording(name: &str) -> bool {
    name.strip_prefix("rec-")
        .and_then(|r| r.strip_suffix(".mcap"))
        .is_some_and(|d| d.len() == 20 && d.bytes().all(|b| b.is_ascii_digit()))
}

/// The recordings in `dir`, oldest first, with their sizes.
pub fn list(dir: &Path) -> io::Result<Vec<(PathBuf, u64)>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        if e.file_name().to_str().is_some_and(is_recording) {
            out.push((e.path(), e.metadata()?.len()));
        }
    }
    out.sort();
    Ok(out)
}

/// Removes the oldest recordings until `room` more bytes fit within `budget`; returns how many
/// it removed. A file that cannot be removed is logged and skipped.
pub fn make_room(dir: &Path, budget: u64, room: u64) -> io::Result<u64> {
    let files = list(dir)?;
    let mut used: u64 = files.iter().map(|f| f.1).sum();
    let mut removed = 0;
    for (path, len) in files {
        if used + room <= budget {
            break;
        }
        match std::fs::remove_file(&path) {
            Ok(()) => {
                tracing::info!("record: removed {} (disk budget)", path.display());
                used -= len;
                removed += 1;
            }
            Err(e) => tracing::warn!("record: cannot remove {}: {e}", path.display()),
        }
    }
    Ok(removed)
}

/// Bytes held before they go to the disk (one write(2) per this much).
const BUFFER: usize = 256 << 10;
/// The sink's data is on the device at most this long after it was written (fdatasync): what
/// a power cut can lose.
pub const SYNC_PERIOD: Duration = Duration::from_secs(1);

/// One file's sink: buffered, pushed to the disk every [`BUFFER`] bytes and synced every
/// [`SYNC_PERIOD`] (`flush` does both). After the first error it refuses every write (the
/// `mcap` writer's own summary on drop included), so the file ends at whatever had reached
/// it: complete messages, then at most one cut record, which a reader drops.
pub struct Durable {
    disk: Box<dyn Disk>,
    buf: Vec<u8>,
    /// Bytes handed in so far (the file's size once flushed).
    pub len: u64,
    last_sync: Instant,
    pub failed: bool,
}

impl Durable {
    pub fn new(disk: Box<dyn Disk>) -> Self {
        Self {
            disk,
            buf: Vec::with_capacity(BUFFER),
            len: 0,
            last_sync: Instant::now(),
            failed: false,
        }
    }

    fn push(&mut self) -> io::Result<()> {
        if self.failed {
            return Err(io::Error::other("the recording failed before"));
        }
        let r = self.disk.write_all(&self.buf);
        self.buf.clear();
        r.inspect_err(|_| self.failed = true)
    }

    /// Whether a sync is due (the recorder flushes then).
    pub fn sync_due(&self) -> bool {
        self.last_sync.elapsed() >= SYNC_PERIOD
    }
}

impl Write for Durable {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        if self.failed {
            return Err(io::Error::other("the recording failed before"));
        }
        self.buf.extend_from_slice(data);
        self.len += data.len() as u64;
        if self.buf.len() >= BUFFER {
            self.push()?;
        }
        Ok(data.len())
    }

    /// Everything to the device: write, then fdatasync.
    fn flush(&mut self) -> io::Result<()> {
        self.push()?;
        self.last_sync = Instant::now();
        self.disk.sync().inspect_err(|_| self.failed = true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_sort_by_time_and_only_ours_are_counted() {
        let dir = tempfile::tempdir().unwrap();
        for t in [30_i64, 1_000_000_000_000_000_000, 200] {
            std::fs::write(dir.path().join(file_name(t)), vec![0u8; 10]).unwrap();
        }
        std::fs::write(dir.path().join("rec-notes.mcap"), b"x").unwrap();
        std::fs::write(dir.path().join("other.mcap"), b"x").unwrap();
        let l = list(dir.path()).unwrap();
        let names: Vec<_> = l
            .iter()
            .map(|f| f.0.file_name().unwrap().to_str().unwrap().to_string())
            .collect();
        assert_eq!(
            names,
            [
                file_name(30),
                file_name(200),
                file_name(1_000_000_000_000_000_000)
            ]
        );
        // 30 bytes used, budget 35, 10 to make room for: the oldest one goes.
        assert_eq!(make_room(dir.path(), 35, 10).unwrap(), 1);
        assert!(!dir.path().join(file_name(30)).exists());
        assert!(dir.path().join("other.mcap").exists());
        assert_eq!(make_room(dir.path(), 35, 10).unwrap(), 0);
    }
}
