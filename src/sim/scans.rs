//! Which LiDAR scans to cast in a generation window, with the faults applied (dropouts, decoy
//! visibility), each scan on its own RNG stream so the parallel casting is deterministic.
//! The ray casting itself is `lidar::Lidar::scan` (parallel over columns inside a scan).

use super::imu::streams;
use super::lidar::{Lidar, ScanOptions};
use super::motion::Motion;
use super::output::Counts;
use super::scenario::Scenario;
use super::world::World;
use crate::sensors::{Measurement, TimeNs};
use anyhow::Result;
use rayon::prelude::*;

/// One scan to cast: sensor index, scan index, start time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScanJob {
    pub sensor: usize,
    pub index: i64,
    pub t0: TimeNs,
    pub decoys_visible: bool,
}

impl ScanJob {
    /// The scan's RNG stream id.
    pub fn stream(&self) -> u64 {
        streams::LIDAR_STREAM_BASE + ((self.sensor as u64) << 32) + self.index as u64
    }

    /// The seed of this scan's noise: the scenario seed mixed with the stream id (SplitMix64
    /// finaliser), so scans of different sensors and indices never share a stream.
    pub fn rng_seed(&self, seed: u64) -> u64 {
        let mut z = seed ^ self.stream().wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

pub struct LidarSynth<'w> {
    world: &'w World,
    lidars: Vec<Lidar>,
    scenario: Scenario,
    periods: Vec<TimeNs>,
    start: TimeNs,
    end: TimeNs,
}

impl<'w> LidarSynth<'w> {
    pub fn new(scenario: &Scenario, world: &'w World, motion: &Motion) -> Result<Self> {
        let lidars = scenario
            .spec
            .sensors
            .lidars
            .iter()
            .enumerate()
            .map(|(i, l)| {
                Ok(
                    Lidar::new(l, &format!("sensors.lidars[{i}]"))?.with_reality(
                        scenario.spec.reality.lidar(&l.name),
                        &scenario.spec.reality.movers,
                        motion.start_ns(),
                    ),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let periods = lidars.iter().map(|l| l.period_ns()).collect();
        Ok(Self {
            world,
            lidars,
            scenario: scenario.clone(),
            periods,
            start: motion.start_ns(),
            end: motion.end_ns(),
        })
    }

    /// The scans of every sensor whose sweep ends (= is received) in [w0, w1), minus those a
    /// dropout fault removes (counted).
    pub fn jobs(&self, w0: TimeNs, w1: TimeNs, counts: &mut Counts) -> Vec<ScanJob> {
        let faults = &self.scenario.spec.faults;
        let mut jobs = Vec::new();
        for (sensor, &period) in self.periods.iter().enumerate() {
            let name = &self.scenario.spec.sensors.lidars[sensor].name;
            // Sweep k covers [start + k·period, start + (k+1)·period).
            let first = ((w0 - self.start - period) as f64 / period as f64)
                .ceil()
                .max(0.0) as i64;
            let mut k = first;
            loop {
                let t0 = self.start + k * period;
                let t_end = t0 + period;
                if t_end >= w1 || t_end > self.end {
                    break;
                }
                if t_end >= w0 {
                    let rel = (t0 - self.start) as f64 * 1e-9;
                    let dropped = faults.lidar_dropout.iter().any(|d| {
                        d.lidar.as_ref().is_none_or(|n| n == name)
                            && rel >= d.start_s
                            && rel < d.start_s + d.duration_s
                    });
                    if dropped {
                        counts.lidar_scans_dropped += 1;
                    } else {
                        let decoys_visible = faults
                            .decoy
                            .iter()
                            .any(|d| rel >= d.start_s && rel < d.start_s + d.duration_s);
                        jobs.push(ScanJob {
                            sensor,
                            index: k,
                            t0,
                            decoys_visible,
                        });
                    }
                }
                k += 1;
            }
        }
        jobs
    }

    /// Casts the scans that end in [w0, w1) and appends them with their receive time (the end
    /// of the sweep).
    pub fn scans_ending_in(
        &mut self,
        motion: &Motion,
        w0: TimeNs,
        w1: TimeNs,
        out: &mut Vec<(TimeNs, Measurement)>,
        counts: &mut Counts,
    ) -> Result<()> {
        let jobs = self.jobs(w0, w1, counts);
        let seed = self.scenario.spec.seed;
        let pose_at = |t: TimeNs| motion.pose_at_ns(t);
        let scans: Vec<(TimeNs, Measurement)> = jobs
            .par_iter()
            .map(|job| {
                let lidar = &self.lidars[job.sensor];
                let mut scan = lidar.scan(
                    self.world,
                    job.t0,
                    &pose_at,
                    job.rng_seed(seed),
                    ScanOptions {
                        decoys: job.decoys_visible,
                    },
                );
                // A LiDAR clock ahead of the IMU's (`[reality.lidars] time_offset_ms`).
                if let Some(r) = self.scenario.spec.reality.lidar(&lidar.spec().name) {
                    scan.t += r.time_offset_ns();
                }
                (job.t0 + lidar.period_ns(), Measurement::Lidar(scan))
            })
            .collect();
        for (_, m) in &scans {
            if let Measurement::Lidar(scan) = m {
                counts.lidar_scans += 1;
                counts.lidar_points += scan.points.len() as u64;
            }
        }
        out.extend(scans);
        Ok(())
    }
}
