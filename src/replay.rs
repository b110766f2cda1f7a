//! `minenav replay LOG --config C -o OUT [--disable LIST]`: runs the estimator on a recorded
//! log as fast as it can, deterministically (the same log gives the same trajectory bit for
//! bit, on one LiDAR thread or many), and writes into OUT:
//! - `frontend.tum`: the frontend's pose (T_G_I, `odom`) per IMU sample, from the first sample
//!   whose position is known (static-period poses back-filled when the start came later);
//! - `trajectory.tum`: the backend's trajectory, T_map_odom · T_odom_I per IMU sample with the
//!   correction of the final graph (interpolated between its keyframes): the best estimate of
//!   the run (the frontend's where the backend is off);
//! - `published.tum`: what the daemon would have published, with the correction known at the
//!   time (it moves when a target, loop or fix corrects the map);
//! - `keyframes.tum`: the keyframes, optimised (`keyframes_frontend.tum`: as the frontend gave
//!   them); `graph.g2o`: the pose graph; `targets.json`: each target's sightings and its
//!   estimated vs surveyed position;
//! - `degeneracy.jsonl`: one line per LiDAR sweep (points, planes matched, iterations, residual,
//!   the normalised eigenvalues of the LiDAR information and its weak directions);
//! - `timing.json`: median / p99 / count of the per-sweep time, whole and by stage, ms;
//! - `summary.json`: counters of every rejection, where the start position came from;
//! - the global map (`[map] formats`): `map.pcd`, `map.las`, `map.ply`, `trajectory.geojson`,
//!   `targets.geojson`, `map.png`, `map.svg`, and its inputs `keyframes.ply`,
//!   `keyframe_poses.tum`, `map.json` (for `minenav map`); see `map_files`.

use crate::backend::{Backend, BackendInput};
use crate::config::Config;
use crate::estimator::lidar::ScanReport;
use crate::estimator::{Estimator, PoseEstimate, ScanTiming};
use crate::eval::TumWriter;
use crate::log::LogReader;
use crate::map::KeyframeCloud;
use crate::merge::ReorderBuffer;
use anyhow::{Context, Result};
use std::path::PathBuf;

/// Arguments of `minenav replay`.
#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// The sensor log (MCAP, docs/formats.md).
    pub log: PathBuf,
    /// Estimator configuration (TOML).
    #[arg(long)]
    pub config: PathBuf,
    /// Output directory.
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// Parts to switch off, comma-separated: earth-rate, wheels, nonholonomic, zupt, lidar,
    /// targets, loops, gnss.
    #[arg(long, value_delimiter = ',')]
    pub disable: Vec<String>,
    /// Localize on the saved map in DIR (a replay's output directory or a daemon's state
    /// directory) instead of mapping: `[mode] kind = "localize"`, `map = DIR`.
    #[arg(long, value_name = "DIR")]
    pub localize: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    #[command(flatten)]
    pub view: ReplayViewArgs,
}

/// The live view of a replay (`runtime::view`).
#[derive(clap::Args, Debug, Default, Clone)]
pub struct ReplayViewArgs {
    /// Serve the live view (`[view] bind`, `port`; docs/formats.md) while replaying: waits for
    /// a Foxglove client to subscribe, then replays as fast as it can.
    #[arg(long)]
    pub view: bool,
    /// Record the live view's channels into this MCAP file (Foxglove opens it offline).
    #[arg(long, value_name = "FILE")]
    pub record_view: Option<PathBuf>,
}

/// Messages are merged by measurement time; a producer may write them slightly out of order
/// (e.g. a LiDAR scan after the IMU samples taken during its sweep), so a window this long is
/// held back and sorted.
const REORDER_WINDOW_NS: i64 = 500_000_000;

pub fn run(args: &ReplayArgs) -> Result<()> {
    let mut cfg = Config::load(&args.config)?;
    for part in &args.disable {
        cfg.enable.disable(part)?;
    }
    if let Some(dir) = &args.localize {
        cfg.mode.kind = crate::localize::ModeKind::Localize;
        cfg.mode.map = Some(dir.clone());
    }
    if cfg.mode.localizes() {
        // The saved map is not changed, so there is no map to write.
        cfg.map.formats.clear();
    }
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("cannot create {}", args.output.display()))?;
    let reader = LogReader::open(&args.log)?;
    let summary = reader.summary().ok();
    let total = summary.as_ref().map_or(0, |s| s.message_count);
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(total)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "replay {bar:40} {pos}/{len} messages, {elapsed} ({eta} left)",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut estimator = Estimator::new(&cfg)?;
    estimator.collect_scan_reports(true);
    // The live view, lossless here (the replay waits for it), on the backend's corrections.
    let view_cell = std::sync::Arc::new(crate::runtime::backend::MapOdomCell::default());
    let (tap, view) = if args.view.view || args.view.record_view.is_some() {
        let opts = crate::runtime::view::ViewOptions {
            serve: args.view.view,
            record: args.view.record_view.as_deref(),
            lossless: true,
            strict: true,
        };
        let (tap, view) = crate::runtime::view::start(&cfg, &opts, view_cell.clone())?;
        if let Some(a) = view.addr {
            eprintln!("replay: view on ws://{a}: waiting for a Foxglove client to subscribe");
            view.wait_for_subscriber();
        }
        (Some(tap), Some(view))
    } else {
        (None, None)
    };
    let tap = std::cell::RefCell::new(tap);
    let mut view_health = crate::runtime::payload::HealthPayload::default();
    let mut next_health_t = i64::MIN;
    let last_status = std::cell::Cell::new(0u32);
    // The backend runs on this thread, on each keyframe as the estimator gives it: the same
    // inputs in the same order as live, deterministically.
    let inputs = std::sync::Arc::new(std::sync::Mutex::new(Vec::<BackendInput>::new()));
    {
        let inputs = inputs.clone();
        estimator.set_backend_sink(Box::new(move |i: BackendInput| {
            if let Ok(mut v) = inputs.lock() {
                v.push(i);
            }
        }));
    }
    let mut backend = cfg
        .runs_backend()
        .then(|| crate::runtime::backend::backend_of(&cfg))
        .transpose()?;
    let mut keyframes_frontend: Vec<(i64, nalgebra::Isometry3<f64>)> = Vec::new();
    let mut frontend = TumWriter::create(args.output.join("frontend.tum"))?;
    let mut published = TumWriter::create(args.output.join("published.tum"))?;
    let write_error: std::cell::RefCell<Option<anyhow::Error>> = std::cell::RefCell::new(None);
    let t_map_odom = std::cell::Cell::new(nalgebra::Isometry3::identity());
    let frontend_poses = std::cell::RefCell::new(Vec::<(i64, nalgebra::Isometry3<f64>)>::new());
    let mut emit = |e: &PoseEstimate| {
        frontend_poses.borrow_mut().push((e.t, e.pose));
        if let Some(v) = tap.borrow_mut().as_mut() {
            v.replay_pose(e.t, &(t_map_odom.get() * e.pose), e.status);
        }
        last_status.set(e.status);
        let mut slot = write_error.borrow_mut();
        if slot.is_none()
            && let Err(err) = frontend
                .write(e.t, &e.pose)
                .and_then(|()| published.write(e.t, &(t_map_odom.get() * e.pose)))
        {
            *slot = Some(err);
        }
    };
    // The map's clouds (compact, in I) only when a map is to be written.
    let keep_clouds = !cfg.map.formats.is_empty();
    let mut keyframe_clouds = Vec::new();
    let mut to_backend = |backend: &mut Option<Backend>| {
        let taken = inputs
            .lock()
            .map(|mut v| std::mem::take(&mut *v))
            .unwrap_or_default();
        for i in &taken {
            if let BackendInput::Keyframe(k) = i {
                keyframes_frontend.push((k.t, k.t_odom_body));
                keyframe_clouds
                    .push(keep_clouds.then(|| KeyframeCloud::new(k.t, &k.points, &k.intensities)));
            }
            if let Some(b) = backend.as_mut()
                && let Some(c) = b.handle(i)
            {
                t_map_odom.set(c.t_map_odom);
                view_cell.set(c);
            }
        }
    };
    // Capacity: far more than the window holds at any sensor rate; an overflow releases early.
    let mut merge = ReorderBuffer::with_capacity(1 << 16);
    let mut late = 0u64;
    let mut messages = reader.messages()?;
    let mut memory = MemoryTrace::default();
    // A daemon recording is in the order its estimator consumed the measurements: fed as it
    // is, the estimator sees what it saw live (the same trajectory, bit for bit).
    let consumed_order = reader.in_consumption_order();
    // One measurement: the estimator, the backend's share of it, the view's.
    let mut step = |m: &crate::sensors::Measurement,
                    estimator: &mut Estimator,
                    backend: &mut Option<Backend>| {
        estimator.handle(m, &mut emit);
        to_backend(backend);
        view_after(
            &tap,
            estimator,
            m,
            &mut view_health,
            &mut next_health_t,
            last_status.get(),
        );
    };
    // A log cut short (a recorder that lost power) is replayed up to its damage.
    let mut damaged: Option<String> = None;
    for item in messages.by_ref() {
        let msg = match item {
            Ok(m) => m,
            Err(e) => {
                tracing::warn!("{e:#}: replaying the messages before it");
                damaged = Some(format!("{e:#}"));
                break;
            }
        };
        bar.inc(1);
        let t = msg.measurement.time();
        memory.sample(t);
        if consumed_order {
            step(&msg.measurement, &mut estimator, &mut backend);
            if write_error.borrow().is_some() {
                break;
            }
            continue;
        }
        if merge.is_late(t) {
            late += 1; // older than what the estimator has already seen: cannot be used
            continue;
        }
        if let Some(early) = merge.push(msg.measurement) {
            step(&early, &mut estimator, &mut backend);
        }
        while let Some(m) = merge.pop_until(merge.newest().saturating_sub(REORDER_WINDOW_NS)) {
            step(&m, &mut estimator, &mut backend);
        }
        if write_error.borrow().is_some() {
            break;
        }
    }
    while let Some(m) = merge.pop_any() {
        step(&m, &mut estimator, &mut backend);
    }
    bar.finish_and_clear();
    drop(step);
    drop(emit);
    drop(to_backend);
    // The view sends what is queued, closes the recording and stops serving.
    drop(tap);
    if let Some(v) = view {
        let errors = v.shared.errors.load(std::sync::atomic::Ordering::Relaxed);
        let shared = std::sync::Arc::clone(&v.shared);
        v.finish();
        let n = |c: &std::sync::atomic::AtomicU64| c.load(std::sync::atomic::Ordering::Relaxed);
        eprintln!(
            "replay: view: {} events queued ({} dropped), {} messages logged",
            n(&shared.queued),
            n(&shared.dropped),
            n(&shared.sent)
        );
        anyhow::ensure!(
            errors == 0,
            "the live view failed ({errors} errors, logged above)"
        );
    }
    if let Some(e) = write_error.into_inner() {
        return Err(e.context("cannot write the trajectory"));
    }
    let poses = published.count();
    published.finish()?;
    frontend.finish()?;
    let reports = estimator.take_scan_reports();
    write_scan_reports(&args.output, &reports)?;
    // The final graph, and the trajectory under its corrections.
    let optimised = match backend.as_mut() {
        Some(b) => {
            b.finish();
            b.keyframe_poses()
        }
        None => Vec::new(),
    };
    let frontend_poses = frontend_poses.into_inner();
    let mut tum = TumWriter::create(args.output.join("trajectory.tum"))?;
    let corrections = crate::backend::CorrectionTrack::new(&optimised);
    for (t, pose) in &frontend_poses {
        tum.write(*t, &(corrections.at(*t) * pose))?;
    }
    tum.finish()?;
    drop(frontend_poses);
    let mut kf = TumWriter::create(args.output.join("keyframes.tum"))?;
    for (t, x, _) in &optimised {
        kf.write(*t, x)?;
    }
    if optimised.is_empty() {
        for (t, pose) in &keyframes_frontend {
            kf.write(*t, pose)?;
        }
    }
    kf.finish()?;
    let mut kf = TumWriter::create(args.output.join("keyframes_frontend.tum"))?;
    for (t, pose) in &keyframes_frontend {
        kf.write(*t, pose)?;
    }
    kf.finish()?;
    let backend_report = match &backend {
        Some(b) => {
            let path = args.output.join("graph.g2o");
            std::fs::write(&path, b.to_g2o())
                .with_context(|| format!("cannot write {}", path.display()))?;
            let path = args.output.join("targets.json");
            std::fs::write(
                &path,
                serde_json::to_string_pretty(&b.target_reports())? + "\n",
            )
            .with_context(|| format!("cannot write {}", path.display()))?;
            let mut ms: Vec<f64> = b.update_seconds().iter().map(|s| s * 1e3).collect();
            ms.sort_by(f64::total_cmp);
            let pick = |q: f64| {
                if ms.is_empty() {
                    0.0
                } else {
                    ms[((ms.len() - 1) as f64 * q).round() as usize]
                }
            };
            serde_json::json!({
                "counters": b.counters(),
                "update_ms": {"median": pick(0.5), "p99": pick(0.99), "max": pick(1.0), "count": ms.len()},
                "graph": {"nodes": b.graph().len(), "factors": b.graph().factors().len(), "error": b.graph().error()},
            })
        }
        None => serde_json::Value::Null,
    };
    // The global map, under the backend's keyframe poses (the frontend's where it is off).
    let (mut clouds, mut kf_poses, mut map_points_dropped) = (Vec::new(), Vec::new(), 0);
    for ((t, pose), cloud) in keyframes_frontend.iter().zip(keyframe_clouds) {
        if let Some((cloud, dropped)) = cloud {
            clouds.push(cloud);
            kf_poses.push(corrections.at(*t) * pose);
            map_points_dropped += dropped;
        }
    }
    let targets = match &backend {
        Some(b) => b
            .target_reports()
            .into_iter()
            .filter_map(|t| {
                // A surveyed target is where the survey says (the datum the map is tied to);
                // an unsurveyed one where the backend estimated it.
                let (p, source) = match (t.surveyed_g, t.estimated_g) {
                    (Some(q), _) => (q, crate::map::TargetSource::Surveyed),
                    (None, Some(e)) => (e, crate::map::TargetSource::Estimated),
                    (None, None) => return None,
                };
                Some(crate::map::MapTarget {
                    id: t.id,
                    p_g: p,
                    source,
                })
            })
            .collect(),
        None => crate::map_files::surveyed_targets(&cfg),
    };
    let map = crate::map_files::write_run(
        &args.output,
        clouds,
        &kf_poses,
        &targets,
        &cfg.origin_geodetic(),
        &cfg.map,
    )?;
    memory.sample_now();
    let counters = estimator.counters();
    let stats = messages.stats();
    let report = serde_json::json!({
        "aligned": estimator.is_aligned(),
        "poses": poses,
        "messages_too_late": late,
        "consumed_order": consumed_order,
        "damaged": damaged,
        "counters": counters,
        "start_position": estimator.start_report(),
        "topics": stats.topics.iter().map(|(k, v)| (k.clone(), serde_json::json!({"decoded": v.decoded, "failed": v.failed, "skipped": v.skipped}))).collect::<serde_json::Map<_, _>>(),
        "disabled": args.disable,
        "memory": memory.report(),
        "backend": backend_report,
        "map": {
            "points": map.summary.as_ref().map_or(0, |m| m.points),
            "keyframes": map.summary.as_ref().map_or(0, |m| m.keyframes),
            "points_dropped_out_of_range": map_points_dropped,
            "build_s": map.build_s,
            "write_s": map.write_s,
            "heap_mb": map.map_mb,
            "files": map.files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
        },
    });
    let path = args.output.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    eprintln!(
        "replay: {poses} poses → {}; aligned: {}; wheel updates {} (rejected: {} gate, {} jump); ZUPT {}; LiDAR sweeps {} ({} registered, {} degenerate); resets {}",
        args.output.join("trajectory.tum").display(),
        estimator.is_aligned(),
        counters.wheel_updates,
        counters.wheel_rejected_gate,
        counters.wheel_rejected_jump,
        counters.zupt_updates,
        counters.lidar.sweeps,
        counters.lidar.updates,
        counters.lidar.sweeps_degenerate,
        counters.filter_resets
    );
    if let Some(l) = &counters.localize {
        eprintln!(
            "replay: localized on the saved map: {} sweeps locked, {} not matching it; lost {} times, regained {}; the map explained {:.0} % of a sweep's returns on average (least {:.0} %)",
            l.sweeps_locked,
            l.sweeps_mismatch,
            l.unlocks,
            l.relocks,
            100.0 * l.match_fraction_mean,
            100.0 * l.match_fraction_min
        );
    }
    if let Some(m) = &map.summary {
        eprintln!(
            "replay: map {} points from {} keyframes ({:.2} s to build) → {}",
            m.points,
            m.keyframes,
            map.build_s,
            map.files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(())
}

/// After each measurement, the view's share of a replay: the sweep it may have finished, the
/// local map when due, GNSS fixes, and a health report per second of log time.
fn view_after(
    tap: &std::cell::RefCell<Option<crate::runtime::view::ViewTap>>,
    estimator: &mut Estimator,
    m: &crate::sensors::Measurement,
    h: &mut crate::runtime::payload::HealthPayload,
    next_health_t: &mut i64,
    status: u32,
) {
    let mut tap = tap.borrow_mut();
    let Some(v) = tap.as_mut() else { return };
    let t = m.time();
    if let crate::sensors::Measurement::Gnss(g) = m {
        v.gnss(g);
    }
    v.after_imu(estimator, t);
    if t >= *next_health_t {
        *next_health_t = t.saturating_add(1_000_000_000);
        h.seq += 1;
        h.t_ns = t;
        h.status = status;
        h.set_counters(&estimator.counters());
        h.drivers[0] = v.report();
        h.driver_count = 1;
        v.health(h);
    }
}

/// `degeneracy.jsonl` (a line per sweep) and `timing.json` (median / p99 / count per stage, ms).
fn write_scan_reports(dir: &std::path::Path, reports: &[ScanReport]) -> Result<()> {
    use std::io::Write;
    let path = dir.join("degeneracy.jsonl");
    let file = std::fs::File::create(&path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    for r in reports {
        serde_json::to_writer(&mut w, r)?;
        w.write_all(b"\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    w.flush()
        .with_context(|| format!("cannot write {}", path.display()))?;
    let stage = |f: &dyn Fn(&ScanTiming) -> f64| {
        let mut v: Vec<f64> = reports.iter().map(|r| f(&r.timing) * 1e3).collect();
        v.sort_by(f64::total_cmp);
        let pick = |q: f64| {
            if v.is_empty() {
                0.0
            } else {
                v[((v.len() - 1) as f64 * q).round() as usize]
            }
        };
        serde_json::json!({"median_ms": pick(0.5), "p99_ms": pick(0.99), "count": v.len()})
    };
    let timing = serde_json::json!({
        "scan": stage(&|t| t.total()),
        "preprocess": stage(&|t| t.preprocess),
        "deskew": stage(&|t| t.deskew),
        "register": stage(&|t| t.register),
        "map": stage(&|t| t.map),
        "scan_thread_cpu": stage(&|t| t.thread_cpu),
    });
    let path = dir.join("timing.json");
    std::fs::write(&path, serde_json::to_string_pretty(&timing)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// The process's own (anonymous) memory over the log: the memory-mapped log counts in RSS but
/// is not ours. Sampled every 10 s of log time from /proc/self/status (Linux; elsewhere empty).
#[derive(Default)]
struct MemoryTrace {
    next_t: Option<i64>,
    samples: Vec<(f64, f64)>,
    first_t: Option<i64>,
}

impl MemoryTrace {
    fn sample(&mut self, t: i64) {
        let first = *self.first_t.get_or_insert(t);
        if self.next_t.is_some_and(|n| t < n) {
            return;
        }
        self.next_t = Some(t + 10_000_000_000);
        if let Some(mb) = anon_rss_mb() {
            self.samples.push(((t - first) as f64 * 1e-9, mb));
        }
    }

    /// A sample now, whatever the log time (after the map is built).
    fn sample_now(&mut self) {
        if let Some(mb) = anon_rss_mb() {
            let t = self.samples.last().map_or(0.0, |s| s.0);
            self.samples.push((t, mb));
        }
    }

    fn report(&self) -> serde_json::Value {
        let peak = self.samples.iter().map(|s| s.1).fold(0.0, f64::max);
        serde_json::json!({
            "peak_anon_rss_mb": peak,
            "anon_rss_mb_every_10_s": self.samples.iter().map(|s| (s.1 * 10.0).round() / 10.0).collect::<Vec<_>>(),
        })
    }
}

fn anon_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("RssAnon:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
