//! The start position from targets: while the vehicle stands still for alignment, the spheres it
//! sees are averaged over the scans (in I), and the tags it hears say which surveyed positions
//! are near. With the attitude from levelling and gyrocompassing, a sphere seen at c^I that is
//! target j at q_j^G puts I at p = q_j − R_GI c^I.
//!
//! Which sphere is which tag is not known. Every (sphere, tag) pair is a candidate position; the
//! answer is the candidate that the most other pairs (other spheres, other tags) agree with
//! within `gate`. If the best support is shared by candidates that disagree — one tag heard and
//! two spheres seen (a decoy), or one sphere and two tags — the start is ambiguous and no
//! position is given: a wrong start is worse than none.

use nalgebra::{Matrix3, Vector3};

use crate::math::so3::hat;

/// Detections of one sphere fused over the scans of the static period, in I.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sighting {
    pub centre: Vector3<f64>,
    pub covariance: Matrix3<f64>,
    /// Scans it was detected in.
    pub scans: usize,
}

/// Fuses per-scan detections (already in I) into sightings: a detection within `merge_m` of a
/// sighting's centre is the same sphere.
#[derive(Clone, Debug, Default)]
pub struct SightingAccumulator {
    /// Information matrix, information vector, scan count.
    objects: Vec<(Matrix3<f64>, Vector3<f64>, usize)>,
    merge_m: f64,
}

impl SightingAccumulator {
    pub fn new(merge_m: f64) -> Self {
        SightingAccumulator {
            objects: Vec::new(),
            merge_m,
        }
    }

    pub fn add(&mut self, centre: &Vector3<f64>, covariance: &Matrix3<f64>) {
        let Some(info) = covariance.try_inverse() else {
            return;
        };
        if !info.iter().all(|v| v.is_finite()) {
            return;
        }
        let near = self.objects.iter_mut().find(|(l, e, _)| {
            l.try_inverse()
                .is_some_and(|c| (c * *e - centre).norm() < self.merge_m)
        });
        match near {
            Some((l, e, n)) => {
                *l += info;
                *e += info * centre;
                *n += 1;
            }
            None => self.objects.push((info, info * centre, 1)),
        }
    }

    pub fn sightings(&self) -> Vec<Sighting> {
        self.objects
            .iter()
            .filter_map(|(l, e, n)| {
                let c = l.try_inverse()?;
                Some(Sighting {
                    centre: c * e,
                    covariance: c,
                    scans: *n,
                })
            })
            .collect()
    }

    /// Forgets every sighting (the merge distance stays).
    pub fn clear(&mut self) {
        self.objects.clear();
    }

    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }
}

/// A tag heard during the static period: its id and the target centre it gives, in G.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tag {
    pub id: u32,
    pub position: Vector3<f64>,
}

/// The start position and what it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct StartFix {
    /// p of I in G.
    pub position: Vector3<f64>,
    pub covariance: Matrix3<f64>,
    /// Ids of the targets used.
    pub target_ids: Vec<u32>,
    /// Largest disagreement between the pairs used, m.
    pub spread_m: f64,
    /// Mean lever from I to the spheres used, in G: the start moves with the attitude error
    /// by δp = [lever]× δθ_G.
    pub lever: Vector3<f64>,
}

#[derive(Clone, Debug, PartialEq)]
pub enum StartFixError {
    NoSphereSeen,
    NoTagHeard,
    /// Several candidates with the same support disagree (e.g. a decoy).
    Ambiguous {
        candidates: usize,
    },
}

impl std::fmt::Display for StartFixError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StartFixError::NoSphereSeen => write!(f, "no target sphere was seen"),
            StartFixError::NoTagHeard => write!(f, "no target tag was heard"),
            StartFixError::Ambiguous { candidates } => write!(
                f,
                "ambiguous: {candidates} sphere/tag pairings fit equally well (a decoy, or a \
                 tag whose sphere is hidden)"
            ),
        }
    }
}

/// The start position from sightings (in I) and tags (in G), given the attitude `r_g_i` and its
/// error covariance `attitude_cov` (rad², G-frame small angles: the heading error moves a
/// position fixed from a sphere r metres away by r·δψ). `survey_sigma_m` is the 1σ of a tag's
/// surveyed position.
pub fn start_from_targets(
    sightings: &[Sighting],
    tags: &[Tag],
    r_g_i: &Matrix3<f64>,
    attitude_cov: &Matrix3<f64>,
    survey_sigma_m: f64,
    gate_m: f64,
) -> Result<StartFix, StartFixError> {
    if sightings.is_empty() {
        return Err(StartFixError::NoSphereSeen);
    }
    if tags.is_empty() {
        return Err(StartFixError::NoTagHeard);
    }
    let implied = |k: usize, j: usize| tags[j].position - r_g_i * sightings[k].centre;
    // For each seed pair, the consistent set: per other sighting, the nearest implied position
    // from an unused tag within the gate.
    let mut best: Vec<(Vec<(usize, usize)>, Vector3<f64>)> = Vec::new();
    let mut best_support = 0;
    for k0 in 0..sightings.len() {
        for j0 in 0..tags.len() {
            let p0 = implied(k0, j0);
            let mut set = vec![(k0, j0)];
            for k in (0..sightings.len()).filter(|&k| k != k0) {
                let pick = (0..tags.len())
                    .filter(|j| !set.iter().any(|&(_, u)| u == *j))
                    .map(|j| (j, (implied(k, j) - p0).norm()))
                    .filter(|&(_, d)| d < gate_m)
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                if let Some((j, _)) = pick {
                    set.push((k, j));
                }
            }
            match set.len().cmp(&best_support) {
                std::cmp::Ordering::Greater => {
                    best_support = set.len();
                    best = vec![(set, p0)];
                }
                std::cmp::Ordering::Equal => best.push((set, p0)),
                std::cmp::Ordering::Less => {}
            }
        }
    }
    // The equally supported seeds must all describe one position.
    let p_ref = best[0].1;
    if best.iter().any(|(_, p)| (p - p_ref).norm() >= gate_m) {
        return Err(StartFixError::Ambiguous {
            candidates: best.len(),
        });
    }
    let set = &best[0].0;
    // Fuse the pairs with their sphere covariances (in G), then add what they share: the
    // attitude error (through the mean lever) and the survey.
    let mut info = Matrix3::zeros();
    let mut info_vec = Vector3::zeros();
    let mut lever = Vector3::zeros();
    for &(k, j) in set {
        let c = r_g_i * sightings[k].covariance * r_g_i.transpose()
            + Matrix3::identity() * survey_sigma_m.powi(2);
        let l = c.try_inverse().unwrap_or_else(Matrix3::zeros);
        info += l;
        info_vec += l * implied(k, j);
        lever += r_g_i * sightings[k].centre;
    }
    let fused = info
        .try_inverse()
        .unwrap_or_else(|| Matrix3::identity() * 1e6);
    let position = fused * info_vec;
    let lever = lever / set.len() as f64;
    let j = hat(&lever);
    let covariance = fused + j * attitude_cov * j.transpose();
    let spread_m = set
        .iter()
        .map(|&(k, j)| (implied(k, j) - position).norm())
        .fold(0.0, f64::max);
    let mut target_ids: Vec<u32> = set.iter().map(|&(_, j)| tags[j].id).collect();
    target_ids.sort_unstable();
    Ok(StartFix {
        position,
        covariance,
        target_ids,
        spread_m,
        lever,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn sighting(c: Vector3<f64>) -> Sighting {
        Sighting {
            centre: c,
            covariance: Matrix3::identity() * 1e-4,
            scans: 10,
        }
    }

    fn setup() -> (Matrix3<f64>, Vector3<f64>) {
        let r = Rotation3::from_euler_angles(0.01, -0.02, 1.1).into_inner();
        (r, Vector3::new(100.0, 50.0, -20.0))
    }

    fn seen(r: &Matrix3<f64>, p: &Vector3<f64>, q: &Vector3<f64>) -> Sighting {
        sighting(r.transpose() * (q - p))
    }

    #[test]
    fn one_sphere_one_tag_gives_the_position() {
        let (r, p) = setup();
        let q = p + Vector3::new(-8.0, 3.0, 1.5);
        let fix = start_from_targets(
            &[seen(&r, &p, &q)],
            &[Tag { id: 4, position: q }],
            &r,
            &(Matrix3::identity() * 1e-6),
            0.01,
            0.5,
        )
        .unwrap();
        assert!((fix.position - p).norm() < 1e-9);
        assert_eq!(fix.target_ids, vec![4]);
        // Heading σ 1e-3 rad at 8.5 m: about 8.5 mm horizontally.
        assert!(fix.covariance[(0, 0)] + fix.covariance[(1, 1)] > 0.0085f64.powi(2) * 0.9);
    }

    #[test]
    fn a_decoy_with_one_tag_is_ambiguous_and_two_tags_resolve_it() {
        let (r, p) = setup();
        let q1 = p + Vector3::new(-8.0, 3.0, 1.5);
        let q2 = p + Vector3::new(12.0, -2.0, 1.0);
        let decoy = p + Vector3::new(5.0, 2.0, 1.0);
        let s = [seen(&r, &p, &q1), seen(&r, &p, &decoy)];
        let cov = Matrix3::identity() * 1e-6;
        let one = [Tag {
            id: 1,
            position: q1,
        }];
        assert!(matches!(
            start_from_targets(&s, &one, &r, &cov, 0.01, 0.5),
            Err(StartFixError::Ambiguous { candidates: 2 })
        ));
        // The second tag's sphere seen too: two pairs agree, the decoy is outvoted.
        let s3 = [s[0], s[1], seen(&r, &p, &q2)];
        let two = [
            one[0],
            Tag {
                id: 2,
                position: q2,
            },
        ];
        let fix = start_from_targets(&s3, &two, &r, &cov, 0.01, 0.5).unwrap();
        assert!((fix.position - p).norm() < 1e-9);
        assert_eq!(fix.target_ids, vec![1, 2]);
    }

    #[test]
    fn a_tag_broadcasting_a_wrong_position_is_outvoted() {
        let (r, p) = setup();
        let q: Vec<Vector3<f64>> = [[-8.0, 3.0, 1.5], [12.0, -2.0, 1.0], [3.0, 9.0, 2.0]]
            .iter()
            .map(|v| p + Vector3::from(*v))
            .collect();
        let s: Vec<Sighting> = q.iter().map(|qi| seen(&r, &p, qi)).collect();
        let mut tags: Vec<Tag> = q
            .iter()
            .enumerate()
            .map(|(i, qi)| Tag {
                id: i as u32 + 1,
                position: *qi,
            })
            .collect();
        tags[2].position += Vector3::new(4.0, 0.0, 0.0);
        let cov = Matrix3::identity() * 1e-6;
        let fix = start_from_targets(&s, &tags, &r, &cov, 0.01, 0.5).unwrap();
        assert!((fix.position - p).norm() < 1e-9);
        assert_eq!(fix.target_ids, vec![1, 2]);
    }

    #[test]
    fn nothing_seen_or_heard_is_an_error() {
        let (r, p) = setup();
        let cov = Matrix3::identity() * 1e-6;
        let t = [Tag { id: 1, position: p }];
        assert_eq!(
            start_from_targets(&[], &t, &r, &cov, 0.01, 0.5),
            Err(StartFixError::NoSphereSeen)
        );
        let s = [sighting(Vector3::x())];
        assert_eq!(
            start_from_targets(&s, &[], &r, &cov, 0.01, 0.5),
            Err(StartFixError::NoTagHeard)
        );
    }

    #[test]
    fn sightings_fuse_over_scans() {
        let mut acc = SightingAccumulator::new(0.2);
        let cov = Matrix3::identity() * 1e-4;
        acc.add(&Vector3::new(5.0, 0.0, 0.0), &cov);
        acc.add(&Vector3::new(5.02, 0.0, 0.0), &cov);
        acc.add(&Vector3::new(-3.0, 1.0, 0.0), &cov);
        let s = acc.sightings();
        assert_eq!(s.len(), 2);
        assert!((s[0].centre.x - 5.01).abs() < 1e-12 && s[0].scans == 2);
        assert!((s[0].covariance[(0, 0)] - 5e-5).abs() < 1e-15);
    }
}
