//! Targets while driving: which sphere a keyframe saw is which surveyed target.
//!
//! A UWB tag heard says only "target `id`, surveyed at q, is within radio range". A sphere
//! seen at c (in I) is that target when the position the backend predicts for it, `X ⊕ c`,
//! agrees with q under the Mahalanobis gate of the prediction's covariance (the keyframe
//! pose's, the detection's, the survey's). One sphere matching one tag is an identification;
//! a sphere that two tags fit, or a tag that two spheres fit, is ambiguous and refused. A
//! sphere with tags heard but none agreeing is unidentified, and the nearest tag's
//! disagreement is counted: a tag broadcasting a wrong position, a bright decoy, or an
//! occluded target; each is only ever not used, never forced.

use nalgebra::{Matrix3, Vector3};

/// A sphere seen from one keyframe, its prediction in G.
#[derive(Clone, Copy, Debug)]
pub struct PredictedSphere {
    pub position_g: Vector3<f64>,
    /// Covariance of `position_g`: pose, detection and survey, m².
    pub covariance: Matrix3<f64>,
}

/// A tag heard recently, at the position the backend takes for it (the survey's, else its
/// broadcast).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeardTag {
    pub id: u32,
    pub position_g: Vector3<f64>,
}

/// What became of one sphere.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    Identified {
        id: u32,
        d2: f64,
    },
    /// More than one pairing fits.
    Ambiguous,
    /// Tags heard, none fits; the nearest one and how far it is from the sphere, m.
    Disagrees {
        nearest: u32,
        distance_m: f64,
    },
    /// No tag heard.
    Untagged,
}

/// Identifies every sphere against every tag (squared Mahalanobis distances below `gate`).
pub fn identify(spheres: &[PredictedSphere], tags: &[HeardTag], gate: f64) -> Vec<Outcome> {
    let d2: Vec<Vec<Option<f64>>> = spheres
        .iter()
        .map(|s| {
            let info = s.covariance.try_inverse();
            tags.iter()
                .map(|t| {
                    let r = t.position_g - s.position_g;
                    let d2 = info.map(|i| (r.transpose() * i * r)[0])?;
                    (d2.is_finite() && d2 <= gate).then_some(d2)
                })
                .collect()
        })
        .collect();
    spheres
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let fits: Vec<usize> = (0..tags.len()).filter(|&j| d2[i][j].is_some()).collect();
            match fits.as_slice() {
                [j] => {
                    let rivals = (0..spheres.len()).filter(|&k| d2[k][*j].is_some()).count();
                    if rivals == 1 {
                        Outcome::Identified {
                            id: tags[*j].id,
                            d2: d2[i][*j].unwrap_or(f64::NAN),
                        }
                    } else {
                        Outcome::Ambiguous
                    }
                }
                [] => tags
                    .iter()
                    .map(|t| (t.id, (t.position_g - s.position_g).norm()))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map_or(Outcome::Untagged, |(nearest, distance_m)| {
                        Outcome::Disagrees {
                            nearest,
                            distance_m,
                        }
                    }),
                _ => Outcome::Ambiguous,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere(p: [f64; 3], sigma: f64) -> PredictedSphere {
        PredictedSphere {
            position_g: Vector3::from(p),
            covariance: Matrix3::identity() * sigma * sigma,
        }
    }
    fn tag(id: u32, p: [f64; 3]) -> HeardTag {
        HeardTag {
            id,
            position_g: Vector3::from(p),
        }
    }
    const GATE: f64 = 16.27;

    #[test]
    fn one_sphere_one_tag_is_identified() {
        let out = identify(
            &[sphere([10.0, 0.0, 1.8], 0.05)],
            &[tag(3, [10.05, 0.02, 1.8])],
            GATE,
        );
        assert!(
            matches!(out[0], Outcome::Identified { id: 3, .. }),
            "{out:?}"
        );
    }

    #[test]
    fn a_decoy_beside_the_target_is_left_alone() {
        let out = identify(
            &[
                sphere([10.0, 0.0, 1.8], 0.05),
                sphere([13.0, 2.0, 1.0], 0.05),
            ],
            &[tag(3, [10.02, 0.0, 1.8])],
            GATE,
        );
        assert!(matches!(out[0], Outcome::Identified { id: 3, .. }));
        assert!(
            matches!(out[1], Outcome::Disagrees { nearest: 3, distance_m } if distance_m > 3.0),
            "{out:?}"
        );
    }

    #[test]
    fn a_tag_three_metres_off_is_not_used() {
        let out = identify(
            &[sphere([10.0, 0.0, 1.8], 0.05)],
            &[tag(3, [13.0, 0.0, 1.8])],
            GATE,
        );
        assert!(
            matches!(out[0], Outcome::Disagrees { nearest: 3, .. }),
            "{out:?}"
        );
    }

    #[test]
    fn two_spheres_that_one_tag_fits_are_ambiguous() {
        // An uncertain prediction (σ 1 m): both spheres fit the one tag.
        let out = identify(
            &[sphere([10.0, 0.0, 1.8], 1.0), sphere([10.8, 0.5, 1.8], 1.0)],
            &[tag(3, [10.4, 0.2, 1.8])],
            GATE,
        );
        assert_eq!(out, vec![Outcome::Ambiguous, Outcome::Ambiguous]);
        // One sphere, two tags that fit: ambiguous too.
        let out = identify(
            &[sphere([10.0, 0.0, 1.8], 1.0)],
            &[tag(3, [10.5, 0.0, 1.8]), tag(4, [9.5, 0.0, 1.8])],
            GATE,
        );
        assert_eq!(out, vec![Outcome::Ambiguous]);
        assert_eq!(
            identify(&[sphere([0.0; 3], 0.1)], &[], GATE),
            vec![Outcome::Untagged]
        );
    }
}
