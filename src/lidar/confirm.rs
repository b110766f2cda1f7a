//! Which of a registered sweep's points go into the map. A point that found a plane of the map
//! agrees with it and goes in at once. A point the map does not explain — new roadway coming
//! into view, or airborne dust, or a vehicle or a person moving through — is held back: its
//! voxel goes in only when a sweep at least `confirm_s` later has a point in it again. Static
//! new geometry is seen sweep after sweep and is confirmed; a dust return is not seen twice; a
//! moving body has left its voxels by then, so it leaves no ghost in the map and cannot pull
//! later sweeps towards where it was. Not all of it: a face moving along itself (a vehicle's
//! side) stays in the same voxels for its length / speed, and is confirmed when that is longer
//! than `confirm_s` (tests/frontend_movers.rs counts it). A body standing still for longer than
//! `confirm_s` becomes map, as it should; one that then drives off leaves its points until they
//! are evicted (clearing the voxels its rays pass through would take them out; not done).

use super::{voxel_coords, voxel_key};
use nalgebra::Vector3;
use rustc_hash::FxHashMap;

use crate::sensors::TimeNs;

/// A voxel a sweep had an unexplained point in.
#[derive(Clone, Copy, Debug)]
struct Seen {
    first: TimeNs,
    last: TimeNs,
}

pub struct Confirmer {
    inv_size: f64,
    confirm_ns: TimeNs,
    pending: FxHashMap<u64, Seen>,
    /// When the table was last purged of voxels no longer seen.
    purged: TimeNs,
}

impl Confirmer {
    /// `voxel_m`: the cell a point must be seen again in; `confirm_s` = 0 inserts at once.
    pub fn new(voxel_m: f64, confirm_s: f64) -> Self {
        Self {
            inv_size: 1.0 / voxel_m,
            confirm_ns: (confirm_s * 1e9) as TimeNs,
            pending: FxHashMap::default(),
            purged: TimeNs::MIN,
        }
    }

    /// Forgets everything pending (a new local map).
    pub fn clear(&mut self) {
        self.pending.clear();
    }

    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// A point `q` (map frame) of the sweep at `t` that the map does not explain: true when it
    /// is to be inserted now.
    pub fn offer(&mut self, q: &Vector3<f64>, t: TimeNs) -> bool {
        if self.confirm_ns <= 0 {
            return true;
        }
        let [ix, iy, iz] = voxel_coords(&[q.x, q.y, q.z], self.inv_size);
        let seen = self
            .pending
            .entry(voxel_key(ix, iy, iz))
            .or_insert(Seen { first: t, last: t });
        // Seen in a sweep in between: still there, not yet long enough.
        seen.last = t;
        t - seen.first >= self.confirm_ns
    }

    /// Drops the voxels not seen for `confirm_s` (what moved through, dust): the table holds
    /// about one `confirm_s` of unexplained points. Call once per sweep.
    pub fn purge(&mut self, t: TimeNs) {
        if t.saturating_sub(self.purged) < self.confirm_ns {
            return;
        }
        self.purged = t;
        let horizon = self.confirm_ns;
        self.pending.retain(|_, s| t - s.last <= horizon);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: TimeNs = 1_000_000_000;

    #[test]
    fn a_point_seen_again_after_the_delay_is_confirmed_one_seen_once_is_not() {
        let mut c = Confirmer::new(0.5, 1.0);
        let wall = Vector3::new(10.1, 2.4, 1.0);
        let dust = Vector3::new(2.0, 0.3, 1.2);
        assert!(!c.offer(&wall, 0));
        assert!(!c.offer(&dust, 0));
        assert!(!c.offer(&wall, S / 2));
        assert!(c.offer(&(wall + Vector3::new(0.05, 0.0, 0.0)), S));
        // The dust voxel was not seen again for over a second: purged (the wall's stays), and
        // a new return there starts over.
        c.purge(S + S / 2);
        assert_eq!(c.pending(), 1);
        assert!(!c.offer(&dust, 3 * S));
    }

    #[test]
    fn a_body_moving_through_never_confirms_a_voxel() {
        let mut c = Confirmer::new(0.5, 1.0);
        // A person at 1.2 m/s, one point per 0.1 s sweep: each voxel is seen for ~0.4 s.
        let confirmed = (0..100)
            .filter(|k| {
                let t = k * S / 10;
                c.offer(&Vector3::new(0.12 * *k as f64, -1.9, 1.0), t)
            })
            .count();
        assert_eq!(confirmed, 0);
        // Zero delay: everything goes in (FAST-LIO's behaviour).
        let mut now = Confirmer::new(0.5, 0.0);
        assert!(now.offer(&Vector3::zeros(), 0));
    }
}
