//! The LiDAR in the estimator: scans of the configured LiDARs merge into sweeps, a closed sweep
//! waits in a queue until the IMU has passed its end, and is then deskewed, registered to the
//! local map by the iterated update, and inserted into the map. Keyframes (deskewed points,
//! pose, covariance) go to the backend's sink.
//!
//! A sweep closes when every configured LiDAR has given a scan, when a LiDAR gives its next
//! scan, or when the IMU reaches its end (a LiDAR has stopped). Bad scans are counted and
//! skipped — empty or all-invalid, stamped before the LiDAR's previous scan, too late for the
//! filter. A registration is refused (counted by [`Refusal`], never inserted into the map, the
//! filter carrying on on INS and wheels, DEGRADED once refusals last `timeout_s`) when too few
//! points find a plane, when its rows' mean squared residual at the prior is above
//! `nis_gate_per_row` point-noise variances, or when it
//! would move the pose more than the INS could have drifted; after `reseed_after_s` of refusals
//! (a long outage, a map that no longer fits) the map starts again at the INS pose through the
//! same path as the first sweep (`Eskf::start_map`: the map states and their correlations
//! reset). Points the map does not explain wait for confirmation ([`Confirmer`]).

use super::map_lock::{LockChange, LockCounters, MapLock};
use super::saved_map::SavedMap;
use super::target_fix::{FixOutcome, TargetFix, TargetFixConfig, TargetFixCounters};
use super::{LOG_LIDAR_ORDER, LOG_LIDAR_UNREGISTERED, Logged};
use crate::config::Config;
use crate::filter::{Eskf, UpdateOutcome};
use crate::ins::NavState;
use crate::lidar::{
    Confirmer, Degeneracy, MIN_MATCHED, OdometryConfig, Plane, PointRejections, PointToPlane,
    PoseHistory, Preprocessor, RegistrationStats, SweepPoint, VoxelMap,
};
use crate::localize::ModeConfig;
use crate::math::so3;
use crate::sensors::{LidarScan, TimeNs};
use crate::targets::start::{Sighting, SightingAccumulator};
use crate::targets::{DetectorConfig, DetectorRejections, detect};
use anyhow::Result;
use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;
use std::collections::VecDeque;
use std::time::Instant;

/// Closed sweeps that may wait for the IMU at once: the INS history's 2 s at 10 Hz.
const MAX_READY: usize = 20;
/// Log-once bits of this module (high bits: `estimator::LOG_*` takes the low ones).
const LOG_LIDAR_QUEUE: u32 = 1 << 24;
const LOG_LIDAR_RESEED: u32 = 1 << 25;

/// The LiDAR frontend's counters (in the replay's summary).
#[derive(Clone, Debug, Default, Serialize, PartialEq, Eq)]
pub struct LidarCounters {
    pub scans: u64,
    pub scans_empty: u64,
    pub scans_stamp_backwards: u64,
    pub sweeps: u64,
    /// Sweeps dropped because `MAX_READY` closed sweeps were already waiting for the IMU to
    /// reach their ends (the IMU stalled or lags the LiDAR by more than that many sweeps).
    pub sweeps_dropped: u64,
    /// Sweeps older than the INS history (the LiDAR's stream lags by seconds): dropped.
    pub sweeps_late: u64,
    pub sweeps_degenerate: u64,
    pub updates: u64,
    /// Sweeps refused, by reason: never used, never inserted into the map.
    pub refused: Refusals,
    /// Local maps started again after `reseed_after_s` of refused sweeps.
    pub map_reseeds: u64,
    pub keyframes: u64,
    pub points: PointRejections,
    /// Spheres found in the scans while driving (for the backend), and the bright clusters
    /// that were not taken as spheres, by reason.
    pub target_detections: u64,
    pub target_rejections: DetectorRejections,
    /// Points of registered sweeps not inserted: the map did not explain them and their voxel
    /// was not seen again `confirm_s` later (yet).
    pub points_held_back: u64,
}

/// Why a sweep was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Refusal {
    /// Fewer than `MIN_MATCHED` points found a plane.
    TooFewPlanes,
    /// The matched rows' mean squared residual at the prior was above `nis_gate_per_row`
    /// point-noise variances.
    Innovation,
    /// The registration moved the pose more than `max_correction_m` / `_deg`.
    Correction,
    /// Singular equations or a non-finite result.
    Numerical,
    /// Localizing: the saved map explained less than `[mode] min_match_fraction` of the
    /// sweep's points (the roadway changed there).
    MapMismatch,
}

/// Refused sweeps counted by [`Refusal`].
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq, Eq)]
pub struct Refusals {
    pub too_few_planes: u64,
    pub innovation: u64,
    pub correction: u64,
    pub numerical: u64,
    pub map_mismatch: u64,
}

impl Refusals {
    fn count(&mut self, why: Refusal) {
        *match why {
            Refusal::TooFewPlanes => &mut self.too_few_planes,
            Refusal::Innovation => &mut self.innovation,
            Refusal::Correction => &mut self.correction,
            Refusal::Numerical => &mut self.numerical,
            Refusal::MapMismatch => &mut self.map_mismatch,
        } += 1;
    }

    pub fn total(&self) -> u64 {
        self.too_few_planes + self.innovation + self.correction + self.numerical + self.map_mismatch
    }
}

/// What became of one sweep.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case", tag = "outcome", content = "refusal")]
pub enum SweepOutcome {
    /// The first sweep: the local map starts with it.
    MapStarted,
    /// Registered: the filter was updated and the sweep inserted.
    Updated,
    /// Not used and not inserted.
    Refused(Refusal),
    /// Refused after `reseed_after_s` of refusals: a new local map starts with it.
    Reseeded,
}

impl SweepOutcome {
    /// Whether the sweep's points go into the map (a refused sweep's pose is the INS's).
    pub fn inserts(self) -> bool {
        !matches!(self, SweepOutcome::Refused(_))
    }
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
    #[serde(flatten)]
    pub outcome: SweepOutcome,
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

/// One processed sweep as the live view shows it (`LidarOdometry::snapshot_sweeps`): its
/// deskewed points decimated to a budget, in I at its end, and the pose there.
#[derive(Clone, Debug)]
pub struct SweepSnapshot {
    pub t: TimeNs,
    /// T_odom_body at `t` (after the update).
    pub t_odom_body: Isometry3<f64>,
    pub points: Vec<[f32; 3]>,
    pub intensities: Vec<f32>,
    /// What `degeneracy.jsonl` says of it.
    pub report: ScanReport,
    /// The sweep made a keyframe.
    pub keyframe: bool,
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
    /// Spheres detected since the previous keyframe (bright clusters fitting the targets'
    /// radius), fused per sphere, in I at `t`: the backend identifies them with the tags heard.
    pub spheres: Vec<Sighting>,
    /// Each point's intensity as its LiDAR reported it (same length and order as `points`).
    pub intensities: Vec<f32>,
}

struct OpenSweep {
    points: Vec<SweepPoint>,
    /// Spheres detected in the sweep's scans: centre in I at its own time, covariance in I.
    spheres: Vec<(SweepPoint, Matrix3<f64>)>,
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
            spheres: Vec::new(),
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
        self.spheres.clear();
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
    /// Closed sweeps in time order, each waiting for the IMU to pass its end.
    ready: VecDeque<OpenSweep>,
    /// Emptied sweeps kept for reuse (their buffers keep their capacity).
    spare: Vec<OpenSweep>,
    last_scan: Vec<TimeNs>,
    history: PoseHistory,
    map: VoxelMap,
    /// Holds back the points the map does not explain until they are seen again.
    confirm: Confirmer,
    planes: Vec<Plane>,
    threads: usize,
    /// Time of the last accepted (or map-seeding) sweep.
    last_good: Option<TimeNs>,
    /// Time of the last sweep registered (an accepted update).
    last_registered: Option<TimeNs>,
    /// When the current local map was started (first sweep or a re-seed).
    map_started: Option<TimeNs>,
    degenerate: bool,
    last_keyframe: Option<Isometry3<f64>>,
    /// Build keyframes (someone takes them); the newest one waits in `outbox`.
    keyframes_wanted: bool,
    outbox: Option<Keyframe>,
    /// Detect targets while driving: the detector and the sphere radius.
    detector: Option<(DetectorConfig, f64)>,
    /// Spheres seen since the last keyframe, fused, in the frontend's frame (G).
    pending_spheres: SightingAccumulator,
    collect: bool,
    reports: Vec<ScanReport>,
    /// The live view's point budget per sweep, and the newest sweep's snapshot.
    snapshot_budget: Option<usize>,
    snapshot: Option<Box<SweepSnapshot>>,
    counters: LidarCounters,
    started: Option<TimeNs>,
    /// Localizing: the map is a saved one, frozen (never inserted into, re-seeded or grown
    /// into keyframes), paged in around the vehicle.
    localizing: Option<Localizing>,
}

/// A saved map the frontend localizes on.
struct Localizing {
    saved: SavedMap,
    lock: MapLock,
    /// Its placement variances in G: rotation rad², translation m².
    rot_var: f64,
    trans_var: f64,
    /// The targets' corrections, when targets are on.
    targets: Option<TargetFix>,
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
            ready: VecDeque::with_capacity(MAX_READY + 1),
            spare: Vec::with_capacity(MAX_READY + 1),
            history,
            map: VoxelMap::new(&odo),
            confirm: Confirmer::new(odo.filter_size_map, odo.confirm_s),
            planes: Vec::new(),
            threads,
            last_good: None,
            last_registered: None,
            map_started: None,
            degenerate: false,
            last_keyframe: None,
            keyframes_wanted: false,
            outbox: None,
            detector: None,
            pending_spheres: SightingAccumulator::new(0.3),
            collect: false,
            reports: Vec::new(),
            snapshot_budget: None,
            snapshot: None,
            counters: LidarCounters::default(),
            started: None,
            localizing: None,
            cfg: odo,
        })
    }

    /// The local map (points in the map's frame).
    pub fn map(&self) -> &VoxelMap {
        &self.map
    }

    /// Localizes on a saved map from now on: its points (in G) make the map, frozen.
    /// With `targets`, the spheres seen (detection on, [`Self::detect_targets`]) and the tags
    /// heard ([`Self::hear_tag`]) correct the pose, or relocalize it.
    pub fn localize_on(
        &mut self,
        points: &[Vector3<f64>],
        mode: &ModeConfig,
        targets: Option<TargetFixConfig>,
    ) {
        self.map.clear();
        self.localizing = Some(Localizing {
            saved: SavedMap::new(points, self.cfg.map_radius_m),
            lock: MapLock::new(mode),
            rot_var: mode.map_sigma_deg.to_radians().powi(2),
            trans_var: mode.map_sigma_m.powi(2),
            targets: targets.map(TargetFix::new),
        });
    }

    /// Whether the tags heard go to the frontend (localizing with targets).
    pub fn hears_tags(&self) -> bool {
        self.localizing
            .as_ref()
            .is_some_and(|l| l.targets.is_some())
    }

    /// Localizing with targets: a tag heard at `t`, its target at `position_g`.
    pub fn hear_tag(&mut self, t: TimeNs, id: u32, position_g: Vector3<f64>) {
        if let Some(fix) = self.localizing.as_mut().and_then(|l| l.targets.as_mut()) {
            fix.hear(t, id, position_g);
        }
    }

    /// Localizing with targets: their counters.
    pub fn target_fix_counters(&self) -> Option<&TargetFixCounters> {
        self.localizing
            .as_ref()
            .and_then(|l| l.targets.as_ref())
            .map(|t| &t.counters)
    }

    /// Localizing: whether the saved map holds the vehicle at `t`.
    pub fn map_locked(&self, t: TimeNs) -> Option<bool> {
        self.localizing.as_ref().map(|l| l.lock.locked_at(t))
    }

    /// Localizing: the lock's counters.
    pub fn lock_counters(&self) -> Option<&LockCounters> {
        self.localizing.as_ref().map(|l| &l.lock.counters)
    }

    pub fn counters(&self) -> &LidarCounters {
        &self.counters
    }

    /// Builds a keyframe every `keyframe_distance_m` / `keyframe_angle_deg` from now on, for
    /// [`LidarOdometry::take_keyframe`].
    pub fn want_keyframes(&mut self, on: bool) {
        self.keyframes_wanted = on;
    }

    /// The keyframe the last sweep made, if it made one.
    pub fn take_keyframe(&mut self) -> Option<Keyframe> {
        self.outbox.take()
    }

    /// Detects spheres of `radius` in every scan while driving (they go with the keyframes).
    pub fn detect_targets(&mut self, cfg: DetectorConfig, radius: f64) {
        self.pending_spheres = SightingAccumulator::new(2.0 * radius);
        self.detector = Some((cfg, radius));
    }

    pub fn collect_reports(&mut self, on: bool) {
        self.collect = on;
    }

    pub fn take_reports(&mut self) -> Vec<ScanReport> {
        std::mem::take(&mut self.reports)
    }

    /// Keeps a snapshot of each processed sweep (at most `budget` points) for
    /// [`LidarOdometry::take_snapshot`]; `None` stops (and costs nothing).
    pub fn snapshot_sweeps(&mut self, budget: Option<usize>) {
        self.snapshot_budget = budget.map(|b| b.max(1));
        if budget.is_none() {
            self.snapshot = None;
        }
    }

    /// The newest sweep's snapshot, if one was made since the last call.
    pub fn take_snapshot(&mut self) -> Option<Box<SweepSnapshot>> {
        self.snapshot.take()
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
        self.ready.front().map(|r| r.end)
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
            self.close(logged);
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
        if let Some((det, radius)) = &self.detector {
            let found = detect(
                &scan.points,
                *radius,
                det,
                &mut self.counters.target_rejections,
            );
            let r = t_i_l.rotation.to_rotation_matrix().into_inner();
            for d in &found {
                let p = t_i_l * nalgebra::Point3::from(d.centre);
                self.open.spheres.push((
                    SweepPoint {
                        p: p.coords,
                        t: scan.t + d.t_offset_ns,
                        intensity: 0.0,
                        returns: 1,
                    },
                    r * d.covariance * r.transpose(),
                ));
            }
            self.counters.target_detections += found.len() as u64;
        }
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
            self.close(logged);
        }
    }

    /// Closes the open sweep once the IMU is past its end by half a sweep (50 ms at least): in
    /// a time-ordered replay every scan of the sweep has arrived long before (scans are stamped
    /// at their start); live, where a scan comes after its sweep, this is how long the other
    /// LiDARs' scans are waited for. A LiDAR still missing then has stopped.
    pub fn close_due(&mut self, imu_t: TimeNs, logged: &mut Logged) {
        if self.open.lidars != 0 {
            let grace = ((self.open.end - self.open.start) / 2).max(50_000_000);
            if imu_t >= self.open.end.saturating_add(grace) {
                self.close(logged);
            }
        }
    }

    /// Queues the open sweep. A sweep waits for the IMU to pass its end; in a replay ordered
    /// by stamp a scan comes at its start, so the next sweep closes while this one still waits
    /// whenever the IMU has no sample between the one's end and the next's start (a LiDAR
    /// clock offset that is not a multiple of the IMU period): hence a queue, not one slot.
    fn close(&mut self, logged: &mut Logged) {
        if self.open.lidars == 0 {
            return;
        }
        if self.ready.len() >= MAX_READY
            && let Some(mut old) = self.ready.pop_front()
        {
            self.counters.sweeps_dropped += 1;
            logged.once(
                LOG_LIDAR_QUEUE,
                "LiDAR sweeps closing faster than the IMU reaches their ends: oldest dropped",
            );
            old.clear();
            self.spare.push(old);
        }
        let next = self.spare.pop().unwrap_or_else(OpenSweep::new);
        let done = std::mem::replace(&mut self.open, next);
        self.ready.push_back(done);
        self.open.clear();
        self.counters.sweeps += 1;
    }

    /// Registers the ready sweep; the filter stands at `filter_t`: at the sweep's end, or —
    /// when the sweep came after its end (live: a scan is sent once swept) — later, and the
    /// points are then moved to the filter's time with the INS's motion since the sweep's end.
    /// A sweep older than the INS history is dropped.
    pub fn process(&mut self, f: &mut Eskf, filter_t: TimeNs, max_iter: u32, logged: &mut Logged) {
        let Some(mut sweep) = self.ready.pop_front() else {
            return;
        };
        let t_end = sweep.end.max(filter_t);
        if self
            .history
            .span()
            .is_none_or(|(oldest, _)| sweep.start < oldest)
        {
            self.counters.sweeps_late += 1;
            sweep.clear();
            self.spare.push(sweep);
            return;
        }
        let mut timing = ScanTiming {
            preprocess: sweep.preprocess_s,
            ..ScanTiming::default()
        };
        let (clock, cpu) = (Instant::now(), thread_cpu_s());
        let mut points = std::mem::take(&mut sweep.points);
        self.history
            .deskew(t_end, &mut points, &mut self.counters.points);
        timing.deskew = clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        let mut stats = RegistrationStats {
            points: points.len(),
            ..RegistrationStats::default()
        };
        let mut disputed = false;
        if let Some(l) = &mut self.localizing {
            if !f.map_fixed() {
                f.fix_map(l.rot_var, l.trans_var);
            }
            // Before the registration: a relocalized pose is registered where it now is.
            if let Some(targets) = &mut l.targets {
                let spheres = sweep_spheres(&self.history, t_end, &sweep.spheres);
                match targets.sweep(f, t_end, &spheres) {
                    FixOutcome::Relocalized(_) => {
                        l.lock.lose(t_end);
                    }
                    FixOutcome::Disputed => disputed = true,
                    FixOutcome::None | FixOutcome::Updated => {}
                }
            }
            l.saved.page(&mut self.map, &f.x.nav.p);
        }
        // Localizing, an empty map is a place the saved map does not reach: nothing to start.
        let outcome = if self.map.is_empty() && self.localizing.is_none() {
            f.start_map();
            self.map_started = Some(t_end);
            SweepOutcome::MapStarted
        } else {
            self.register(f, &points, max_iter, &mut stats)
        };
        let outcome = match outcome {
            SweepOutcome::Refused(why) => {
                self.counters.refused.count(why);
                logged.once(
                    LOG_LIDAR_UNREGISTERED,
                    &format!("LiDAR sweep refused ({why:?}): not used, not inserted into the map"),
                );
                // Sweeps keep coming and none fits: the map no longer does (a long outage, a
                // map built wrong). Start a new one at the INS pose, through the one path.
                let since = self
                    .last_good
                    .max(self.map_started)
                    .or(self.started)
                    .unwrap_or(t_end);
                // A saved map is never replaced: the filter goes on on INS and wheels.
                if self.localizing.is_none()
                    && (t_end - since) as f64 * 1e-9 >= self.cfg.reseed_after_s
                {
                    self.map.clear();
                    self.confirm.clear();
                    f.start_map();
                    self.map_started = Some(t_end);
                    self.counters.map_reseeds += 1;
                    logged.once(
                        LOG_LIDAR_RESEED,
                        "LiDAR sweeps refused for reseed_after_s: local map started again",
                    );
                    SweepOutcome::Reseeded
                } else {
                    outcome
                }
            }
            o => o,
        };
        timing.register = clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        if outcome.inserts() && self.localizing.is_none() {
            // Into the map's frame (not G): the map stays one rigid body whose error the
            // filter estimates. A registered sweep's points the map did not explain wait for
            // confirmation (dust, moving bodies); a new map takes the whole sweep.
            let (r, t) = f.x.map.pose_in_map(&f.x.nav.r, &f.x.nav.p);
            let registered = outcome == SweepOutcome::Updated;
            self.planes.resize(points.len(), Plane::default());
            for (q, plane) in points.iter().zip(&self.planes) {
                let m = r * q.p + t;
                if !registered || plane.valid || self.confirm.offer(&m, t_end) {
                    self.map.insert(&m);
                } else {
                    self.counters.points_held_back += 1;
                }
            }
            self.confirm.purge(t_end);
            self.map.evict_far(&t);
        }
        timing.map = clock.elapsed().as_secs_f64();
        self.fuse_spheres(f, t_end, &sweep.spheres);
        timing.thread_cpu = sweep.cpu_s + thread_cpu_s() - cpu;
        // DEGRADED follows this: a sweep that arrives but is refused is not LiDAR.
        if matches!(outcome, SweepOutcome::Updated | SweepOutcome::MapStarted) {
            self.last_good = Some(t_end);
        }
        if outcome == SweepOutcome::Updated {
            self.counters.updates += 1;
            self.last_registered = Some(t_end);
        }
        let degenerate = stats
            .degeneracy
            .as_ref()
            .is_some_and(Degeneracy::is_degenerate);
        self.degenerate = degenerate;
        if degenerate {
            self.counters.sweeps_degenerate += 1;
        }
        self.track_lock(f, t_end, outcome, &stats, disputed);
        let keyframe =
            outcome.inserts() && self.localizing.is_none() && self.keyframe(f, t_end, &points);
        if self.collect || self.snapshot_budget.is_some() {
            let report = ScanReport {
                t: t_end as f64 * 1e-9,
                points_in: sweep.points_in,
                lidars: sweep.lidars.count_ones(),
                registration: stats,
                degenerate,
                outcome,
                timing,
            };
            if let Some(budget) = self.snapshot_budget {
                // An even stride: the view's points cover the whole sweep.
                let stride = points.len().div_ceil(budget).max(1);
                self.snapshot = Some(Box::new(SweepSnapshot {
                    t: t_end,
                    t_odom_body: Isometry3::from_parts(
                        Translation3::from(f.x.nav.p),
                        UnitQuaternion::from_matrix(&f.x.nav.r),
                    ),
                    points: points
                        .iter()
                        .step_by(stride)
                        .map(|q| [q.p.x as f32, q.p.y as f32, q.p.z as f32])
                        .collect(),
                    intensities: points.iter().step_by(stride).map(|q| q.intensity).collect(),
                    report: report.clone(),
                    keyframe,
                }));
            }
            if self.collect {
                self.reports.push(report);
            }
        }
        // Give the buffer back for the next sweep (no allocation once warm).
        points.clear();
        sweep.points = points;
        sweep.clear();
        self.spare.push(sweep);
    }

    /// The iterated update against the map, and the checks of its result: enough planes, the
    /// innovation gate, a correction the INS could have needed.
    fn register(
        &mut self,
        f: &mut Eskf,
        points: &[SweepPoint],
        max_iter: u32,
        stats: &mut RegistrationStats,
    ) -> SweepOutcome {
        // The map's rotation error turns about the vehicle (see `filter::state`).
        f.anchor_map_at(&f.x.nav.p.clone());
        let (x0, p0) = (f.x, f.p);
        self.planes.resize(points.len(), Plane::default());
        let mut model =
            PointToPlane::new(points, &self.map, &self.cfg, &mut self.planes, self.threads);
        let result = f.update(&mut model, max_iter, None);
        *stats = model.stats;
        let rows = stats.matched.max(1) as f64;
        if let Some(Localizing { lock, .. }) = &self.localizing
            && (stats.returns_matched as f64) < lock.min_match_fraction * stats.returns as f64
        {
            f.restore(x0, p0);
            return SweepOutcome::Refused(Refusal::MapMismatch);
        }
        match result {
            UpdateOutcome::Accepted { chi2, .. } => {
                stats.nis_per_row = chi2 / rows;
                // The innovation gate on the raw residuals (the kernel's weights would hide a
                // sweep whose every row is off by decimetres).
                if stats.prior_residual_per_row > self.cfg.nis_gate_per_row {
                    f.restore(x0, p0);
                    return SweepOutcome::Refused(Refusal::Innovation);
                }
                let dp = (f.x.nav.p - x0.nav.p).norm();
                let dth = so3::log(&(x0.nav.r.transpose() * f.x.nav.r)).norm();
                if dp > self.cfg.max_correction_m
                    || dth.to_degrees() > self.cfg.max_correction_deg
                    || !f.x.is_finite()
                {
                    f.restore(x0, p0);
                    return SweepOutcome::Refused(Refusal::Correction);
                }
                SweepOutcome::Updated
            }
            UpdateOutcome::Rejected { chi2 } => {
                stats.nis_per_row = chi2 / rows;
                SweepOutcome::Refused(Refusal::Innovation)
            }
            UpdateOutcome::Failed if stats.matched < MIN_MATCHED => {
                SweepOutcome::Refused(Refusal::TooFewPlanes)
            }
            UpdateOutcome::Failed => SweepOutcome::Refused(Refusal::Numerical),
        }
    }

    /// Localizing: the sweep's part in the lock, and a log line when the lock changes.
    /// `disputed`: the targets disagree with the pose (a relocalization waits).
    fn track_lock(
        &mut self,
        f: &Eskf,
        t: TimeNs,
        outcome: SweepOutcome,
        stats: &RegistrationStats,
        disputed: bool,
    ) {
        let Some(Localizing { lock, .. }) = &mut self.localizing else {
            return;
        };
        if outcome == SweepOutcome::Refused(Refusal::MapMismatch) {
            lock.mismatch();
        }
        let registered = outcome == SweepOutcome::Updated;
        let sigma =
            f.p.fixed_view::<3, 3>(crate::filter::idx::P, crate::filter::idx::P)
                .symmetric_eigenvalues()
                .max()
                .sqrt();
        let known = sigma <= self.cfg.max_neighbour_distance_m / 3.0 && !disputed;
        if registered && !known {
            lock.position_uncertain();
        }
        let fraction =
            (stats.returns > 0).then(|| stats.returns_matched as f64 / stats.returns as f64);
        match lock.sweep(t, registered && known, fraction) {
            LockChange::Locked => tracing::info!(
                "localizing: locked to the saved map at t = {:.1} s ({:.0} % of the sweep's returns on it)",
                t as f64 * 1e-9,
                100.0 * fraction.unwrap_or(0.0)
            ),
            LockChange::Unlocked => tracing::warn!(
                "localizing: the saved map does not match here (t = {:.1} s, {:.0} % of the \
                 sweep's returns on it): unlocked, on INS and wheels until it matches again",
                t as f64 * 1e-9,
                100.0 * fraction.unwrap_or(0.0)
            ),
            LockChange::None => {}
        }
    }

    /// The ready sweep's spheres, deskewed to its end like its points, into the frontend's
    /// frame with the updated pose.
    fn fuse_spheres(&mut self, f: &Eskf, t_end: TimeNs, spheres: &[(SweepPoint, Matrix3<f64>)]) {
        if spheres.is_empty() {
            return;
        }
        let (r, p) = (&f.x.nav.r, &f.x.nav.p);
        for (c, cov) in sweep_spheres(&self.history, t_end, spheres) {
            self.pending_spheres
                .add(&(r * c + p), &(r * cov * r.transpose()));
        }
    }

    /// Makes a keyframe of the sweep if the vehicle moved far enough; says whether it did.
    fn keyframe(&mut self, f: &Eskf, t: TimeNs, points: &[SweepPoint]) -> bool {
        let pose = Isometry3::from_parts(
            Translation3::from(f.x.nav.p),
            UnitQuaternion::from_matrix(&f.x.nav.r),
        );
        if let Some(last) = &self.last_keyframe {
            let d = last.inverse() * pose;
            if d.translation.vector.norm() < self.cfg.keyframe_distance_m
                && d.rotation.angle().to_degrees() < self.cfg.keyframe_angle_deg
            {
                return false;
            }
        }
        self.last_keyframe = Some(pose);
        self.counters.keyframes += 1;
        if self.keyframes_wanted {
            let (r, p) = (&f.x.nav.r, &f.x.nav.p);
            let spheres = self
                .pending_spheres
                .sightings()
                .into_iter()
                .map(|s| Sighting {
                    centre: r.transpose() * (s.centre - p),
                    covariance: r.transpose() * s.covariance * r,
                    scans: s.scans,
                })
                .collect();
            self.outbox = Some(Keyframe {
                t,
                t_odom_body: pose,
                covariance: f.pose_covariance(),
                points: points
                    .iter()
                    .map(|q| [q.p.x as f32, q.p.y as f32, q.p.z as f32])
                    .collect(),
                spheres,
                intensities: points.iter().map(|q| q.intensity).collect(),
            });
        }
        self.pending_spheres.clear();
        true
    }
}

/// A sweep's sphere detections deskewed to its end like its points: centres in I at `t_end`,
/// with their covariances (a detection outside the pose history is left out).
fn sweep_spheres(
    history: &PoseHistory,
    t_end: TimeNs,
    spheres: &[(SweepPoint, Matrix3<f64>)],
) -> Vec<(Vector3<f64>, Matrix3<f64>)> {
    spheres
        .iter()
        .filter_map(|(c, cov)| {
            let (r, p) = history.relative(c.t, t_end)?;
            Some((r * c.p + p, r * cov * r.transpose()))
        })
        .collect()
}
