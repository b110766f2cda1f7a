//! The daemon's recording (`[record]`): every measurement the estimator consumed, in the order
//! it consumed them, into MCAP files (docs/formats.md "Sensor log"; `LogWriter::recording`),
//! on a thread of its own.
//!
//! The estimator thread hands each measurement over after using it, by moving it into a
//! bounded lock-free ring ([`RecordTap::offer`]: no allocation, no lock, never a wait); a full
//! ring (or more than [`MAX_QUEUED_BYTES`] of LiDAR points waiting) drops the measurement and
//! counts it. The recorder thread writes, rotates by size and time, keeps the files within the
//! disk budget (oldest first), and syncs once per [`files::SYNC_PERIOD`]. A write that fails
//! (ENOSPC, EIO) ends that file where it is (readable up to its last complete message),
//! is counted and logged, and the recorder tries a new file [`RETRY_NS`] of measurement time
//! later; navigation never notices.

pub mod config;
pub mod files;

pub use config::RecordConfig;

use super::payload::{DriverHealth, kind};
use crate::log::LogWriter;
use crate::sensors::{Measurement, TimeNs};
use crossbeam_queue::ArrayQueue;
use files::{Durable, Storage};
use std::cell::RefCell;
use std::path::PathBuf;
use std::rc::Rc;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

/// Entries of the ring: ~8 s of IMU at 1 kHz.
pub const QUEUE: usize = 8192;
/// LiDAR points waiting in the ring, at most (bytes of `LidarPoint`s): a slow disk costs
/// scans, not memory.
pub const MAX_QUEUED_BYTES: usize = 256 << 20;
/// After a failed write, the next file is tried this much measurement time later.
pub const RETRY_NS: i64 = 10_000_000_000;
/// How often the thread looks at the ring when it is empty.
const POLL: Duration = Duration::from_millis(20);

/// The recorder's counters (the health report's recorder slot, the run summary).
#[derive(Debug, Default)]
pub struct RecorderStats {
    /// Measurements handed to the recorder.
    pub handed: AtomicU64,
    /// Refused by the full ring (the disk fell behind).
    pub queue_full: AtomicU64,
    /// Written to a file.
    pub written: AtomicU64,
    /// Writes that failed (each ends its file).
    pub disk_errors: AtomicU64,
    /// Lost to a failing disk: the write failed, or no file was open after a failure.
    pub dropped_disk: AtomicU64,
    /// Measurements that cannot be written (a LiDAR name that makes no topic).
    pub not_encodable: AtomicU64,
    pub files_opened: AtomicU64,
    /// Files removed to stay within the disk budget.
    pub files_removed: AtomicU64,
    /// Host time of the last write, ns since the Unix epoch (0: none yet).
    last_write_ns: AtomicI64,
}

struct Shared {
    ring: ArrayQueue<Measurement>,
    queued_bytes: AtomicUsize,
    /// The estimator's end is gone: write what is left, close, return.
    closed: AtomicBool,
    stats: RecorderStats,
}

/// The estimator thread's end.
pub struct RecordTap {
    shared: Arc<Shared>,
}

/// Heap bytes a measurement holds (what the byte bound counts).
fn heap_bytes(m: &Measurement) -> usize {
    match m {
        Measurement::Lidar(s) => s.points.len() * std::mem::size_of::<crate::sensors::LidarPoint>(),
        _ => 0,
    }
}

impl RecordTap {
    /// Hands `m` to the recorder, or drops it (counted) if the ring is full. Never waits.
    pub fn offer(&self, m: Measurement) {
        let s = &self.shared;
        s.stats.handed.fetch_add(1, Ordering::Relaxed);
        let bytes = heap_bytes(&m);
        if bytes > 0 && s.queued_bytes.load(Ordering::Relaxed) + bytes > MAX_QUEUED_BYTES {
            s.stats.queue_full.fetch_add(1, Ordering::Relaxed);
            return;
        }
        match s.ring.push(m) {
            Ok(()) => {
                s.queued_bytes.fetch_add(bytes, Ordering::Relaxed);
            }
            Err(_) => {
                s.stats.queue_full.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    pub fn stats(&self) -> &RecorderStats {
        &self.shared.stats
    }

    /// The recorder's slot in the health report (docs/formats.md, kind 7).
    pub fn report(&self) -> DriverHealth {
        let s = &self.shared.stats;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let last = s.last_write_ns.load(Ordering::Relaxed);
        DriverHealth {
            kind: kind::RECORDER,
            index: 0,
            frames_good: get(&s.written),
            bad_frame: get(&s.not_encodable),
            device_errors: get(&s.disk_errors),
            gaps: get(&s.dropped_disk),
            resyncs: get(&s.files_opened),
            rejected: get(&s.files_removed),
            queued: get(&s.handed),
            queue_dropped: get(&s.queue_full),
            last_data_age_ns: if last == 0 {
                -1
            } else {
                (super::estimator_thread::wall_ns() - last).max(0)
            },
            ..DriverHealth::default()
        }
    }
}

impl Drop for RecordTap {
    fn drop(&mut self) {
        self.shared.closed.store(true, Ordering::Release);
    }
}

/// The recorder: the tap for the estimator thread, and the thread body.
pub fn recorder(
    cfg: &RecordConfig,
    dir: PathBuf,
    storage: Box<dyn Storage>,
) -> (
    RecordTap,
    impl FnOnce() -> RecorderStatsOwned + Send + 'static,
) {
    let shared = Arc::new(Shared {
        ring: ArrayQueue::new(QUEUE),
        queued_bytes: AtomicUsize::new(0),
        closed: AtomicBool::new(false),
        stats: RecorderStats::default(),
    });
    let tap = RecordTap {
        shared: Arc::clone(&shared),
    };
    let cfg = cfg.clone();
    let body = move || {
        let mut w = Writer {
            cfg,
            dir,
            storage,
            stats: &shared.stats,
            current: None,
            retry_at: None,
            last_t: TimeNs::MIN,
        };
        loop {
            let closed = shared.closed.load(Ordering::Acquire);
            let mut any = false;
            while let Some(m) = shared.ring.pop() {
                shared
                    .queued_bytes
                    .fetch_sub(heap_bytes(&m), Ordering::Relaxed);
                w.write(&m);
                any = true;
            }
            if closed && shared.ring.is_empty() {
                break;
            }
            if !any {
                w.sync_if_due();
                std::thread::sleep(POLL);
            }
        }
        w.close();
        RecorderStatsOwned::of(&shared.stats)
    };
    (tap, body)
}

/// A copy of the counters at the end of the run.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecorderStatsOwned {
    pub handed: u64,
    pub queue_full: u64,
    pub written: u64,
    pub disk_errors: u64,
    pub dropped_disk: u64,
    pub not_encodable: u64,
    pub files_opened: u64,
    pub files_removed: u64,
}

impl RecorderStatsOwned {
    fn of(s: &RecorderStats) -> Self {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        Self {
            handed: g(&s.handed),
            queue_full: g(&s.queue_full),
            written: g(&s.written),
            disk_errors: g(&s.disk_errors),
            dropped_disk: g(&s.dropped_disk),
            not_encodable: g(&s.not_encodable),
            files_opened: g(&s.files_opened),
            files_removed: g(&s.files_removed),
        }
    }
}

/// The `mcap` writer's sink: the file's [`Durable`], shared with the recorder, which reads its
/// size and its failure.
struct SinkHandle(Rc<RefCell<Durable>>);
impl std::io::Write for SinkHandle {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.borrow_mut().write(b)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.borrow_mut().flush()
    }
}

struct Current {
    log: LogWriter<mcap::write::NoSeek<SinkHandle>>,
    sink: Rc<RefCell<Durable>>,
    path: PathBuf,
    first_t: TimeNs,
}

struct Writer<'a> {
    cfg: RecordConfig,
    dir: PathBuf,
    storage: Box<dyn Storage>,
    stats: &'a RecorderStats,
    current: Option<Current>,
    /// After a failure: no file before this measurement time.
    retry_at: Option<TimeNs>,
    /// The newest measurement time seen.
    last_t: TimeNs,
}

impl Writer<'_> {
    fn write(&mut self, m: &Measurement) {
        let t = m.time();
        self.last_t = self.last_t.max(t);
        if let Some(c) = &self.current
            && (c.sink.borrow().len >= self.cfg.max_file_bytes()
                || t.saturating_sub(c.first_t) >= self.cfg.max_file_ns())
        {
            self.close();
        }
        if self.current.is_none() {
            if self.retry_at.is_some_and(|r| t < r) {
                self.stats.dropped_disk.fetch_add(1, Ordering::Relaxed);
                return;
            }
            if let Err(e) = self.open(t) {
                self.fail(&e, t);
                self.stats.dropped_disk.fetch_add(1, Ordering::Relaxed);
                return;
            }
        }
        let Some(c) = self.current.as_mut() else {
            return;
        };
        let written = c.log.write(m);
        let disk_failed = c.sink.borrow().failed;
        let error = match written {
            Ok(()) => {
                self.stats.written.fetch_add(1, Ordering::Relaxed);
                self.stats
                    .last_write_ns
                    .store(super::estimator_thread::wall_ns(), Ordering::Relaxed);
                let due = c.sink.borrow().sync_due();
                if due { c.log.flush().err() } else { None }
            }
            Err(e) if disk_failed => {
                self.stats.dropped_disk.fetch_add(1, Ordering::Relaxed);
                Some(e)
            }
            Err(e) => {
                // Nothing reached the file: the message did not encode.
                if self.stats.not_encodable.fetch_add(1, Ordering::Relaxed) == 0 {
                    tracing::warn!("record: {e:#} (not recorded; counted from now on)");
                }
                None
            }
        };
        if let Some(e) = error {
            self.fail(&e, t);
        }
    }

    /// The file's data to the device when a sync is due (the ring is empty meanwhile).
    fn sync_if_due(&mut self) {
        let Some(c) = self.current.as_mut() else {
            return;
        };
        let due = c.sink.borrow().sync_due();
        if due && let Err(e) = c.log.flush() {
            self.fail(&e, self.last_t);
        }
    }

    fn open(&mut self, t: TimeNs) -> anyhow::Result<()> {
        use anyhow::Context;
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("cannot create {}", self.dir.display()))?;
        let removed = files::make_room(
            &self.dir,
            self.cfg.budget_bytes(),
            self.cfg.max_file_bytes(),
        )
        .with_context(|| format!("cannot list {}", self.dir.display()))?;
        self.stats
            .files_removed
            .fetch_add(removed, Ordering::Relaxed);
        // A name taken (a log replayed twice into one directory): the next nanosecond's.
        let mut path = self.dir.join(files::file_name(t));
        for k in 1..1000 {
            if !path.exists() {
                break;
            }
            path = self.dir.join(files::file_name(t.saturating_add(k)));
        }
        let disk = self
            .storage
            .create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let sink = Rc::new(RefCell::new(Durable::new(disk)));
        let log = LogWriter::recording(SinkHandle(Rc::clone(&sink)))
            .with_context(|| format!("cannot start {}", path.display()))?;
        tracing::info!("record: writing {}", path.display());
        self.stats.files_opened.fetch_add(1, Ordering::Relaxed);
        self.retry_at = None;
        self.current = Some(Current {
            log,
            sink,
            path,
            first_t: t,
        });
        Ok(())
    }

    /// A write failed: the file ends where it is (its sink refuses every further byte), a new
    /// one is tried [`RETRY_NS`] later.
    fn fail(&mut self, e: &anyhow::Error, t: TimeNs) {
        self.stats.disk_errors.fetch_add(1, Ordering::Relaxed);
        let path = self
            .current
            .take()
            .map_or_else(|| self.dir.clone(), |c| c.path);
        tracing::error!(
            "record: {e:#}; {} closed, recording again in {} s (navigation goes on)",
            path.display(),
            RETRY_NS / 1_000_000_000
        );
        self.retry_at = Some(t.saturating_add(RETRY_NS));
    }

    /// Summary, footer, sync: a finished file.
    fn close(&mut self) {
        let Some(c) = self.current.take() else {
            return;
        };
        match c.log.finish() {
            Ok(_) => tracing::info!("record: closed {}", c.path.display()),
            Err(e) => {
                self.stats.disk_errors.fetch_add(1, Ordering::Relaxed);
                tracing::error!(
                    "record: {e:#}: {} ends without its summary (readable up to its last \
                     complete message)",
                    c.path.display()
                );
            }
        }
    }
}

/// The recording directory of a config, or an error naming the key.
pub fn directory(cfg: &RecordConfig) -> anyhow::Result<PathBuf> {
    cfg.dir().ok_or_else(|| {
        anyhow::anyhow!("`record.directory` is not set and there is no $STATE_DIRECTORY")
    })
}
