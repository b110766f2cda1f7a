//! The backend's inputs ⇄ the payload of one map record (docs/formats.md "The map on disk"):
//! little-endian, a tag byte first. Decoding checks every length against the payload, so a
//! payload that passed its checksum but is not ours is an error, never a panic.

use crate::backend::{BackendInput, GnssObservation};
use crate::estimator::Keyframe;
use crate::targets::start::Sighting;
use anyhow::{Result, bail, ensure};
use nalgebra::{Isometry3, Matrix3, Matrix6, Quaternion, Translation3, UnitQuaternion, Vector3};

const KEYFRAME: u8 = 1;
const BEACON: u8 = 2;
const GNSS: u8 = 3;

fn f64s(out: &mut Vec<u8>, v: &[f64]) {
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

fn pose(out: &mut Vec<u8>, p: &Isometry3<f64>) {
    f64s(out, p.translation.vector.as_slice());
    f64s(out, p.rotation.as_ref().coords.as_slice()); // x y z w
}

/// Appends `input`'s payload to `out`.
pub fn encode(input: &BackendInput, out: &mut Vec<u8>) {
    match input {
        BackendInput::Keyframe(k) => {
            out.push(KEYFRAME);
            out.extend_from_slice(&k.t.to_le_bytes());
            pose(out, &k.t_odom_body);
            f64s(out, k.covariance.as_slice());
            out.extend_from_slice(&(k.points.len() as u32).to_le_bytes());
            for p in &k.points {
                for c in p {
                    out.extend_from_slice(&c.to_le_bytes());
                }
            }
            for i in &k.intensities {
                out.extend_from_slice(&i.to_le_bytes());
            }
            out.extend_from_slice(&(k.spheres.len() as u32).to_le_bytes());
            for s in &k.spheres {
                f64s(out, s.centre.as_slice());
                f64s(out, s.covariance.as_slice());
                out.extend_from_slice(&(s.scans as u64).to_le_bytes());
            }
        }
        BackendInput::Beacon { t, id, position_g } => {
            out.push(BEACON);
            out.extend_from_slice(&t.to_le_bytes());
            out.extend_from_slice(&id.to_le_bytes());
            f64s(out, position_g.as_slice());
        }
        BackendInput::Gnss(g) => {
            out.push(GNSS);
            out.extend_from_slice(&g.t.to_le_bytes());
            f64s(out, g.antenna_odom.as_slice());
            f64s(out, g.position_g.as_slice());
            f64s(out, g.covariance_g.as_slice());
        }
    }
}

struct Cursor<'a>(&'a [u8]);

impl Cursor<'_> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N]> {
        ensure!(self.0.len() >= N, "record ends early");
        let (a, b) = self.0.split_at(N);
        self.0 = b;
        Ok(a.try_into().expect("N bytes"))
    }
    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take()?))
    }
    fn i64(&mut self) -> Result<i64> {
        Ok(i64::from_le_bytes(self.take()?))
    }
    fn f32(&mut self) -> Result<f32> {
        Ok(f32::from_le_bytes(self.take()?))
    }
    fn f64(&mut self) -> Result<f64> {
        let v = f64::from_le_bytes(self.take()?);
        ensure!(v.is_finite(), "a number that is not finite");
        Ok(v)
    }
    fn f64s<const N: usize>(&mut self) -> Result<[f64; N]> {
        let mut a = [0.0; N];
        for x in &mut a {
            *x = self.f64()?;
        }
        Ok(a)
    }
    /// A count of items of `size` bytes each that must fit in what is left.
    fn count(&mut self, size: usize) -> Result<usize> {
        let n = self.u32()? as usize;
        ensure!(
            n.saturating_mul(size) <= self.0.len(),
            "a count beyond the record"
        );
        Ok(n)
    }
    fn pose(&mut self) -> Result<Isometry3<f64>> {
        let [x, y, z] = self.f64s()?;
        let [qx, qy, qz, qw] = self.f64s()?;
        let q = Quaternion::new(qw, qx, qy, qz);
        ensure!(
            (q.norm() - 1.0).abs() < 1e-6,
            "a rotation that is not a unit quaternion"
        );
        Ok(Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::new_unchecked(q),
        ))
    }
}

/// The input of one record's payload.
pub fn decode(payload: &[u8]) -> Result<BackendInput> {
    let Some((&tag, rest)) = payload.split_first() else {
        bail!("empty record");
    };
    let mut c = Cursor(rest);
    let input = match tag {
        KEYFRAME => {
            let t = c.i64()?;
            let t_odom_body = c.pose()?;
            let covariance = Matrix6::from_column_slice(&c.f64s::<36>()?);
            let n = c.count(16)?;
            let mut points = Vec::with_capacity(n);
            for _ in 0..n {
                points.push([c.f32()?, c.f32()?, c.f32()?]);
            }
            let mut intensities = Vec::with_capacity(n);
            for _ in 0..n {
                intensities.push(c.f32()?);
            }
            let m = c.count(8 * (3 + 9 + 1))?;
            let mut spheres = Vec::with_capacity(m);
            for _ in 0..m {
                spheres.push(Sighting {
                    centre: Vector3::from(c.f64s::<3>()?),
                    covariance: Matrix3::from_column_slice(&c.f64s::<9>()?),
                    scans: u64::from_le_bytes(c.take()?) as usize,
                });
            }
            BackendInput::Keyframe(Keyframe {
                t,
                t_odom_body,
                covariance,
                points,
                spheres,
                intensities,
            })
        }
        BEACON => BackendInput::Beacon {
            t: c.i64()?,
            id: c.u32()?,
            position_g: Vector3::from(c.f64s::<3>()?),
        },
        GNSS => BackendInput::Gnss(GnssObservation {
            t: c.i64()?,
            antenna_odom: Vector3::from(c.f64s::<3>()?),
            position_g: Vector3::from(c.f64s::<3>()?),
            covariance_g: Matrix3::from_column_slice(&c.f64s::<9>()?),
        }),
        other => bail!("unknown record tag {other}"),
    };
    ensure!(c.0.is_empty(), "{} bytes after the record's end", c.0.len());
    Ok(input)
}
