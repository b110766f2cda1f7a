//! The LiDAR in the estimator: scans of the configured LiDARs merge into sweeps, a sweep waits
//! until the IMU has passed its end, and is then deskewed, registered to the local map by the
//! iterated update, and inserted into the map. Keyframes (deskewed points, pose, covariance)
//! go to the backend's sink.
//!
//! A sweep closes when every configured LiDAR has given a scan, when a LiDAR gives its next
//! scan, or when the IMU reaches its end (a LiDAR has stopped). Bad scans are
//! counted and skipped — empty or all-invalid, stamped before the LiDAR's previous scan, too
//! late for the filter — and the filter carries on on INS and wheels; when the map no longer
//! overlaps (after a long outage), the sweep is inserted at the INS pose and the LiDAR takes
//! over again from the next one.

use super::{LOG_LIDAR_ORDER, LOG_LIDAR_UNREGISTERED, Logged};
use crate::config::Config;
use crate::filter::{Eskf, UpdateOutcome};
use crate::ins::NavState;
use crate::lidar::{
    Degeneracy, OdometryConfig, Plane, PointRejections, PointToPlane, PoseHistory, Preprocessor,
    RegistrationStats, SweepPoint, VoxelMap,
};
use crate::sensors::{LidarScan, TimeNs};
use anyhow::Result;
use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion};
use serde::Serialize;
use std::time::Instant;

/// The LiDAR frontend's counters (in the replay's summary).
#[derive(Clone, Debug, Default, Serialize, PartialEq, Eq)]
pub struct LidarCounters {
    pub scans: u64,
    pub scans_empty: u64,
    pub scans_stamp_backwards: u64,
    pub sweeps: u64,
    /// Sweeps replaced by a newer one before the IMU reached their end (IMU stalled).
    pub sweeps_dropped: u64,
    /// Sweeps older than the INS history (the LiDAR's stream lags by seconds): dropped.
    pub sweeps_late: u64,
    pub sweeps_degenerate: u64,
    pub updates: u64,
    /// Sweeps the registration could not use (too few planes): inserted at the INS pose.
    pub updates_failed: u64,
    pub map_reseeds: u64,
    pub keyframes: u64,
    pub points: PointRejections,
}

/// One sweep's report (replay's degeneracy.jsonl).
#[derive(Clone, Debug, Serialize)]
pub struct ScanReport {
    pub t: f64,
    pub points_in: usize,
    pub lidars: u32,
    #[serde(flatten)]
    pub registration: RegistrationStats,
    pub degenerate: bool,
    pub outcome: &'static str,
    #[serde(skip)]
    pub timing: ScanTiming,
}

/// Seconds spent on one sweep, by stage (wall clock), and the estimator thread's CPU time for
/// all of it (what a single-threaded sweep costs whatever else the machine does).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct ScanTiming {
    pub preprocess: f64,
    pub deskew: f64,
    pub register: f64,
    pub map: f64,
    pub thread_cpu: f64,
}

/// CPU time of the calling thread, s (0 where the platform has no such clock).
pub fn thread_cpu_s() -> f64 {
    #[cfg(unix)]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime writes one timespec into the pointer it is given.
        if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
            return ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9;
        }
    }
    0.0
}

impl ScanTiming {
    pub fn total(&self) -> f64 {
        self.preprocess + self.deskew + self.register + self.map
    }
}

/// What the backend takes for one keyframe (the one keyframe type; the runtime's queue carries
/// it to the backend thread).
#[derive(Clone, Debug)]
pub struct Keyframe {
    /// The sweep's end: the instant the points are deskewed to.
    pub t: TimeNs,
    /// Pose of I in G at `t`, the frontend's (REP-105 `odom`).
    pub t_odom_body: Isometry3<f64>,
    /// Covariance of that pose in G, (δp in G [m], δθ in I [rad]): the filter's and the local
    /// map's start offset (`Eskf::pose_covariance`), as published.
    pub covariance: Matrix6<f64>,
    /// The sweep's points after deskewing and downsampling, in I at `t`, m.
    pub points: Vec<[f32; 3]>,
    /// Each point's intensity as its LiDAR reported it (same length and order as `points`).
    pub intensities: Vec<f32>,
}

struct OpenSweep {
    points: Vec<SweepPoint>,
    /// Bit per configured LiDAR that has given its scan.
    lidars: u64,
    start: TimeNs,
    end: TimeNs,
    points_in: usize,
    preprocess_s: f64,
    cpu_s: f64,
}

impl OpenSweep {
    fn new() -> Self {
        Self {
            points: Vec::new(),
            lidars: 0,
            start: 0,
            end: i64::MIN,
            points_in: 0,
            preprocess_s: 0.0,
            cpu_s: 0.0,
        }
    }
    fn clear(&mut self) {
        self.points.clear();
        self.lidars = 0;
        self.end = i64::MIN;
        self.points_in = 0;
        self.preprocess_s = 0.0;
        self.cpu_s = 0.0;
    }
}

pub struct LidarOdometry {
    cfg: OdometryConfig,
    lidars: Vec<(String, Isometry3<f64>)>,
    all_lidars: u64,
    pre: Preprocessor,
    open: OpenSweep,
    ready: OpenSweep,
    has_ready: bool,
    last_scan: Vec<TimeNs>,
    history: PoseHistory,
    map: VoxelMap,
    planes: Vec<Plane>,
    threads: usize,
    /// Time of the last accepted (or map-seeding) sweep.
    last_good: Option<TimeNs>,
    /// Time of the last sweep registered (an accepted update).
    last_registered: Option<TimeNs>,
    degenerate: bool,
    last_keyframe: Option<Isometry3<f64>>,
    keyframe_sink: Option<Box<dyn FnMut(Keyframe) + Send>>,
    collect: bool,
    reports: Vec<ScanReport>,
    counters: LidarCounters,
    started: Option<TimeNs>,
}

impl LidarOdometry {
    pub fn new(cfg: &Config) -> Result<Self> {
        let odo = cfg.lidar_odometry.clone();
        let lidars = cfg
            .lidars
            .iter()
            .map(|l| Ok((l.name.clone(), l.t_i_l()?)))
            .collect::<Result<Vec<_>>>()?;
        anyhow::ensure!(lidars.len() <= 64, "at most 64 LiDARs");
        // The registration's threads: this one and `threads − 1` scoped workers per pass.
        // (A rayon pool's sleeping workers, woken for each ~1 ms pass after the rest of a
        // sweep's 100 ms, often did not join in on this 2-core machine: no faster than one.)
        let threads = match odo.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        // Two seconds of IMU steps (with room for the interpolated stops at measurements).
        let history = PoseHistory::new((cfg.imu.rate_hz * 2.0 * 3.0) as usize + 64);
        Ok(Self {
            all_lidars: if lidars.len() == 64 {
                u64::MAX
            } else {
                (1u64 << lidars.len()) - 1
            },
            last_scan: vec![i64::MIN; lidars.len()],
            lidars,
            pre: Preprocessor::new(&odo),
            open: OpenSweep::new(),
            ready: OpenSweep::new(),
            has_ready: false,
            history,
            map: VoxelMap::new(&odo),
            planes: Vec::new(),
            threads,
            last_good: None,
            last_registered: None,
            degenerate: false,
            last_keyframe: None,
            keyframe_sink: None,
            collect: false,
            reports: Vec::new(),
            counters: LidarCounters::default(),
            started: None,
            cfg: odo,
        })
    }

    pub fn counters(&self) -> &LidarCounters {
        &self.counters
    }

    pub fn set_keyframe_sink(&mut self, sink: Box<dyn FnMut(Keyframe) + Send>) {
        self.keyframe_sink = Some(sink);
    }

    pub fn collect_reports(&mut self, on: bool) {
        self.collect = on;
    }

    pub fn take_reports(&mut self) -> Vec<ScanReport> {
        std::mem::take(&mut self.reports)
    }

    pub fn degenerate(&self) -> bool {
        self.degenerate
    }

    /// Time of the last sweep registered against the map.
    pub fn last_registered(&self) -> Option<TimeNs> {
        self.last_registered
    }

    /// Seconds since the last sweep the LiDAR was used for (since navigation began if none).
    pub fn silent_for(&self, t: TimeNs) -> f64 {
        self.last_good
            .or(self.started)
            .map_or(0.0, |g| (t - g).max(0) as f64 * 1e-9)
    }

    /// Navigation begins at `t`: the INS history starts there.
    pub fn start(&mut self, t: TimeNs) {
        self.history.restart(t);
        self.started = Some(t);
    }

    /// One propagation step of the filter (part of the per-IMU-sample path: no allocation).
    pub fn record_step(&mut self, t: TimeNs, before: &NavState, after: &NavState) {
        self.history.push_step(t, before, after);
    }

    /// End time of the sweep waiting for the filter, if one is.
    pub fn ready_at(&self) -> Option<TimeNs> {
        self.has_ready.then_some(self.ready.end)
    }

    /// Takes a scan in.
    pub fn add_scan(&mut self, scan: &LidarScan, logged: &mut Logged) {
        let Some(k) = self.lidars.iter().position(|(n, _)| *n == scan.sensor) else {
            return;
        };
        self.counters.scans += 1;
        if scan.t <= self.last_scan[k] {
            self.counters.scans_stamp_backwards += 1;
            logged.once(
                LOG_LIDAR_ORDER,
                "LiDAR scan stamped before its predecessor: skipped",
            );
            return;
        }
        if scan.points.is_empty() {
            self.counters.scans_empty += 1;
            return;
        }
        self.last_scan[k] = scan.t;
        if self.open.lidars & (1 << k) != 0 {
            self.close();
        }
        if self.open.lidars == 0 {
            self.pre.begin_sweep();
            self.open.start = scan.t;
        }
        let (started, cpu) = (Instant::now(), thread_cpu_s());
        let t_i_l = self.lidars[k].1;
        let end = self.pre.add_scan(
            scan,
            &t_i_l,
            &mut self.open.points,
            &mut self.counters.points,
        );
        self.open.preprocess_s += started.elapsed().as_secs_f64();
        self.open.cpu_s += thread_cpu_s() - cpu;
        let Some(end) = end else {
            // Nothing usable (all NaN, all out of range): counted, and the LiDAR is not
            // taken to have given its part of the sweep.
            self.counters.scans_empty += 1;
            return;
        };
        self.open.end = self.open.end.max(end);
        self.open.points_in += scan.points.len();
        self.open.lidars |= 1 << k;
        if self.open.lidars == self.all_lidars {
            self.close();
        }
    }

    /// Closes the open sweep once the IMU is past its end by half a sweep (50 ms at least): in
    /// a time-ordered replay every scan of the sweep has arrived long before (scans are stamped
    /// at their start); live, where a scan comes after its sweep, this is how long the other
    /// LiDARs' scans are waited for. A LiDAR still missing then has stopped.
    pub fn close_due(&mut self, imu_t: TimeNs) {
        if self.open.lidars != 0 {
            let grace = ((self.open.end - self.open.start) / 2).max(50_000_000);
            if imu_t >= self.open.end.saturating_add(grace) {
                self.close();
            }
        }
    }

    fn close(&mut self) {
        if self.open.lidars == 0 {
            return;
        }
        if self.has_ready {
            self.counters.sweeps_dropped += 1;
        }
        std::mem::swap(&mut self.open, &mut self.ready);
        self.has_ready = true;
        self.open.clear();
        self.counters.sweeps += 1;
    }

    /// Registers the ready sweep; the filter stands at `filter_t`: at the sweep's end, or —
    /// when the sweep came after its end (live: a scan is sent once swept) — later, and the
    /// points are then moved to the filter's time with the INS's motion since the sweep's end.
    /// A sweep older than the INS history is dropped.
    pub fn process(&mut self, f: &mut Eskf, filter_t: TimeNs, max_iter: u32, logged: &mut Logged) {
        if !self.has_ready {
            return;
        }
        self.has_ready = false;
        let t_end = self.ready.end.max(filter_t);
        if self
            .history
            .span()
            .is_none_or(|(oldest, _)| self.ready.start < oldest)
        {
            self.counters.sweeps_late += 1;
            self.ready.clear();
            return;
        }
        let mut timing = ScanTiming {
            preprocess: self.ready.preprocess_s,
            ..ScanTiming::default()
        };
        let (clock, cpu) = (Instant::now(), thread_cpu_s());
        let mut points = std::mem::take(&mut self.ready.points);
        self.history
            .deskew(t_end, &mut points, &mut self.counters.points);
        timing.deskew = clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        let mut stats = RegistrationStats {
            points: points.len(),
            ..RegistrationStats::default()
        };
        let outcome = if self.map.is_empty() {
            f.start_map();
            "map started"
        } else {
            // The map's rotation error turns about the vehicle (see `filter::state`).
            f.anchor_map_at(&f.x.nav.p.clone());
            self.planes.resize(points.len(), Plane::default());
            let mut model = PointToPlane::new(
                &points,
                &self.map,
                &self.cfg,
                &mut self.planes,
                self.threads,
            );
            let result = f.update(&mut model, max_iter, None);
            stats = model.stats;
            match result {
                UpdateOutcome::Accepted { .. } => {
                    self.counters.updates += 1;
                    self.last_registered = Some(t_end);
                    "updated"
                }
                _ => {
                    self.counters.updates_failed += 1;
                    logged.once(
                        LOG_LIDAR_UNREGISTERED,
                        "LiDAR sweep not registered (too few planes): inserted at the INS pose",
                    );
                    "not registered"
                }
            }
        };
        timing.register = clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        if outcome == "not registered" {
            self.counters.map_reseeds += 1;
        }
        // Into the map's frame (not G): the map stays one rigid body whose error the filter
        // estimates.
        let (r, t) = f.x.map.pose_in_map(&f.x.nav.r, &f.x.nav.p);
        for q in &points {
            self.map.insert(&(r * q.p + t));
        }
        self.map.evict_far(&t);
        timing.map = clock.elapsed().as_secs_f64();
        timing.thread_cpu = self.ready.cpu_s + thread_cpu_s() - cpu;
        self.last_good = Some(t_end);
        let degenerate = stats
            .degeneracy
            .as_ref()
            .is_some_and(Degeneracy::is_degenerate);
        self.degenerate = degenerate;
        if degenerate {
            self.counters.sweeps_degenerate += 1;
        }
        self.keyframe(f, t_end, &points);
        if self.collect {
            self.reports.push(ScanReport {
                t: t_end as f64 * 1e-9,
                points_in: self.ready.points_in,
                lidars: self.ready.lidars.count_ones(),
                registration: stats,
                degenerate,
                outcome,
                timing,
            });
        }
        // Give the buffer back for the next sweep (no allocation once warm).
        points.clear();
        self.ready.points = points;
        self.ready.clear();
    }

    fn keyframe(&mut self, f: &Eskf, t: TimeNs, points: &[SweepPoint]) {
        let pose = Isometry3::from_parts(
            Translation3::from(f.x.nav.p),
            UnitQuaternion::from_matrix(&f.x.nav.r),
        );
        if let Some(last) = &self.last_keyframe {
            let d = last.inverse() * pose;
            if d.translation.vector.norm() < self.cfg.keyframe_distance_m
                && d.rotation.angle().to_degrees() < self.cfg.keyframe_angle_deg
            {
                return;
            }
        }
        self.last_keyframe = Some(pose);
        self.counters.keyframes += 1;
        if let Some(sink) = &mut self.keyframe_sink {
            sink(Keyframe {
                t,
                t_odom_body: pose,
                covariance: f.pose_covariance(),
                points: points
                    .iter()
                    .map(|q| [q.p.x as f32, q.p.y as f32, q.p.z as f32])
                    .collect(),
                intensities: points.iter().map(|q| q.intensity).collect(),
            });
        }
    }
}
