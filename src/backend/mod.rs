//! The backend (docs/architecture.md): the keyframe pose graph of the paper's §"Multi-factor
//! motivated backend", free of I/O. It takes the frontend's keyframes, the UWB tags heard and the
//! GNSS fixes in time order ([`BackendInput`]), and gives the correction `T_map_odom` after each
//! keyframe ([`Correction`]).
//!
//! - **Nodes**: one per keyframe (the frontend's, every `lidar_odometry.keyframe_distance_m` /
//!   `keyframe_angle_deg`), initial guess `T_map_odom · T_odom_kf`.
//! - **Odometry factors** between consecutive keyframes, from the frontend's relative motion and
//!   the growth of its covariance (`tangent::odometry_between`); the first node has a prior from
//!   the frontend's absolute covariance (the start's own error: that is what targets correct).
//! - **Target factors** `p + R c − q` (`graph::Measurement::Position`): spheres seen in the
//!   keyframes are identified with the tags heard (`targets::identify`, gated by the predicted
//!   position). Every sighting of one target shares its survey error, so a visit (the target
//!   identified until it has not been for `visit_gap_s`) gives one factor, at the keyframe that
//!   saw it best, with the survey's full variance.
//! - **Loop closures** confirmed by targets: when a target's visit ends and the same target had
//!   an earlier visit at least `loop_min_separation_s` before, the best keyframe of this visit is
//!   registered to a submap around the best keyframe of that one (`loops::register`); accepted
//!   registrations are between factors with their information and a robust kernel.
//! - **GNSS factors** on the surface: the antenna (lever arm) at the fix, at most one per
//!   `gnss_min_interval_s`, with the fix's covariance.
//!
//! The graph is updated incrementally after every keyframe (`PoseGraph::update`: only the
//! variables the new factors touch, and the elimination above them, are eliminated again;
//! relinearised where the estimate moved), and solved to convergence at the end. The covariance of the newest pose that
//! goes with the correction is tracked as a filter over the chain (odometry growth, target and
//! GNSS fixes as Kalman updates; loops ignored, so it is conservative).

pub mod loops;
pub mod survey;
pub mod tangent;
pub mod targets;

use crate::estimator::Keyframe;
use crate::graph::{Factor, Kernel, NodeId, PoseGraph, SolverParams, Update};
use crate::math::{se3, so3};
use crate::sensors::TimeNs;
use loops::{LoopParams, LoopRefusal};
use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
use survey::Survey;
use tangent::OdometryFloor;
use targets::{HeardTag, Outcome, PredictedSphere};

/// What the backend takes in, in time order.
#[derive(Clone, Debug)]
pub enum BackendInput {
    Keyframe(Keyframe),
    /// A target's UWB tag heard: its id and the position it broadcasts, in G.
    Beacon {
        t: TimeNs,
        id: u32,
        position_g: Vector3<f64>,
    },
    Gnss(GnssObservation),
}

/// A GNSS fix as the backend uses it: where the antenna was in the frontend's frame at the
/// fix, and where the fix says it was in G.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GnssObservation {
    pub t: TimeNs,
    pub antenna_odom: Vector3<f64>,
    pub position_g: Vector3<f64>,
    /// m², in G (ENU).
    pub covariance_g: Matrix3<f64>,
}

/// The backend's correction after a keyframe: `T_map_body = T_map_odom · T_odom_body`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correction {
    /// The keyframe's time.
    pub t: TimeNs,
    pub t_map_odom: Isometry3<f64>,
    /// The keyframe's pose in the frontend's frame (where the covariance is stated).
    pub keyframe_odom: Isometry3<f64>,
    /// Covariance of the corrected keyframe pose (δp in G, δθ in I).
    pub covariance: Matrix6<f64>,
    /// A target, GNSS fix or loop has corrected the map (not only odometry).
    pub corrected: bool,
}

impl Correction {
    pub fn identity() -> Self {
        Self {
            t: TimeNs::MIN,
            t_map_odom: Isometry3::identity(),
            keyframe_odom: Isometry3::identity(),
            covariance: Matrix6::zeros(),
            corrected: false,
        }
    }
}

/// `[backend]` of the config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BackendConfig {
    /// Run the pose graph (off: the published pose is the frontend's).
    pub enabled: bool,
    /// Floor of an odometry factor's noise: a random walk per √m travelled (LiDAR odometry
    /// drifts by ~0.1–1 % of distance: KITTI's benchmark) …
    pub odometry_sigma_m_per_sqrt_m: f64,
    pub odometry_sigma_deg_per_sqrt_m: f64,
    /// … plus a constant per factor.
    pub odometry_sigma_m_min: f64,
    pub odometry_sigma_deg_min: f64,
    /// Tags heard this long before a keyframe count as in range for its spheres, s.
    pub beacon_window_s: f64,
    /// A sphere is a tag's target when the squared Mahalanobis distance between the predicted
    /// and the tag's position is below this (χ², 3 dof; 16.27 = 99.9 %).
    pub target_gate_chi2: f64,
    /// The identification gate allows the frontend this fraction of the distance driven since
    /// the last position factor (target or GNSS) as drift its covariance may not show
    /// (isotropic σ, m/m). Only the gate: the factors keep the frontend's own covariance.
    pub target_gate_drift_fraction: f64,
    /// A tag whose broadcast is farther than this from the survey is counted (the survey is
    /// used); two broadcasts of one id farther apart are a duplicate id (not used), m.
    pub survey_mismatch_m: f64,
    /// A target's visit ends when it has not been identified for this long, s.
    pub visit_gap_s: f64,
    /// Floor of a sphere detection's 1σ (range bias, extrinsic calibration), m.
    pub sighting_sigma_floor_m: f64,
    /// Huber threshold of target and GNSS factors, Mahalanobis units.
    pub position_huber: f64,
    /// Optional CSV survey of the targets (`id,lat,lon,h`), with the `[[target]]` tables.
    pub survey_file: Option<std::path::PathBuf>,
    /// Loop closures between visits of one target at least this far apart in time, s.
    pub loop_min_separation_s: f64,
    /// Keyframes either side of the earlier visit's that form its submap.
    pub loop_submap_keyframes: usize,
    /// Voxel of the points the backend keeps per keyframe and of the submap's planes, m.
    pub loop_voxel_m: f64,
    /// Points kept per keyframe at most (after the voxel), for loop registration.
    pub loop_max_points: usize,
    pub loop_max_iterations: usize,
    /// 1σ of a point-to-plane residual in a loop registration, m.
    pub loop_point_sigma_m: f64,
    pub loop_min_inlier_fraction: f64,
    pub loop_max_rms_m: f64,
    /// A registration that moves the graph's relative pose by more is refused (m, degrees).
    pub loop_max_correction_m: f64,
    pub loop_max_correction_deg: f64,
    /// A loop's information is that of this many independent point rows at most.
    pub loop_effective_rows: f64,
    /// Huber threshold of loop factors, Mahalanobis units.
    pub loop_huber: f64,
    /// Geometric loop candidates (no target): an earlier keyframe within this distance of the
    /// current estimate, at least `loop_min_separation_s` older; 0 turns them off, m.
    pub geometric_loop_radius_m: f64,
    /// At most one geometric attempt per this much travel, m.
    pub geometric_loop_every_m: f64,
    /// A geometric loop is accepted only when the registration pins every direction: the
    /// smallest eigenvalue of its normalised information at least this (a roadway's axis is
    /// near 0; a room's ≳ 0.05: `backend::loops` tests).
    pub geometric_loop_min_weakest: f64,
    /// At most one GNSS factor per this interval, s.
    pub gnss_min_interval_s: f64,
    /// 1σ floor of a GNSS factor, m.
    pub gnss_sigma_floor_m: f64,
}

impl Default for BackendConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            odometry_sigma_m_per_sqrt_m: 0.002,
            odometry_sigma_deg_per_sqrt_m: 0.005,
            odometry_sigma_m_min: 0.001,
            odometry_sigma_deg_min: 0.002,
            beacon_window_s: 5.0,
            target_gate_chi2: 16.27,
            // LiDAR odometry drifts ~0.1–1 % of the distance (the KITTI odometry benchmark);
            // the gate takes the upper end, so an uncalibrated frontend still finds its targets.
            target_gate_drift_fraction: 0.01,
            survey_mismatch_m: 0.5,
            visit_gap_s: 3.0,
            sighting_sigma_floor_m: 0.005,
            position_huber: 3.0,
            survey_file: None,
            loop_min_separation_s: 30.0,
            loop_submap_keyframes: 5,
            loop_voxel_m: 0.3,
            loop_max_points: 2000,
            loop_max_iterations: 30,
            loop_point_sigma_m: 0.03,
            loop_min_inlier_fraction: 0.5,
            loop_max_rms_m: 0.06,
            loop_max_correction_m: 1.0,
            loop_max_correction_deg: 2.0,
            loop_effective_rows: 100.0,
            loop_huber: 3.0,
            geometric_loop_radius_m: 3.0,
            geometric_loop_every_m: 10.0,
            geometric_loop_min_weakest: 0.03,
            gnss_min_interval_s: 1.0,
            gnss_sigma_floor_m: 0.02,
        }
    }
}

/// What the backend did, by kind (the replay's summary, the health report).
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct BackendCounters {
    pub keyframes: u64,
    pub keyframes_refused: u64,
    pub odometry_factors: u64,
    pub target_factors: u64,
    pub gnss_factors: u64,
    pub gnss_fixes_skipped: u64,
    pub loop_factors: u64,
    pub loop_candidates: u64,
    /// Loops found by the geometric search (no target), and those refused as ambiguous (the
    /// registration leaves a direction free: a roadway looks the same every metre).
    pub geometric_loops: u64,
    pub geometric_loops_ambiguous: u64,
    /// Geometric candidates whose registration fitted but whose tags named another place: the
    /// two keyframes heard tags and none in common (two cross-cuts that look alike).
    pub geometric_loops_wrong_place: u64,
    pub loops_refused: BTreeMap<String, u64>,
    pub spheres_seen: u64,
    pub spheres_identified: u64,
    /// A sphere seen with no tag heard (an untagged sphere, or a tag that is silent).
    pub spheres_untagged: u64,
    /// A sphere seen with tags heard, none agreeing with where the map puts it.
    pub spheres_disagreeing: u64,
    pub spheres_ambiguous: u64,
    pub beacons: u64,
    pub beacons_invalid: u64,
    /// Broadcasts farther than `survey_mismatch_m` from the survey (the survey was used).
    pub beacon_survey_mismatch: u64,
    /// Broadcasts of an id already heard elsewhere (a duplicate id: never used).
    pub beacon_duplicate_id: u64,
    /// Incremental updates of the graph (one per keyframe) and how many re-ordered it whole.
    pub updates: u64,
    pub full_reorders: u64,
    /// Batch solves to convergence (the end of a run).
    pub solves: u64,
    pub graph_refusals: u64,
}

/// One target as the run saw it (`targets.json`).
#[derive(Clone, Debug, Serialize)]
pub struct TargetReport {
    pub id: u32,
    pub surveyed_g: Option<[f64; 3]>,
    pub broadcast_g: Option<[f64; 3]>,
    /// Mean of the sightings under the final poses, G.
    pub estimated_g: Option<[f64; 3]>,
    /// |estimated − surveyed|, m.
    pub error_m: Option<f64>,
    pub sightings: u64,
    pub visits: usize,
    pub factors: u64,
    pub loops: u64,
    /// Sightings near this tag that it did not fit, and the largest distance seen, m.
    pub disagreements: u64,
    pub max_disagreement_m: f64,
    pub duplicate_id: bool,
    pub flags: Vec<String>,
}

/// One sphere sighting in a keyframe.
#[derive(Clone, Copy, Debug)]
struct Sighting {
    kf: usize,
    centre: Vector3<f64>,
    covariance: Matrix3<f64>,
}

#[derive(Default)]
struct TargetState {
    broadcast: Option<Vector3<f64>>,
    duplicate: bool,
    sightings: Vec<Sighting>,
    /// Index into `sightings` of each closed visit's best sighting.
    visits: Vec<usize>,
    open: Option<Visit>,
    factors: u64,
    loops: u64,
    disagreements: u64,
    max_disagreement_m: f64,
}

struct Visit {
    best: usize,
    last_t: TimeNs,
}

struct KeyframeRecord {
    t: TimeNs,
    node: NodeId,
    t_odom: Isometry3<f64>,
    covariance: Matrix6<f64>,
    points: Vec<[f32; 3]>,
    /// Ids of the tags heard within `beacon_window_s` before the keyframe: the place's name
    /// where the geometry alone cannot tell two places apart.
    tags: Vec<u32>,
}

/// The backend's state.
pub struct Backend {
    cfg: BackendConfig,
    survey: Survey,
    survey_sigma_m: f64,
    use_targets: bool,
    use_loops: bool,
    use_gnss: bool,
    floor: OdometryFloor,
    loop_params: LoopParams,
    solver: SolverParams,
    graph: PoseGraph,
    keyframes: Vec<KeyframeRecord>,
    beacons: VecDeque<(TimeNs, u32)>,
    gnss: VecDeque<GnssObservation>,
    last_gnss_t: Option<TimeNs>,
    targets: BTreeMap<u32, TargetState>,
    /// Covariance of the newest node (graph tangent).
    belief: Matrix6<f64>,
    t_map_odom: Isometry3<f64>,
    corrected: bool,
    /// Distance the frontend has travelled, and where the last geometric attempt was, m.
    travelled_m: f64,
    last_geometric_m: f64,
    /// `travelled_m` when the last position factor (target or GNSS) went in.
    travelled_at_fix_m: f64,
    counters: BackendCounters,
    update_seconds: Vec<f64>,
}

impl Backend {
    /// `survey`: the targets' surveyed centres in G; `survey_sigma_m` their 1σ; the switches:
    /// targets, loops, GNSS.
    pub fn new(
        cfg: &BackendConfig,
        survey: Survey,
        survey_sigma_m: f64,
        use_targets: bool,
        use_loops: bool,
        use_gnss: bool,
    ) -> Self {
        let floor = OdometryFloor {
            sigma_m_per_sqrt_m: cfg.odometry_sigma_m_per_sqrt_m,
            sigma_rad_per_sqrt_m: cfg.odometry_sigma_deg_per_sqrt_m.to_radians(),
            sigma_m_min: cfg.odometry_sigma_m_min,
            sigma_rad_min: cfg.odometry_sigma_deg_min.to_radians(),
        };
        let loop_params = LoopParams {
            max_iterations: cfg.loop_max_iterations,
            point_sigma_m: cfg.loop_point_sigma_m,
            max_point_distance_m: 3.0 * cfg.loop_point_sigma_m.max(0.05),
            min_inlier_fraction: cfg.loop_min_inlier_fraction,
            max_rms_m: cfg.loop_max_rms_m,
            max_correction_m: cfg.loop_max_correction_m,
            max_correction_rad: cfg.loop_max_correction_deg.to_radians(),
            effective_rows: cfg.loop_effective_rows,
            prior_sigma_m: cfg.loop_max_correction_m,
            prior_sigma_rad: cfg.loop_max_correction_deg.to_radians(),
            voxel_m: cfg.loop_voxel_m,
        };
        Self {
            cfg: cfg.clone(),
            survey,
            survey_sigma_m,
            use_targets,
            use_loops: use_loops && use_targets,
            use_gnss,
            floor,
            loop_params,
            solver: SolverParams::default(),
            graph: PoseGraph::new(),
            keyframes: Vec::new(),
            beacons: VecDeque::new(),
            gnss: VecDeque::new(),
            last_gnss_t: None,
            targets: BTreeMap::new(),
            belief: Matrix6::zeros(),
            t_map_odom: Isometry3::identity(),
            corrected: false,
            travelled_m: 0.0,
            travelled_at_fix_m: 0.0,
            last_geometric_m: f64::NEG_INFINITY,
            counters: BackendCounters::default(),
            update_seconds: Vec::new(),
        }
    }

    pub fn counters(&self) -> &BackendCounters {
        &self.counters
    }

    pub fn graph(&self) -> &PoseGraph {
        &self.graph
    }

    /// Wall time of each keyframe's update, s.
    pub fn update_seconds(&self) -> &[f64] {
        &self.update_seconds
    }

    /// Takes one input; a keyframe gives the new correction.
    pub fn handle(&mut self, input: &BackendInput) -> Option<Correction> {
        match input {
            BackendInput::Beacon { t, id, position_g } => {
                self.on_beacon(*t, *id, position_g);
                None
            }
            BackendInput::Gnss(g) => {
                self.on_gnss(g);
                None
            }
            BackendInput::Keyframe(k) => self.on_keyframe(k),
        }
    }

    /// Ends the run: closes the visits still open and solves the whole graph to convergence.
    pub fn finish(&mut self) -> Option<Correction> {
        self.keyframes.last()?;
        let ids: Vec<u32> = self.targets.keys().copied().collect();
        for id in ids {
            self.close_visit(id);
        }
        let report = self.graph.optimize(&self.solver);
        self.counters.solves += 1;
        tracing::debug!(?report, "backend: final solve");
        Some(self.correction())
    }

    /// The optimised keyframe poses `(t, T_map_body)`, and the frontend's `(t, T_odom_body)`.
    pub fn keyframe_poses(&self) -> Vec<(TimeNs, Isometry3<f64>, Isometry3<f64>)> {
        self.keyframes
            .iter()
            .filter_map(|k| Some((k.t, self.graph.pose(k.node)?, k.t_odom)))
            .collect()
    }

    /// The graph in g2o (docs/formats.md): a vertex per keyframe at its optimised pose and the
    /// between factors (odometry, loops); the absolute factors (the start prior, targets, GNSS)
    /// have no g2o line and are written as `# POSITION node px py pz qx qy qz` comments.
    pub fn to_g2o(&self) -> String {
        use crate::graph::Measurement;
        use std::fmt::Write as _;
        let mut out = String::new();
        for (n, p) in self.graph.poses().iter().enumerate() {
            let (t, q) = (p.translation.vector, p.rotation.coords);
            let _ = writeln!(
                out,
                "VERTEX_SE3:QUAT {n} {} {} {} {} {} {} {}",
                t.x, t.y, t.z, q.x, q.y, q.z, q.w
            );
        }
        for f in self.graph.factors() {
            match &f.measurement {
                Measurement::Between {
                    from,
                    to,
                    t_from_to,
                } => {
                    let (t, q) = (t_from_to.translation.vector, t_from_to.rotation.coords);
                    let _ = write!(
                        out,
                        "EDGE_SE3:QUAT {} {} {} {} {} {} {} {} {}",
                        from.0, to.0, t.x, t.y, t.z, q.x, q.y, q.z, q.w
                    );
                    for r in 0..6 {
                        for c in r..6 {
                            let _ = write!(out, " {}", f.information[(r, c)]);
                        }
                    }
                    out.push('\n');
                }
                Measurement::Position {
                    node,
                    p_rel,
                    p_target,
                } => {
                    let _ = writeln!(
                        out,
                        "# POSITION {} {} {} {} {} {} {}",
                        node.0, p_rel.x, p_rel.y, p_rel.z, p_target.x, p_target.y, p_target.z
                    );
                }
                Measurement::Prior { node, .. } => {
                    let _ = writeln!(out, "# PRIOR {}", node.0);
                }
            }
        }
        out
    }

    /// Every target heard or seen, with its surveyed and estimated position.
    pub fn target_reports(&self) -> Vec<TargetReport> {
        let mut ids: Vec<u32> = self.targets.keys().copied().collect();
        for (id, _) in self.survey.iter() {
            if !ids.contains(&id) {
                ids.push(id);
            }
        }
        ids.sort_unstable();
        ids.into_iter()
            .map(|id| {
                let surveyed = self.survey.get(id);
                let st = self.targets.get(&id);
                let estimated = st.and_then(|s| {
                    let pts: Vec<Vector3<f64>> = s
                        .sightings
                        .iter()
                        .filter_map(|g| {
                            let x = self.graph.pose(self.keyframes[g.kf].node)?;
                            Some((x * Point3::from(g.centre)).coords)
                        })
                        .collect();
                    (!pts.is_empty()).then(|| pts.iter().sum::<Vector3<f64>>() / pts.len() as f64)
                });
                let mut flags = Vec::new();
                if let Some(s) = st {
                    if s.duplicate {
                        flags.push("duplicate id: broadcasts from two places, never used".into());
                    }
                    if s.disagreements > 0 {
                        flags.push(format!(
                            "{} sightings near the tag disagreed with its position (up to {:.2} m): not used",
                            s.disagreements, s.max_disagreement_m
                        ));
                    }
                    if let (Some(b), Some(q)) = (s.broadcast, surveyed)
                        && (b - q).norm() > self.cfg.survey_mismatch_m
                    {
                        flags.push(format!(
                            "broadcasts a position {:.2} m from the survey: the survey is used",
                            (b - q).norm()
                        ));
                    }
                }
                TargetReport {
                    id,
                    surveyed_g: surveyed.map(Into::into),
                    broadcast_g: st.and_then(|s| s.broadcast).map(Into::into),
                    estimated_g: estimated.map(Into::into),
                    error_m: estimated.zip(surveyed).map(|(e, q)| (e - q).norm()),
                    sightings: st.map_or(0, |s| s.sightings.len() as u64),
                    visits: st.map_or(0, |s| s.visits.len() + usize::from(s.open.is_some())),
                    factors: st.map_or(0, |s| s.factors),
                    loops: st.map_or(0, |s| s.loops),
                    disagreements: st.map_or(0, |s| s.disagreements),
                    max_disagreement_m: st.map_or(0.0, |s| s.max_disagreement_m),
                    duplicate_id: st.is_some_and(|s| s.duplicate),
                    flags,
                }
            })
            .collect()
    }

    fn on_beacon(&mut self, t: TimeNs, id: u32, position_g: &Vector3<f64>) {
        if !position_g.iter().all(|v| v.is_finite()) {
            self.counters.beacons_invalid += 1;
            return;
        }
        self.counters.beacons += 1;
        let mismatch = self.cfg.survey_mismatch_m;
        let surveyed = self.survey.get(id);
        let st = self.targets.entry(id).or_default();
        match st.broadcast {
            Some(b) if (b - position_g).norm() > mismatch => {
                if !st.duplicate {
                    tracing::warn!(
                        "UWB tag {id} broadcasts from two places {:.1} m apart: a duplicate id, not used",
                        (b - position_g).norm()
                    );
                }
                st.duplicate = true;
                self.counters.beacon_duplicate_id += 1;
            }
            Some(_) => {}
            None => {
                st.broadcast = Some(*position_g);
                if let Some(q) = surveyed
                    && (q - position_g).norm() > mismatch
                {
                    tracing::warn!(
                        "UWB tag {id} broadcasts a position {:.2} m from its survey: the survey is used",
                        (q - position_g).norm()
                    );
                }
            }
        }
        if surveyed.is_some_and(|q| (q - position_g).norm() > mismatch) {
            self.counters.beacon_survey_mismatch += 1;
        }
        self.beacons.push_back((t, id));
        while self.beacons.len() > 256 {
            self.beacons.pop_front();
        }
    }

    fn on_gnss(&mut self, g: &GnssObservation) {
        let finite = g
            .antenna_odom
            .iter()
            .chain(g.position_g.iter())
            .all(|v| v.is_finite())
            && g.covariance_g.iter().all(|v| v.is_finite());
        if !self.use_gnss || !finite {
            self.counters.gnss_fixes_skipped += 1;
            return;
        }
        if self.gnss.len() >= 64 {
            self.gnss.pop_front();
            self.counters.gnss_fixes_skipped += 1;
        }
        self.gnss.push_back(*g);
    }

    fn on_keyframe(&mut self, k: &Keyframe) -> Option<Correction> {
        let started = std::time::Instant::now();
        let guess = self.t_map_odom * k.t_odom_body;
        let Ok(node) = self.graph.add_node(guess) else {
            self.counters.keyframes_refused += 1;
            return None;
        };
        let prev = self
            .keyframes
            .last()
            .map(|p| (p.node, p.t_odom, p.covariance));
        if let Some((_, pt, _)) = prev {
            self.travelled_m += (pt.inverse() * k.t_odom_body).translation.vector.norm();
        }
        let added = match prev {
            None => {
                // The start: the frontend's absolute covariance, the only absolute prior.
                let cov = tangent::frontend_to_graph(&k.t_odom_body, &k.covariance);
                self.belief = cov;
                information(&cov)
                    .map(|info| self.graph.add_factor(Factor::prior(node, guess, info)))
                    .is_some_and(|r| r.is_ok())
            }
            Some((pn, pt, pc)) => {
                let (z, cov) =
                    tangent::odometry_between(&pt, &pc, &k.t_odom_body, &k.covariance, &self.floor);
                let ad = crate::math::se3::adjoint(&z.inverse());
                self.belief = ad * self.belief * ad.transpose() + cov;
                let ok = information(&cov)
                    .map(|info| self.graph.add_factor(Factor::between(pn, node, z, info)))
                    .is_some_and(|r| r.is_ok());
                if ok {
                    self.counters.odometry_factors += 1;
                }
                ok
            }
        };
        if !added {
            self.counters.graph_refusals += 1;
        }
        self.counters.keyframes += 1;
        self.keyframes.push(KeyframeRecord {
            t: k.t,
            node,
            t_odom: k.t_odom_body,
            covariance: k.covariance,
            points: if self.use_loops {
                loops::downsample(&k.points, self.cfg.loop_voxel_m, self.cfg.loop_max_points)
            } else {
                Vec::new()
            },
            tags: self.heard(k.t).iter().map(|h| h.id).collect(),
        });
        let kf = self.keyframes.len() - 1;
        if self.use_targets {
            self.identify_spheres(kf, k);
            let due: Vec<u32> = self
                .targets
                .iter()
                .filter(|(_, s)| {
                    s.open
                        .as_ref()
                        .is_some_and(|v| (k.t - v.last_t) as f64 * 1e-9 > self.cfg.visit_gap_s)
                })
                .map(|(id, _)| *id)
                .collect();
            for id in due {
                self.close_visit(id);
            }
        }
        self.add_gnss_factors(kf);
        self.geometric_loop(kf);
        let update = self.graph.update(&self.solver);
        if let Update::Incremental(r) = &update {
            self.counters.updates += 1;
            self.counters.full_reorders += u64::from(r.full_reorder);
            // A factor the solver could not take is out of the graph: a refusal.
            self.counters.graph_refusals += r.rejected.len() as u64;
        }
        let c = self.correction();
        self.t_map_odom = c.t_map_odom;
        self.update_seconds.push(started.elapsed().as_secs_f64());
        Some(c)
    }

    fn correction(&self) -> Correction {
        let Some(last) = self.keyframes.last() else {
            return Correction::identity();
        };
        let x = self.graph.pose(last.node).unwrap_or(last.t_odom);
        Correction {
            t: last.t,
            t_map_odom: x * last.t_odom.inverse(),
            keyframe_odom: last.t_odom,
            covariance: tangent::graph_to_frontend(&x, &self.belief),
            corrected: self.corrected,
        }
    }

    /// The tags heard within the window before `t`, at the position the backend takes for
    /// each (survey, else broadcast); duplicate ids left out.
    fn heard(&self, t: TimeNs) -> Vec<HeardTag> {
        let window = (self.cfg.beacon_window_s * 1e9) as TimeNs;
        let mut out: Vec<HeardTag> = Vec::new();
        for &(tb, id) in self.beacons.iter().rev() {
            if t - tb > window {
                break;
            }
            if out.iter().any(|h| h.id == id) {
                continue;
            }
            let Some(st) = self.targets.get(&id) else {
                continue;
            };
            if st.duplicate {
                continue;
            }
            if let Some(position_g) = self.survey.get(id).or(st.broadcast) {
                out.push(HeardTag { id, position_g });
            }
        }
        out
    }

    fn identify_spheres(&mut self, kf: usize, k: &Keyframe) {
        if k.spheres.is_empty() {
            return;
        }
        self.counters.spheres_seen += k.spheres.len() as u64;
        let x = self
            .graph
            .pose(self.keyframes[kf].node)
            .unwrap_or(k.t_odom_body);
        let r = x.rotation.to_rotation_matrix().into_inner();
        let floor = Matrix3::identity() * self.cfg.sighting_sigma_floor_m.powi(2);
        let survey = Matrix3::identity() * self.survey_sigma_m.powi(2);
        // Drift the frontend's covariance may not show (a calibration error, a degenerate
        // stretch): allowed in the gate only, growing with the distance since the last fix.
        let drift = Matrix3::identity()
            * (self.cfg.target_gate_drift_fraction * (self.travelled_m - self.travelled_at_fix_m))
                .powi(2);
        let sightings: Vec<(Vector3<f64>, Matrix3<f64>)> = k
            .spheres
            .iter()
            .map(|s| (s.centre, s.covariance + floor))
            .collect();
        let predicted: Vec<PredictedSphere> = sightings
            .iter()
            .map(|(c, cov)| {
                let h = position_jacobian(&r, c);
                PredictedSphere {
                    position_g: (x * Point3::from(*c)).coords,
                    covariance: h * self.belief * h.transpose()
                        + r * cov * r.transpose()
                        + survey
                        + drift,
                }
            })
            .collect();
        let tags = self.heard(k.t);
        let outcomes = targets::identify(&predicted, &tags, self.cfg.target_gate_chi2);
        for ((centre, covariance), outcome) in sightings.into_iter().zip(outcomes) {
            match outcome {
                Outcome::Identified { id, .. } => {
                    self.counters.spheres_identified += 1;
                    let st = self.targets.entry(id).or_default();
                    st.sightings.push(Sighting {
                        kf,
                        centre,
                        covariance,
                    });
                    let n = st.sightings.len() - 1;
                    match &mut st.open {
                        Some(v) => {
                            v.last_t = k.t;
                            if covariance.trace() < st.sightings[v.best].covariance.trace() {
                                v.best = n;
                            }
                        }
                        None => {
                            st.open = Some(Visit {
                                best: n,
                                last_t: k.t,
                            })
                        }
                    }
                }
                Outcome::Ambiguous => self.counters.spheres_ambiguous += 1,
                Outcome::Untagged => self.counters.spheres_untagged += 1,
                Outcome::Disagrees {
                    nearest,
                    distance_m,
                } => {
                    self.counters.spheres_disagreeing += 1;
                    if let Some(st) = self.targets.get_mut(&nearest) {
                        st.disagreements += 1;
                        st.max_disagreement_m = st.max_disagreement_m.max(distance_m);
                    }
                }
            }
        }
    }

    /// Ends a target's open visit: one position factor at its best sighting, and a loop to the
    /// target's earlier visit.
    fn close_visit(&mut self, id: u32) {
        let Some(st) = self.targets.get_mut(&id) else {
            return;
        };
        let Some(v) = st.open.take() else { return };
        let best = st.sightings[v.best];
        let earlier = st.visits.last().map(|&i| st.sightings[i]);
        st.visits.push(v.best);
        let Some(q) = self.survey.get(id).or(st.broadcast) else {
            return;
        };
        let node = self.keyframes[best.kf].node;
        let x = self.graph.pose(node).unwrap_or(Isometry3::identity());
        let r = x.rotation.to_rotation_matrix().into_inner();
        let noise =
            r * best.covariance * r.transpose() + Matrix3::identity() * self.survey_sigma_m.powi(2);
        if let Some(info) = noise.try_inverse() {
            let f = Factor::position(node, best.centre, q, info)
                .with_kernel(Kernel::Huber(self.cfg.position_huber));
            if self.graph.add_factor(f).is_ok() {
                self.counters.target_factors += 1;
                self.travelled_at_fix_m = self.travelled_m;
                if let Some(st) = self.targets.get_mut(&id) {
                    st.factors += 1;
                }
                self.corrected = true;
                self.fix_belief(best.kf, &best.centre, &q, &noise);
            } else {
                self.counters.graph_refusals += 1;
            }
        }
        if let Some(old) = earlier
            && self.use_loops
        {
            self.try_loop(id, old.kf, best.kf);
        }
    }

    /// A position fix on keyframe `kf` as a Kalman update of the newest pose's covariance: the
    /// fix's point carried to the newest keyframe by the frontend's motion, its noise grown by
    /// the odometry in between.
    fn fix_belief(
        &mut self,
        kf: usize,
        p_rel: &Vector3<f64>,
        _q: &Vector3<f64>,
        noise: &Matrix3<f64>,
    ) {
        let Some(newest) = self.keyframes.last() else {
            return;
        };
        let old = &self.keyframes[kf];
        let rel = newest.t_odom.inverse() * old.t_odom;
        let c = (rel * Point3::from(*p_rel)).coords;
        let (_, growth) = tangent::odometry_between(
            &old.t_odom,
            &old.covariance,
            &newest.t_odom,
            &newest.covariance,
            &self.floor,
        );
        let x = self.graph.pose(newest.node).unwrap_or(newest.t_odom);
        let r = x.rotation.to_rotation_matrix().into_inner();
        let h = position_jacobian(&r, &c);
        let r_noise = noise + h * growth * h.transpose();
        let s = h * self.belief * h.transpose() + r_noise;
        let Some(s_inv) = s.try_inverse() else { return };
        let gain = self.belief * h.transpose() * s_inv;
        let i_kh = Matrix6::identity() - gain * h;
        // Joseph form: stays symmetric positive definite.
        self.belief = i_kh * self.belief * i_kh.transpose() + gain * r_noise * gain.transpose();
    }

    fn add_gnss_factors(&mut self, kf: usize) {
        let Some(g) = self.gnss.pop_back() else {
            return;
        };
        // The newest fix only; those before it since the last keyframe are skipped.
        self.counters.gnss_fixes_skipped += self.gnss.len() as u64;
        self.gnss.clear();
        let min_dt = (self.cfg.gnss_min_interval_s * 1e9) as TimeNs;
        if self.last_gnss_t.is_some_and(|t| g.t - t < min_dt) {
            self.counters.gnss_fixes_skipped += 1;
            return;
        }
        let rec = &self.keyframes[kf];
        let p_rel = (rec.t_odom.inverse() * Point3::from(g.antenna_odom)).coords;
        let floor = Matrix3::identity() * self.cfg.gnss_sigma_floor_m.powi(2);
        let noise = g.covariance_g + floor;
        let Some(info) = noise.try_inverse() else {
            self.counters.gnss_fixes_skipped += 1;
            return;
        };
        let f = Factor::position(rec.node, p_rel, g.position_g, info)
            .with_kernel(Kernel::Huber(self.cfg.position_huber));
        if self.graph.add_factor(f).is_ok() {
            self.counters.gnss_factors += 1;
            self.travelled_at_fix_m = self.travelled_m;
            self.last_gnss_t = Some(g.t);
            self.corrected = true;
            self.fix_belief(kf, &p_rel, &g.position_g, &noise);
        } else {
            self.counters.graph_refusals += 1;
        }
    }

    /// Registers keyframe `new` against the submap around keyframe `old` (both saw target
    /// `id`); an accepted registration becomes a loop factor.
    fn try_loop(&mut self, id: u32, old: usize, new: usize) {
        self.try_loop_with(Some(id), old, new, 0.0);
    }

    /// As [`Self::try_loop`], confirmed by target `id` or (without one) only when the
    /// registration's weakest direction is at least `min_weakest`.
    fn try_loop_with(&mut self, id: Option<u32>, old: usize, new: usize, min_weakest: f64) {
        let (t_old, t_new) = (self.keyframes[old].t, self.keyframes[new].t);
        if ((t_new - t_old) as f64 * 1e-9) < self.cfg.loop_min_separation_s {
            return;
        }
        self.counters.loop_candidates += 1;
        let (Some(x_old), Some(x_new)) = (
            self.graph.pose(self.keyframes[old].node),
            self.graph.pose(self.keyframes[new].node),
        ) else {
            return;
        };
        let guess = x_old.inverse() * x_new;
        let lo = old.saturating_sub(self.cfg.loop_submap_keyframes);
        let hi = (old + self.cfg.loop_submap_keyframes).min(self.keyframes.len() - 1);
        let mut submap = Vec::new();
        for m in lo..=hi {
            // Only the earlier visit: keyframes of the new one are not the old place.
            if m >= new || self.keyframes[m].t > t_old + (t_new - t_old) / 2 {
                continue;
            }
            let Some(xm) = self.graph.pose(self.keyframes[m].node) else {
                continue;
            };
            let rel = x_old.inverse() * xm;
            submap.extend(
                self.keyframes[m]
                    .points
                    .iter()
                    .map(|q| (rel * Point3::new(q[0] as f64, q[1] as f64, q[2] as f64)).coords),
            );
        }
        let scan: Vec<Vector3<f64>> = self.keyframes[new]
            .points
            .iter()
            .map(|q| Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64))
            .collect();
        match loops::register(&scan, &submap, &guess, &self.loop_params) {
            Ok(res) if res.weakest < min_weakest => {
                self.counters.geometric_loops_ambiguous += 1;
                self.refuse_loop("ambiguous");
            }
            Ok(_) if id.is_none() && self.tags_name_other_places(old, new) => {
                self.counters.geometric_loops_wrong_place += 1;
                self.refuse_loop("wrong_place");
            }
            Ok(res) => {
                let f = Factor::between(
                    self.keyframes[old].node,
                    self.keyframes[new].node,
                    res.t_old_new,
                    symmetric(&res.information),
                )
                .with_kernel(Kernel::Huber(self.cfg.loop_huber));
                match self.graph.add_factor(f) {
                    Ok(_) => {
                        self.counters.loop_factors += 1;
                        self.corrected = true;
                        if let Some(st) = id.and_then(|id| self.targets.get_mut(&id)) {
                            st.loops += 1;
                        }
                        tracing::debug!(
                            ?id,
                            rms = res.rms_m,
                            inliers = res.inliers,
                            weakest = res.weakest,
                            "backend: loop closed"
                        );
                    }
                    Err(_) => self.refuse_loop("not_positive_definite"),
                }
            }
            Err(why) => self.refuse_loop(refusal_name(why)),
        }
    }

    /// A geometric loop candidate for keyframe `kf`: the nearest earlier keyframe (current
    /// estimates) within the radius and the time separation; accepted only when unambiguous and
    /// not named another place by the tags heard.
    fn geometric_loop(&mut self, kf: usize) {
        let r = self.cfg.geometric_loop_radius_m;
        if !self.use_loops
            || r <= 0.0
            || self.travelled_m - self.last_geometric_m < self.cfg.geometric_loop_every_m
        {
            return;
        }
        let Some(x) = self.graph.pose(self.keyframes[kf].node) else {
            return;
        };
        let sep = (self.cfg.loop_min_separation_s * 1e9) as TimeNs;
        let t = self.keyframes[kf].t;
        let nearest = self.keyframes[..kf]
            .iter()
            .enumerate()
            .filter(|(_, o)| t - o.t >= sep)
            .filter_map(|(j, o)| {
                let d = (self.graph.pose(o.node)?.translation.vector - x.translation.vector).norm();
                (d <= r).then_some((j, d))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1));
        let Some((old, _)) = nearest else { return };
        self.last_geometric_m = self.travelled_m;
        let before = self.counters.loop_factors;
        self.try_loop_with(None, old, kf, self.cfg.geometric_loop_min_weakest);
        if self.counters.loop_factors > before {
            self.counters.geometric_loops += 1;
        }
    }

    /// Both keyframes heard tags and none in common: they are not one place, however alike
    /// their scans. (A tag heard at one visit only, or none heard, says nothing.)
    fn tags_name_other_places(&self, a: usize, b: usize) -> bool {
        let (ta, tb) = (&self.keyframes[a].tags, &self.keyframes[b].tags);
        !ta.is_empty() && !tb.is_empty() && !ta.iter().any(|id| tb.contains(id))
    }

    fn refuse_loop(&mut self, why: &str) {
        *self
            .counters
            .loops_refused
            .entry(why.to_string())
            .or_default() += 1;
    }
}

fn refusal_name(r: LoopRefusal) -> &'static str {
    match r {
        LoopRefusal::TooFewPoints => "too_few_points",
        LoopRefusal::DidNotConverge => "did_not_converge",
        LoopRefusal::FewInliers => "few_inliers",
        LoopRefusal::PoorFit => "poor_fit",
        LoopRefusal::TooLargeCorrection => "too_large_correction",
    }
}

/// `∂(X ⊕ ξ · c)/∂ξ` for the graph tangent: `[R, −R [c]×]`.
fn position_jacobian(r: &Matrix3<f64>, c: &Vector3<f64>) -> nalgebra::Matrix3x6<f64> {
    let mut h = nalgebra::Matrix3x6::zeros();
    h.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    h.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-r * so3::hat(c)));
    h
}

fn symmetric(m: &Matrix6<f64>) -> Matrix6<f64> {
    (m + m.transpose()) * 0.5
}

/// The inverse of a covariance, if it is symmetric positive definite.
fn information(cov: &Matrix6<f64>) -> Option<Matrix6<f64>> {
    let c = symmetric(cov).cholesky()?;
    let info = symmetric(&c.inverse());
    info.iter().all(|v| v.is_finite()).then_some(info)
}

/// The correction `T_map_odom` over time from the optimised keyframes: at a keyframe its own
/// (`X_k · T_odom_k⁻¹`), between two keyframes interpolated on SE(3) by time, before the first
/// and after the last held.
pub struct CorrectionTrack {
    at: Vec<(TimeNs, Isometry3<f64>)>,
}

impl CorrectionTrack {
    /// From `(t, X_k, T_odom_k)` in time order.
    pub fn new(keyframes: &[(TimeNs, Isometry3<f64>, Isometry3<f64>)]) -> Self {
        Self {
            at: keyframes
                .iter()
                .map(|(t, x, o)| (*t, x * o.inverse()))
                .collect(),
        }
    }

    pub fn at(&self, t: TimeNs) -> Isometry3<f64> {
        let k = self.at.partition_point(|(tk, _)| *tk <= t);
        match (
            k.checked_sub(1).map(|i| self.at[i]),
            self.at.get(k).copied(),
        ) {
            (None, None) => Isometry3::identity(),
            (None, Some((_, c))) | (Some((_, c)), None) => c,
            (Some((t0, c0)), Some((t1, c1))) => {
                let a = (t - t0) as f64 / (t1 - t0).max(1) as f64;
                c0 * se3::exp(&(se3::log(&(c0.inverse() * c1)) * a))
            }
        }
    }
}
