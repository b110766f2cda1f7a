//! UWB tags on the targets: while the vehicle (I) is within range of a target's centre, its tag
//! broadcasts id + surveyed WGS-84 position (+ survey error, + the wrong-tag fault) with an RSSI
//! from the log-distance path-loss model. Tags broadcast at their rate, staggered so two tags
//! never share a stamp.

use super::imu::{normal3, stream_rng, streams};
use super::motion::Motion;
use super::scenario::{ScenarioSpec, UwbSpec, WrongTagFault};
use crate::earth::EnuFrame;
use crate::sensors::{TargetBeacon, TimeNs};
use nalgebra::Vector3;
use rand_chacha::ChaCha20Rng;
use rand_distr::{Distribution, StandardNormal};

/// One tag: truth, what the survey says, when it broadcasts.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Tag {
    pub id: u32,
    /// True centre of the target in G.
    pub centre: [f64; 3],
    /// Surveyed centre in G (truth + survey error): what config.toml and the tag hold.
    pub surveyed: [f64; 3],
    /// Offset of the first broadcast after t = 0, ns.
    pub phase_ns: TimeNs,
}

pub struct BeaconSynth {
    pub tags: Vec<Tag>,
    spec: UwbSpec,
    wrong: Vec<WrongTagFault>,
    period_ns: TimeNs,
    rng: ChaCha20Rng,
}

impl BeaconSynth {
    pub fn new(scenario: &ScenarioSpec) -> Self {
        let spec = scenario.sensors.uwb.clone();
        let period_ns = (1e9 / spec.rate_hz).round() as TimeNs;
        let mut survey_rng = stream_rng(scenario.seed, streams::UWB_SURVEY);
        let n = scenario.network.targets.len().max(1) as TimeNs;
        let tags = scenario
            .network
            .targets
            .iter()
            .enumerate()
            .map(|(k, t)| {
                let fixed = spec
                    .tags
                    .iter()
                    .filter(|g| g.id == t.id)
                    .fold(Vector3::zeros(), |acc, g| {
                        acc + Vector3::from(g.survey_error_m)
                    });
                let random = normal3(&mut survey_rng) * spec.survey_sigma_m;
                let centre = Vector3::from(t.centre);
                Tag {
                    id: t.id,
                    centre: t.centre,
                    surveyed: (centre + fixed + random).into(),
                    phase_ns: period_ns * k as TimeNs / n + 1_000_000,
                }
            })
            .collect();
        Self {
            tags,
            spec,
            wrong: scenario.faults.wrong_tag.clone(),
            period_ns,
            rng: stream_rng(scenario.seed, streams::UWB),
        }
    }

    /// All broadcasts heard with stamps in [t0_ns, t1_ns), appended to `out` in time order.
    pub fn broadcasts(
        &mut self,
        motion: &Motion,
        frame: &EnuFrame,
        t0_ns: TimeNs,
        t1_ns: TimeNs,
        out: &mut Vec<TargetBeacon>,
    ) {
        let start = out.len();
        for tag in &self.tags {
            let base = motion.start_ns() + tag.phase_ns;
            let first = if t0_ns <= base {
                0
            } else {
                (t0_ns - base + self.period_ns - 1) / self.period_ns
            };
            let mut t = base + first * self.period_ns;
            while t < t1_ns {
                let rel = motion.rel_s(t);
                let p = motion.state_at(rel).p;
                let centre = Vector3::from(tag.centre);
                let d = (p - centre).norm();
                // One draw per broadcast slot, heard or not, keeps the stream independent of range.
                let noise: f64 = StandardNormal.sample(&mut self.rng);
                if d <= self.spec.range_m {
                    let mut pos = Vector3::from(tag.surveyed);
                    for w in self.wrong.iter().filter(|w| w.id == tag.id) {
                        let end = w.duration_s.map_or(f64::INFINITY, |d| w.start_s + d);
                        if rel >= w.start_s && rel < end {
                            pos += Vector3::from(w.offset_m);
                        }
                    }
                    let g = frame.to_geodetic(&pos);
                    let rssi = self.spec.rssi_at_1m_dbm
                        - 10.0 * self.spec.path_loss_exponent * d.max(0.1).log10()
                        + self.spec.rssi_noise_db * noise;
                    out.push(TargetBeacon {
                        t,
                        id: tag.id,
                        latitude_deg: g.lat_deg(),
                        longitude_deg: g.lon_deg(),
                        height_m: g.h,
                        rssi_dbm: rssi as f32,
                    });
                }
                t += self.period_ns;
            }
        }
        out[start..].sort_by_key(|b| (b.t, b.id));
    }
}
