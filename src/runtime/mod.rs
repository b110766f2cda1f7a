//! The daemon's runtime (docs/architecture.md): one thread per driver, the estimator thread,
//! (later) the backend thread, bounded lock-free queues between them, the pose published over
//! iceoryx2, systemd told how it goes.
//!
//! ```text
//!  driver threads ──queue──▶ estimator thread ──▶ iceoryx2 pose / health / event
//!  (or the replay feed)       merge + estimator ──keyframes──▶ backend (seam)
//!                                  ▲ T_map_odom cell ◀────────── backend (seam)
//! ```

pub mod backend;
pub mod estimator_thread;
pub mod live;
pub mod map_store;
pub mod payload;
pub mod published;
pub mod publisher;
pub mod queue;
pub mod recorder;
pub mod replay_feed;
pub mod state_file;
pub mod systemd;
pub mod view;

use crate::config::Config;
use crate::estimator::Estimator;
use anyhow::{Context, Result, anyhow};
use backend::{KeyframeQueue, MapOdomCell};
use estimator_thread::{DriverLink, EstimatorLoop, PoseSink, Progress};
use minenav_drivers::health::Health;
use payload::{HealthPayload, PosePayload, kind};
use queue::{Overflow, Receiver, Sender, Wake};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Queue lengths: ~1 s of IMU at 1 kHz, a few scans per LiDAR.
pub const IMU_QUEUE: usize = 1024;
pub const SMALL_QUEUE: usize = 256;
pub const LIDAR_QUEUE: usize = 4;

/// Where the measurements come from.
#[derive(Clone, Debug)]
pub enum Input {
    /// The devices of the config file.
    Live,
    /// A recorded log, played at `speed` × real time.
    Replay { log: PathBuf, speed: f64 },
}

/// How the runtime ended.
#[derive(Debug)]
pub struct RunReport {
    pub poses: u64,
    pub aligned: bool,
    pub counters: crate::estimator::Counters,
    pub publish_failures: u64,
    /// Backend inputs (keyframes, tags, fixes) queued for the backend, and refused by its full
    /// queue.
    pub keyframes: u64,
    pub keyframes_refused: u64,
    /// The backend's counters, when it ran.
    pub backend: Option<crate::backend::BackendCounters>,
    /// Navigation went on from the state saved before a restart.
    pub resumed: bool,
    /// The recorder's counters, when it ran (`[record]`).
    pub recorder: Option<recorder::RecorderStatsOwned>,
}

/// Handles shared between the runtime's threads.
pub struct Wiring {
    pub wake: Arc<Wake>,
    pub stop: Arc<AtomicBool>,
    pub cell: Arc<MapOdomCell>,
    pub keyframes: Arc<KeyframeQueue>,
    pub progress: Arc<Progress>,
    /// Random per start: in every payload, so a consumer tells a restart from a `seq` wrap.
    pub instance_id: u64,
    /// Where the estimator thread leaves the navigation state for the state writer (live
    /// runs with a state file only).
    pub state: Option<state_file::Slot>,
    /// Record the live view's channels into this MCAP file (`--record-view`).
    pub record_view: Option<PathBuf>,
}

/// A random non-zero id (getrandom(2); the clock and pid if the kernel has no entropy yet).
fn new_instance_id() -> u64 {
    let mut b = [0u8; 8];
    // SAFETY: writes at most 8 bytes into `b`.
    let n = unsafe { libc::getrandom(b.as_mut_ptr().cast(), b.len(), libc::GRND_NONBLOCK) };
    let id = if n == 8 {
        u64::from_ne_bytes(b)
    } else {
        (estimator_thread::wall_ns() as u64).rotate_left(17) ^ u64::from(std::process::id())
    };
    id.max(1)
}

impl Wiring {
    pub fn new(stop: Arc<AtomicBool>) -> Self {
        Self {
            instance_id: new_instance_id(),
            state: None,
            record_view: None,
            wake: Wake::new(),
            stop,
            cell: Arc::new(MapOdomCell::default()),
            keyframes: KeyframeQueue::new(64),
            progress: Arc::new(Progress::default()),
        }
    }

    /// A queue for one driver: the driver's end, and the estimator thread's link.
    pub fn link(&self, name: &str, kind: u32, index: u32) -> (Sender, Arc<Health>, DriverLink) {
        let (capacity, overflow, stale) = match kind {
            kind::IMU => (IMU_QUEUE, Overflow::Wait, Duration::from_millis(200)),
            kind::LIDAR => (LIDAR_QUEUE, Overflow::DropOldest, Duration::from_secs(1)),
            kind::WHEEL => (SMALL_QUEUE, Overflow::Wait, Duration::from_secs(1)),
            // Tags are heard only near targets, GNSS only on the surface: minutes are normal.
            _ => (SMALL_QUEUE, Overflow::Wait, Duration::from_secs(600)),
        };
        let (tx, rx): (Sender, Receiver) =
            queue::channel(name, capacity, overflow, &self.wake, &self.stop);
        let health = Arc::new(Health::new());
        let link = DriverLink::new(rx, kind, index, Arc::clone(&health), stale);
        (tx, health, link)
    }
}

/// The iceoryx2 publisher as the estimator thread's sink.
struct IceoryxSink(publisher::PosePublisher);
impl PoseSink for IceoryxSink {
    fn pose(&mut self, p: &PosePayload) {
        self.0.pose(p);
    }
    fn health(&mut self, h: &HealthPayload) {
        self.0.health(h);
    }
}

/// Runs the daemon until the input ends (replay) or `stop` is set (a signal).
pub fn run(
    cfg: &Config,
    input: &Input,
    stop: Arc<AtomicBool>,
    record_view: Option<PathBuf>,
) -> Result<RunReport> {
    let mut wiring = Wiring::new(stop);
    wiring.record_view = record_view;
    // A replay saves and resumes a state (and the map beside it) only where the config names
    // the file: a test of a restart, never a replay under the unit's $STATE_DIRECTORY.
    let replay_with_state = cfg.daemon.state_file.is_some();
    if (matches!(input, Input::Live) || replay_with_state) && state_file::path(cfg).is_some() {
        wiring.state = Some(Arc::default());
    }
    run_with(cfg, input, &wiring)
}

/// [`run`] on given handles: whoever holds `wiring` sees the keyframe queue (the backend's
/// end), the correction cell and the progress while it runs.
pub fn run_with(cfg: &Config, input: &Input, wiring: &Wiring) -> Result<RunReport> {
    let imu_link;
    let mut others = Vec::new();
    let mut feeders: Vec<live::Driver> = Vec::new();
    // A restart within `daemon.resume_max_age_s` navigates on from the saved state.
    let state_path = wiring.state.as_ref().and(state_file::path(cfg));
    let saved = match state_path.as_ref().map(|p| state_file::read(p, cfg)) {
        Some(Ok(r)) => r,
        Some(Err(e)) => {
            tracing::warn!("{e:#}: not resumed, aligning afresh");
            None
        }
        None => None,
    };
    let resumed = saved.is_some();
    match input {
        Input::Replay { log, speed } => {
            anyhow::ensure!(
                speed.is_finite() && *speed > 0.0,
                "--speed must be a positive number, got {speed}"
            );
            // A log that cannot be read fails the run here, with a non-zero exit, instead of
            // ending it quietly on the feeder thread.
            crate::log::LogReader::open(log)
                .and_then(|r| r.messages().map(|_| ()))
                .with_context(|| format!("--replay {}", log.display()))?;
            let (imu_tx, imu_h, l) = wiring.link("imu", kind::IMU, 0);
            imu_link = l;
            let mut mk = |name: &str, k: u32, i: u32| {
                let (tx, h, l) = wiring.link(name, k, i);
                others.push(l);
                (tx, h)
            };
            let wheel = mk("wheel", kind::WHEEL, 0);
            let beacon = mk("uwb", kind::UWB, 0);
            let gnss = mk("gnss", kind::GNSS, 0);
            let lidars = cfg
                .lidars
                .iter()
                .enumerate()
                .map(|(i, l)| {
                    let (tx, h) = mk(&format!("lidar/{}", l.name), kind::LIDAR, i as u32);
                    (l.name.clone(), tx, h)
                })
                .collect();
            let q = replay_feed::ReplayQueues {
                imu: (imu_tx, imu_h),
                wheel,
                beacon,
                gnss,
                lidars,
            };
            let (log, speed) = (log.clone(), *speed);
            // A replay resumed from a state goes on from the state's time, as the sensors of
            // a restarted vehicle do: the log before it is what the state already holds.
            let from = saved.as_ref().map(|r| r.t);
            feeders.push((
                "replay".into(),
                Box::new(move || replay_feed::feed(&log, speed, from, q)),
            ));
        }
        Input::Live => {
            let plan = live::plan(cfg, wiring)?;
            imu_link = plan.imu;
            others = plan.others;
            feeders = plan.drivers;
        }
    }
    let mut estimator = Estimator::new(cfg)?;
    if let Some(r) = saved {
        estimator.resume_from(r);
    }
    // The backend thread: keyframes in, corrections out, never in the estimator's way. It
    // stops only once the estimator thread has ended (its own flag), after taking every input
    // left in the queue: a SIGTERM loses no keyframe.
    let backend_stop = Arc::new(AtomicBool::new(false));
    let backend_thread = if cfg.runs_backend() {
        let mut b = backend::backend_of(cfg)?;
        // The map in the state directory: restored when the navigation resumes, appended to.
        let store = state_path.as_ref().and_then(|p| {
            let o = [
                cfg.origin.latitude_deg,
                cfg.origin.longitude_deg,
                cfg.origin.height_m,
            ];
            map_store::restore::open(
                &map_store::restore::dir_beside(p),
                o,
                resumed,
                &mut b,
                &wiring.cell,
            )
            .map(|s| s.0)
        });
        let (q, cell, stop) = (
            Arc::clone(&wiring.keyframes),
            Arc::clone(&wiring.cell),
            Arc::clone(&backend_stop),
        );
        let status = Arc::new(backend::BackendStatus::default());
        Some(
            std::thread::Builder::new()
                .name("backend".into())
                .spawn(move || backend::run_backend(b, q, cell, status, stop, store))
                .context("spawning the backend thread")?,
        )
    } else {
        None
    };
    let frame = crate::earth::EnuFrame::new(cfg.origin_geodetic());
    let prefix = cfg.daemon.service_prefix.clone();
    let iox_config = cfg.daemon.iceoryx2_config.clone();
    let mut looper = EstimatorLoop::new(estimator, frame, imu_link, others, wiring);
    // The live view: its own thread; the estimator only copies into its queue.
    let view = if cfg.view.enabled || wiring.record_view.is_some() {
        let opts = view::ViewOptions {
            serve: cfg.view.enabled,
            record: wiring.record_view.as_deref(),
            ..Default::default()
        };
        let (tap, v) = view::start(cfg, &opts, Arc::clone(&wiring.cell))?;
        looper = looper.with_view(tap);
        Some(v)
    } else {
        None
    };
    // The recorder: what the estimator consumed, in that order, on a thread of its own.
    let recorder_thread = if cfg.record.enabled {
        let dir = recorder::directory(&cfg.record)?;
        let (tap, body) = recorder::recorder(&cfg.record, dir, Box::new(recorder::files::Files));
        looper.record_into(tap);
        Some(
            std::thread::Builder::new()
                .name("recorder".into())
                .spawn(body)
                .context("spawning the recorder thread")?,
        )
    } else {
        None
    };
    // The publisher's ports live on the estimator thread; it says whether it could create them
    // before any driver starts (a second daemon is refused here).
    let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel::<Result<()>>(1);
    let wake = Arc::clone(&wiring.wake);
    let estimator_thread: JoinHandle<Result<(Estimator, u64)>> = std::thread::Builder::new()
        .name("estimator".into())
        .spawn(move || {
            let mut sink = match publisher::PosePublisher::create(&prefix, iox_config.as_deref()) {
                Ok(p) => {
                    let _ = ready_tx.send(Ok(()));
                    IceoryxSink(p)
                }
                Err(e) => {
                    let msg = format!("{e:#}");
                    let _ = ready_tx.send(Err(e));
                    return Err(anyhow!(msg));
                }
            };
            let est = looper.run(&mut sink, &wake);
            Ok((est, sink.0.send_failures))
        })
        .context("spawning the estimator thread")?;
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            let _ = estimator_thread.join();
            stop_backend(&backend_stop, backend_thread);
            return Err(e);
        }
        Err(_) => {
            stop_backend(&backend_stop, backend_thread);
            return Err(anyhow!("the estimator thread ended before publishing"));
        }
    }
    let mut threads = Vec::new();
    let writer_stop = Arc::new(AtomicBool::new(false));
    let writer = match (&state_path, &wiring.state) {
        (Some(path), Some(slot)) => {
            let (path, cfg, slot, id) = (
                path.clone(),
                cfg.clone(),
                Arc::clone(slot),
                wiring.instance_id,
            );
            let stop = Arc::clone(&writer_stop);
            Some(
                std::thread::Builder::new()
                    .name("state-writer".into())
                    .spawn(move || state_file::writer(path, cfg, slot, id, stop))
                    .context("spawning the state writer")?,
            )
        }
        _ => None,
    };
    for (name, f) in feeders {
        let label = name.clone();
        let t = std::thread::Builder::new()
            .name(name.clone())
            .spawn(move || {
                // A replay that cannot be read ends the run (its queues close); a live
                // driver retries by itself and returns only on stop.
                if let Err(e) = f() {
                    tracing::error!("{label}: {e:#}");
                }
            })
            .with_context(|| format!("spawning the {name} thread"))?;
        threads.push(t);
    }
    systemd::supervise(
        &wiring.progress,
        &wiring.stop,
        cfg.alignment.static_duration_s,
    );
    wiring.stop.store(true, Ordering::Relaxed);
    for t in threads {
        let _ = t.join();
    }
    let (estimator, publish_failures) = estimator_thread
        .join()
        .map_err(|_| anyhow!("the estimator thread panicked"))??;
    if let Some(v) = view {
        v.finish();
    }
    // The estimator thread has dropped its end: the recorder writes what is left and closes.
    let recorder = match recorder_thread {
        Some(t) => Some(
            t.join()
                .map_err(|_| anyhow!("the recorder thread panicked"))?,
        ),
        None => None,
    };
    backend_stop.store(true, Ordering::Release);
    let backend = match backend_thread {
        Some(t) => Some(
            t.join()
                .map_err(|_| anyhow!("the backend thread panicked"))?
                .counters()
                .clone(),
        ),
        None => None,
    };
    // The last state (the estimator thread left it on its way out) is written before exit.
    writer_stop.store(true, Ordering::Relaxed);
    if let Some(w) = writer {
        let _ = w.join();
    }
    if let (Some(path), Some(slot)) = (&state_path, &wiring.state)
        && let Some(r) = slot.lock().ok().and_then(|mut s| s.take())
    {
        match state_file::write(path, cfg, &r, wiring.instance_id) {
            Ok(()) => tracing::info!("navigation state saved to {}", path.display()),
            Err(e) => tracing::warn!("{e:#}"),
        }
    }
    Ok(RunReport {
        poses: wiring.progress.poses.load(Ordering::Relaxed),
        aligned: estimator.is_aligned(),
        counters: estimator.counters(),
        publish_failures,
        keyframes: wiring.keyframes.accepted.load(Ordering::Relaxed),
        keyframes_refused: wiring.keyframes.refused.load(Ordering::Relaxed),
        backend,
        resumed: estimator.resumed(),
        recorder,
    })
}

/// A run that ends before it started navigating stops the backend thread it spawned.
fn stop_backend(stop: &AtomicBool, thread: Option<JoinHandle<crate::backend::Backend>>) {
    stop.store(true, Ordering::Relaxed);
    if let Some(t) = thread {
        let _ = t.join();
    }
}
