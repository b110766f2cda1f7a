//! Targets while localizing (issue 18): the spheres a sweep sees, identified by the tags heard,
//! correct the pose against the survey — the relocalization a saved map alone cannot give in a
//! roadway that looks the same every metre.
//!
//! A sphere is a heard tag's target when the position the filter predicts for it agrees with
//! the tag's under the χ² gate of the prediction's covariance (`backend::targets::identify`,
//! the backend's rule); it then updates the filter ([`TargetSighting`]). When tags are heard
//! and no sphere fits any — the filter is confidently somewhere else: a start typed wrong, a
//! lock onto the wrong stretch of a uniform roadway — the spheres and tags alone, with the
//! filter's attitude, give the position (`start_from_targets`, the start's rule: unambiguous or
//! nothing); when [`CONFIRM_SWEEPS`] sweeps in a row give the same correction (within the
//! association gate), the vehicle is put there (relocalized), counted and logged. One sweep
//! never moves it: a decoy seen once, or a tag heard past a wall, must not.

use crate::backend::targets::{HeardTag, Outcome, PredictedSphere, identify};
use crate::filter::target::TargetSighting;
use crate::filter::{Eskf, Gate, UpdateOutcome, idx};
use crate::sensors::TimeNs;
use crate::targets::start::{Sighting, SightingAccumulator, Tag, start_from_targets};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

/// Sweeps in a row that must agree on a relocalization: half a second at 10 Hz.
pub const CONFIRM_SWEEPS: u32 = 5;

#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct TargetFixCounters {
    /// Spheres seen while tags were heard, and those of them identified.
    pub spheres_seen: u64,
    pub spheres_identified: u64,
    /// Identified spheres that updated the filter; refused by its gate.
    pub updates: u64,
    pub updates_refused: u64,
    /// Spheres no heard tag fitted, ambiguous ones, and spheres seen with no tag heard.
    pub spheres_disagreeing: u64,
    pub spheres_ambiguous: u64,
    pub spheres_untagged: u64,
    /// Times the vehicle was put where the targets say it is.
    pub relocalizations: u64,
    /// The largest relocalization, m.
    pub relocalization_max_m: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetFixConfig {
    /// Tags heard this long before a sweep are in range, ns.
    pub window_ns: i64,
    /// Identification gate, χ² (3 dof).
    pub gate_chi2: f64,
    /// Sphere/tag pairings whose implied positions agree within this, m.
    pub association_gate_m: f64,
    pub survey_sigma_m: f64,
    /// Detections of one sweep closer than this are one sphere (two LiDARs seeing it), m.
    pub merge_m: f64,
}

/// What a sweep's spheres did to the filter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FixOutcome {
    None,
    Updated,
    /// The targets disagree with the pose and a relocalization waits for its confirmation:
    /// the pose is in doubt.
    Disputed,
    /// The position was replaced: by this much, m.
    Relocalized(f64),
}

pub struct TargetFix {
    cfg: TargetFixConfig,
    tags: Vec<(TimeNs, HeardTag)>,
    /// The correction the targets disagree by (G, m) and the sweeps in a row that gave it.
    pending: Option<(Vector3<f64>, u32)>,
    pub counters: TargetFixCounters,
}

impl TargetFix {
    pub fn new(cfg: TargetFixConfig) -> Self {
        Self {
            cfg,
            tags: Vec::new(),
            pending: None,
            counters: TargetFixCounters::default(),
        }
    }

    /// A tag heard at `t`, its target at `position_g`.
    pub fn hear(&mut self, t: TimeNs, id: u32, position_g: Vector3<f64>) {
        self.tags.retain(|(_, h)| h.id != id);
        self.tags.push((t, HeardTag { id, position_g }));
    }

    /// A sweep at `t` saw `spheres` (centre and covariance, in I at `t`).
    pub fn sweep(
        &mut self,
        f: &mut Eskf,
        t: TimeNs,
        spheres: &[(Vector3<f64>, Matrix3<f64>)],
    ) -> FixOutcome {
        let window = self.cfg.window_ns;
        self.tags.retain(|(heard, _)| t - *heard <= window);
        let mut merged = SightingAccumulator::new(self.cfg.merge_m);
        for (c, cov) in spheres {
            merged.add(c, cov);
        }
        let spheres = merged.sightings();
        if spheres.is_empty() {
            return FixOutcome::None;
        }
        if self.tags.is_empty() {
            self.counters.spheres_untagged += spheres.len() as u64;
            return FixOutcome::None;
        }
        self.counters.spheres_seen += spheres.len() as u64;
        let tags: Vec<HeardTag> = self.tags.iter().map(|(_, h)| *h).collect();
        let models: Vec<TargetSighting> = spheres
            .iter()
            .map(|s| TargetSighting {
                centre_i: s.centre,
                covariance_i: s.covariance,
                target_g: Vector3::zeros(),
                survey_sigma_m: self.cfg.survey_sigma_m,
            })
            .collect();
        let predicted: Vec<PredictedSphere> = models
            .iter()
            .map(|m| {
                let h = m.jacobian(&f.x);
                PredictedSphere {
                    position_g: m.predicted(&f.x),
                    covariance: h * f.p * h.transpose() + m.noise(&f.x),
                }
            })
            .collect();
        let mut updated = false;
        let mut disagreeing = Vec::new();
        for ((mut m, outcome), s) in models
            .into_iter()
            .zip(identify(&predicted, &tags, self.cfg.gate_chi2))
            .zip(&spheres)
        {
            match outcome {
                Outcome::Identified { id, .. } => {
                    self.counters.spheres_identified += 1;
                    m.target_g = tags
                        .iter()
                        .find(|h| h.id == id)
                        .map_or(m.target_g, |h| h.position_g);
                    match f.update_gated(&mut m, 2, Gate::Total(self.cfg.gate_chi2)) {
                        UpdateOutcome::Accepted { .. } => {
                            self.counters.updates += 1;
                            updated = true;
                        }
                        _ => self.counters.updates_refused += 1,
                    }
                }
                Outcome::Ambiguous => self.counters.spheres_ambiguous += 1,
                Outcome::Untagged => self.counters.spheres_untagged += 1,
                Outcome::Disagrees { .. } => {
                    self.counters.spheres_disagreeing += 1;
                    disagreeing.push(*s);
                }
            }
        }
        if updated {
            self.pending = None;
            return FixOutcome::Updated;
        }
        if disagreeing.is_empty() {
            return FixOutcome::None;
        }
        self.relocalize(f, &disagreeing, &tags)
    }

    /// Spheres no heard tag fitted: where they and the tags put the vehicle, once
    /// `CONFIRM_SWEEPS` sweeps in a row agree.
    fn relocalize(&mut self, f: &mut Eskf, spheres: &[Sighting], tags: &[HeardTag]) -> FixOutcome {
        let r = f.x.nav.r;
        let attitude_cov_g = r * f.p.fixed_view::<3, 3>(idx::TH, idx::TH) * r.transpose();
        let tags: Vec<Tag> = tags
            .iter()
            .map(|h| Tag {
                id: h.id,
                position: h.position_g,
            })
            .collect();
        let Ok(fix) = start_from_targets(
            spheres,
            &tags,
            &r,
            &attitude_cov_g,
            self.cfg.survey_sigma_m,
            self.cfg.association_gate_m,
        ) else {
            self.pending = None;
            return FixOutcome::None;
        };
        let correction = fix.position - f.x.nav.p;
        let sweeps = match self.pending {
            Some((c, n)) if (c - correction).norm() < self.cfg.association_gate_m => n + 1,
            _ => 1,
        };
        if sweeps < CONFIRM_SWEEPS {
            self.pending = Some((correction, sweeps));
            return FixOutcome::Disputed;
        }
        self.pending = None;
        f.relocate(fix.position, fix.covariance);
        let moved = correction.norm();
        self.counters.relocalizations += 1;
        self.counters.relocalization_max_m = self.counters.relocalization_max_m.max(moved);
        tracing::warn!(
            targets = ?fix.target_ids,
            "localizing: the targets put the vehicle {moved:.2} m from where the filter had it: \
             relocalized"
        );
        FixOutcome::Relocalized(moved)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ImuConfig, WheelConfig};
    use crate::earth::{EnuFrame, Geodetic};
    use crate::filter::{Cov, ProcessNoise, State};
    use crate::ins::Mechanization;
    use crate::lidar::OdometryConfig;
    use crate::math::so3;

    const S: TimeNs = 1_000_000_000;

    /// A filter at (10, 0, 1), position known to 1 cm, the rest exactly (the gain closed-form).
    fn filter() -> Eskf {
        let x = State::new(
            Vector3::new(10.0, 0.0, 1.0),
            so3::exp(&Vector3::new(0.0, 0.0, 0.3)),
            Vector3::zeros(),
        );
        let mut p = Cov::identity() * 1e-14;
        for k in 0..3 {
            p[(idx::P + k, idx::P + k)] = 1e-4;
        }
        let noise = ProcessNoise::from_config(
            &ImuConfig::default(),
            &WheelConfig::default(),
            &OdometryConfig::default(),
        );
        let frame = EnuFrame::new(Geodetic::from_degrees(39.0, 110.0, 1000.0));
        Eskf::new(x, p, Mechanization::new(frame, true), noise)
    }

    fn fix() -> TargetFix {
        TargetFix::new(TargetFixConfig {
            window_ns: 5 * S,
            gate_chi2: 16.27,
            association_gate_m: 0.5,
            survey_sigma_m: 0.02,
            merge_m: 0.3,
        })
    }

    /// The sphere of target `q` as a vehicle truly at `p` sees it (in I), 1 cm noise.
    fn seen(f: &Eskf, p: Vector3<f64>, q: Vector3<f64>) -> (Vector3<f64>, Matrix3<f64>) {
        (f.x.nav.r.transpose() * (q - p), Matrix3::identity() * 1e-4)
    }

    #[test]
    fn an_agreeing_target_updates_and_a_disagreeing_one_relocalizes_only_when_confirmed() {
        let q = Vector3::new(14.0, 2.0, 1.5);
        let mut f = filter();
        let mut t = fix();
        let s = seen(&f, f.x.nav.p, q);
        assert_eq!(t.sweep(&mut f, S, &[s]), FixOutcome::None);
        assert_eq!(t.counters.spheres_untagged, 1, "no tag heard yet");
        t.hear(S, 7, q);
        // Seen from 3 cm beside where the filter is: an update pulls it there.
        let p_before = f.x.nav.p;
        let truth = p_before + Vector3::new(0.0, 0.03, 0.0);
        let s = seen(&f, truth, q);
        assert_eq!(t.sweep(&mut f, S, &[s, s]), FixOutcome::Updated);
        assert_eq!(
            t.counters.updates, 1,
            "two detections of one sphere are one"
        );
        // The Kalman gain of a 1 cm prior against the fused detection (two of 1 cm: 0.5e-4 m²)
        // and the survey (2 cm): 1e-4 / (1e-4 + 0.5e-4 + 4e-4) of the 3 cm.
        let moved = f.x.nav.p - p_before;
        assert!((moved.y - 0.03 / 5.5).abs() < 1e-4, "{moved:?}");
        assert!(moved.x.abs() < 1e-4 && moved.z.abs() < 1e-4, "{moved:?}");

        // The vehicle is truly 3 m further along: the target disagrees with the filter's 1 cm.
        let truth = f.x.nav.p + Vector3::new(3.0, 0.0, 0.0);
        let p0 = f.x.nav.p;
        for k in 0..CONFIRM_SWEEPS - 1 {
            let s = seen(&f, truth, q);
            assert_eq!(t.sweep(&mut f, S + k as i64, &[s]), FixOutcome::Disputed);
            assert_eq!(f.x.nav.p, p0, "unconfirmed: not moved");
        }
        // One sweep that disagrees differently (a decoy) starts the count again.
        let decoy = seen(&f, truth + Vector3::new(0.0, 1.5, 0.0), q);
        assert_eq!(t.sweep(&mut f, 2 * S, &[decoy]), FixOutcome::Disputed);
        for k in 0..CONFIRM_SWEEPS - 1 {
            let s = seen(&f, truth, q);
            assert_eq!(
                t.sweep(&mut f, 2 * S + k as i64, &[s]),
                FixOutcome::Disputed
            );
        }
        let s = seen(&f, truth, q);
        let FixOutcome::Relocalized(moved) = t.sweep(&mut f, 3 * S, &[s]) else {
            panic!("not relocalized: {:?}", t.counters);
        };
        assert!((moved - 3.0).abs() < 0.01, "{moved}");
        assert!((f.x.nav.p - truth).norm() < 0.01);
        assert_eq!(t.counters.relocalizations, 1);
        // Now the target agrees again.
        let s = seen(&f, truth, q);
        assert_eq!(t.sweep(&mut f, 3 * S, &[s]), FixOutcome::Updated);
        // Tags older than the window are not in range.
        assert_eq!(t.sweep(&mut f, 7 * S, &[s]), FixOutcome::None);
        assert_eq!(t.counters.spheres_untagged, 2);
    }
}
