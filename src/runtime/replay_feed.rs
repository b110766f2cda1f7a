//! `minenav run --replay LOG [--speed X]`: a recorded MCAP log in place of the live drivers.
//! One thread reads the log and hands each measurement to the queue its live driver would use,
//! at the pace it was recorded (`speed` times faster), so everything downstream — merge,
//! estimator, publisher — runs exactly as in the vehicle.

use super::queue::Sender;
use crate::log::LogReader;
use crate::sensors::Measurement;
use anyhow::Result;
use minenav_drivers::health::Health;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The queues of one replay, by measurement kind.
pub struct ReplayQueues {
    pub imu: (Sender, Arc<Health>),
    pub wheel: (Sender, Arc<Health>),
    pub beacon: (Sender, Arc<Health>),
    pub gnss: (Sender, Arc<Health>),
    /// Per LiDAR name, in config order.
    pub lidars: Vec<(String, Sender, Arc<Health>)>,
}

/// Feeds `log` into the queues, from after time `from` (ns; a resumed state's) if given;
/// returns when the log ends or the runtime stops.
pub fn feed(log: &Path, speed: f64, from: Option<i64>, q: ReplayQueues) -> Result<()> {
    let reader = LogReader::open(log)?;
    let mut start: Option<(i64, Instant)> = None;
    let mut skipped = 0u64;
    for item in reader.messages()? {
        let msg = match item {
            Ok(m) => m,
            Err(e) => {
                q.imu.1.add_bad_frame(1);
                tracing::warn!("replay: {e:#} (message skipped)");
                continue;
            }
        };
        let m = msg.measurement;
        if matches!(m, Measurement::Truth(_)) {
            continue;
        }
        let t = m.time();
        if from.is_some_and(|f| t <= f) {
            skipped += 1;
            continue;
        }
        if skipped > 0 && start.is_none() {
            tracing::info!(
                "replay: resumed state at {:.3} s: the {skipped} messages before it skipped",
                from.unwrap_or_default() as f64 * 1e-9
            );
        }
        let (t0, wall0) = *start.get_or_insert((t, Instant::now()));
        let due = wall0 + Duration::from_secs_f64(((t - t0).max(0) as f64 * 1e-9) / speed);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        let (tx, health) = match &m {
            Measurement::Imu(_) => (&q.imu.0, &q.imu.1),
            Measurement::Wheel(_) => (&q.wheel.0, &q.wheel.1),
            Measurement::Beacon(_) => (&q.beacon.0, &q.beacon.1),
            Measurement::Gnss(_) => (&q.gnss.0, &q.gnss.1),
            Measurement::Lidar(scan) => match q.lidars.iter().find(|(n, _, _)| *n == scan.sensor) {
                Some((_, tx, h)) => (tx, h),
                None => {
                    // A LiDAR the config does not list: the estimator counts it.
                    match q.lidars.first() {
                        Some((_, tx, h)) => (tx, h),
                        None => continue,
                    }
                }
            },
            Measurement::Truth(_) => continue,
        };
        health.add_good(1);
        if !tx.send(m) {
            break;
        }
    }
    Ok(())
}
