//! Whether a saved map holds the vehicle (localization, `crate::localize`): `MAP_LOCKED`.
//!
//! A sweep locks when it registered against the frozen map and the map's planes explained at
//! least `min_match_fraction` of its LiDAR returns (the share of the scanner's view: the
//! downsampled points weighted by the returns of their voxels; unweighted, the far field a
//! long roadway shows outnumbers the walls beside the vehicle, and a changed stretch all
//! around the vehicle still looks like a match). The pose stays locked for `unlock_after_s` after
//! the last locked sweep; then it is unlocked (counted, logged: "the map does not match here")
//! and the next locked sweep re-locks it (counted, logged). A sweep locks only while the
//! filter knows its position to a third of the registration's reach
//! (`max_neighbour_distance_m`) and the targets do not dispute it (`target_fix`): farther off,
//! the sweep may fit the wrong stretch of a roadway that looks the same every metre, and the
//! map explaining it says nothing about where it is.

use crate::localize::ModeConfig;
use crate::sensors::TimeNs;
use serde::Serialize;

/// The lock's counters (in the replay's summary, under the LiDAR's).
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct LockCounters {
    /// Sweeps registered with the map explaining enough of them.
    pub sweeps_locked: u64,
    /// Sweeps the map explained too little of (not used).
    pub sweeps_mismatch: u64,
    /// Sweeps registered while the filter's position was too uncertain to say which stretch of
    /// the map they fitted (a roadway looks the same every metre), or disputed by the targets
    /// (a relocalization waiting for its confirmation): used, not locked.
    pub sweeps_position_uncertain: u64,
    /// Times the lock was lost, and regained after a loss.
    pub unlocks: u64,
    pub relocks: u64,
    /// Time of the first lock, s (`None`: never locked).
    pub first_lock_s: Option<f64>,
    /// The smallest and the mean fraction of a sweep's points the map explained, over the
    /// sweeps that were registered or refused as a mismatch.
    pub match_fraction_min: f64,
    pub match_fraction_mean: f64,
    #[serde(skip)]
    fraction_sum: f64,
    #[serde(skip)]
    fraction_n: u64,
}

/// What a sweep changed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LockChange {
    None,
    /// The first lock, or a lock after a loss.
    Locked,
    /// No locked sweep for `unlock_after_s`.
    Unlocked,
}

pub struct MapLock {
    pub min_match_fraction: f64,
    unlock_after_ns: i64,
    last_locked: Option<TimeNs>,
    locked: bool,
    pub counters: LockCounters,
}

impl MapLock {
    pub fn new(mode: &ModeConfig) -> Self {
        Self {
            min_match_fraction: mode.min_match_fraction,
            unlock_after_ns: (mode.unlock_after_s * 1e9) as i64,
            last_locked: None,
            locked: false,
            counters: LockCounters {
                match_fraction_min: 1.0,
                ..LockCounters::default()
            },
        }
    }

    /// Locked at `t`: a locked sweep within `unlock_after_s` before it.
    pub fn locked_at(&self, t: TimeNs) -> bool {
        self.last_locked
            .is_some_and(|l| t >= l && t - l <= self.unlock_after_ns)
    }

    /// A sweep at `t`: whether it registered (its update accepted), and the fraction of its
    /// points the map explained (`None`: no registration was tried).
    pub fn sweep(&mut self, t: TimeNs, registered: bool, fraction: Option<f64>) -> LockChange {
        let c = &mut self.counters;
        if let Some(f) = fraction {
            c.match_fraction_min = c.match_fraction_min.min(f);
            c.fraction_sum += f;
            c.fraction_n += 1;
            c.match_fraction_mean = c.fraction_sum / c.fraction_n as f64;
        }
        if registered {
            c.sweeps_locked += 1;
            self.last_locked = Some(t);
            if c.first_lock_s.is_none() {
                c.first_lock_s = Some(t as f64 * 1e-9);
            }
        }
        self.tick(t)
    }

    /// The pose was moved (relocalized): what the map held it to no longer stands; the next
    /// locked sweep locks again.
    pub fn lose(&mut self, t: TimeNs) -> LockChange {
        self.last_locked = None;
        self.tick(t)
    }

    /// Counts a sweep registered while the position was too uncertain, or disputed, to lock.
    pub fn position_uncertain(&mut self) {
        self.counters.sweeps_position_uncertain += 1;
    }

    /// Counts a sweep the map explained too little of.
    pub fn mismatch(&mut self) {
        self.counters.sweeps_mismatch += 1;
    }

    /// The state at `t` against the state last reported: what changed.
    pub fn tick(&mut self, t: TimeNs) -> LockChange {
        let now = self.locked_at(t);
        let change = match (self.locked, now) {
            (false, true) => {
                if self.counters.unlocks > 0 {
                    self.counters.relocks += 1;
                }
                LockChange::Locked
            }
            (true, false) => {
                self.counters.unlocks += 1;
                LockChange::Unlocked
            }
            _ => LockChange::None,
        };
        self.locked = now;
        change
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    #[test]
    fn a_lock_lasts_unlock_after_s_and_is_regained_by_the_next_locked_sweep() {
        let mut l = MapLock::new(&ModeConfig::default());
        assert!(!l.locked_at(0));
        assert_eq!(l.sweep(0, false, Some(0.2)), LockChange::None);
        assert_eq!(l.sweep(S / 10, true, Some(0.9)), LockChange::Locked);
        assert!(l.locked_at(S / 10 + S));
        // Sweeps that do not match: the lock holds for 1 s, then goes.
        for k in 2..=11 {
            l.mismatch();
            assert_eq!(l.sweep(k * S / 10, false, Some(0.3)), LockChange::None);
        }
        assert_eq!(l.sweep(12 * S / 10, false, Some(0.3)), LockChange::Unlocked);
        assert!(!l.locked_at(12 * S / 10));
        assert_eq!(l.sweep(13 * S / 10, true, Some(0.8)), LockChange::Locked);
        let c = &l.counters;
        assert_eq!((c.sweeps_locked, c.sweeps_mismatch), (2, 10));
        assert_eq!((c.unlocks, c.relocks), (1, 1));
        assert_eq!(c.first_lock_s, Some(0.1));
        assert!((c.match_fraction_min - 0.2).abs() < 1e-12);
    }
}
