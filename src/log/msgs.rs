//! CDR encoding of the small messages (everything but PointCloud2) ↔ our measurement types.
//!
//! `header.stamp` is the measurement time. Fields our types do not carry are written with the
//! neutral value ROS uses for "unknown" and ignored when read (named per function).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::cdr::{CdrError, CdrReader, CdrWriter};
use crate::sensors::{GnssFix, ImuSample, TargetBeacon, TimeNs, TruthPose, WheelTicks};

const NS_PER_S: i64 = 1_000_000_000;

/// `builtin_interfaces/Time` from ns since the epoch: sec rounds down, nanosec in [0, 1e9).
pub fn stamp_from_ns(t: TimeNs) -> Result<(i32, u32), CdrError> {
    let sec = i32::try_from(t.div_euclid(NS_PER_S)).map_err(|_| {
        CdrError::Invalid(format!(
            "time {t} ns is outside builtin_interfaces/Time (int32 seconds)"
        ))
    })?;
    Ok((sec, t.rem_euclid(NS_PER_S) as u32))
}

pub fn ns_from_stamp(sec: i32, nanosec: u32) -> Result<TimeNs, CdrError> {
    if i64::from(nanosec) >= NS_PER_S {
        return Err(CdrError::Invalid(format!(
            "header.stamp.nanosec = {nanosec} is not below 1e9"
        )));
    }
    Ok(i64::from(sec) * NS_PER_S + i64::from(nanosec))
}

pub fn write_header(w: &mut CdrWriter, t: TimeNs, frame_id: &str) -> Result<(), CdrError> {
    let (sec, nanosec) = stamp_from_ns(t)?;
    w.i32(sec);
    w.u32(nanosec);
    w.string(frame_id)
}

/// Returns (stamp in ns, frame_id).
pub fn read_header<'a>(r: &mut CdrReader<'a>) -> Result<(TimeNs, &'a str), CdrError> {
    let sec = r.i32()?;
    let nanosec = r.u32()?;
    let frame_id = r.string()?;
    Ok((ns_from_stamp(sec, nanosec)?, frame_id))
}

fn write_vector3(w: &mut CdrWriter, v: &Vector3<f64>) {
    w.f64(v.x);
    w.f64(v.y);
    w.f64(v.z);
}

fn read_vector3(r: &mut CdrReader) -> Result<Vector3<f64>, CdrError> {
    Ok(Vector3::new(r.f64()?, r.f64()?, r.f64()?))
}

/// `sensor_msgs/msg/Imu`. Orientation is unknown (an M-SINS in raw mode gives rates only):
/// identity with `orientation_covariance[0] = -1`, as REP-145 asks. Rate and acceleration
/// covariances are written as 0 ("unknown"); the estimator takes noise from its config.
pub fn write_imu(w: &mut CdrWriter, m: &ImuSample, frame_id: &str) -> Result<(), CdrError> {
    write_header(w, m.t, frame_id)?;
    w.f64_array(&[0.0, 0.0, 0.0, 1.0]);
    let mut orientation_covariance = [0.0; 9];
    orientation_covariance[0] = -1.0;
    w.f64_array(&orientation_covariance);
    write_vector3(w, &m.gyro);
    w.f64_array(&[0.0; 9]);
    write_vector3(w, &m.accel);
    w.f64_array(&[0.0; 9]);
    Ok(())
}

pub fn read_imu(msg: &[u8]) -> Result<ImuSample, CdrError> {
    let mut r = CdrReader::new(msg)?;
    let (t, _) = read_header(&mut r)?;
    let _orientation: [f64; 4] = r.f64_array()?;
    let _orientation_covariance: [f64; 9] = r.f64_array()?;
    let gyro = read_vector3(&mut r)?;
    let _gyro_covariance: [f64; 9] = r.f64_array()?;
    let accel = read_vector3(&mut r)?;
    let _accel_covariance: [f64; 9] = r.f64_array()?;
    require_finite("angular_velocity", gyro.as_slice())?;
    require_finite("linear_acceleration", accel.as_slice())?;
    Ok(ImuSample { t, gyro, accel })
}

/// `minenav_msgs/msg/WheelTicks`.
pub fn write_wheel(w: &mut CdrWriter, m: &WheelTicks, frame_id: &str) -> Result<(), CdrError> {
    write_header(w, m.t, frame_id)?;
    w.i64(m.left);
    w.i64(m.right);
    Ok(())
}

pub fn read_wheel(msg: &[u8]) -> Result<WheelTicks, CdrError> {
    let mut r = CdrReader::new(msg)?;
    let (t, _) = read_header(&mut r)?;
    Ok(WheelTicks {
        t,
        left: r.i64()?,
        right: r.i64()?,
    })
}

/// `minenav_msgs/msg/TargetBeacon`.
pub fn write_beacon(w: &mut CdrWriter, m: &TargetBeacon, frame_id: &str) -> Result<(), CdrError> {
    write_header(w, m.t, frame_id)?;
    w.u32(m.id);
    w.f64(m.latitude_deg);
    w.f64(m.longitude_deg);
    w.f64(m.height_m);
    w.f32(m.rssi_dbm);
    Ok(())
}

pub fn read_beacon(msg: &[u8]) -> Result<TargetBeacon, CdrError> {
    let mut r = CdrReader::new(msg)?;
    let (t, _) = read_header(&mut r)?;
    let m = TargetBeacon {
        t,
        id: r.u32()?,
        latitude_deg: r.f64()?,
        longitude_deg: r.f64()?,
        height_m: r.f64()?,
        rssi_dbm: r.f32()?,
    };
    require_finite(
        "latitude_deg/longitude_deg/height_m",
        &[m.latitude_deg, m.longitude_deg, m.height_m],
    )?;
    Ok(m)
}

/// NavSatStatus.service written when the fix does not say which constellation: GPS.
const SERVICE_GPS: u16 = 1;

/// `sensor_msgs/msg/NavSatFix`. `status.service` is written as SERVICE_GPS (our type does not
/// carry it) and ignored when read.
pub fn write_gnss(w: &mut CdrWriter, m: &GnssFix, frame_id: &str) -> Result<(), CdrError> {
    write_header(w, m.t, frame_id)?;
    w.i8(m.status);
    w.u16(SERVICE_GPS);
    w.f64(m.latitude_deg);
    w.f64(m.longitude_deg);
    w.f64(m.altitude_m);
    w.f64_array(&m.position_covariance);
    w.u8(m.position_covariance_type);
    Ok(())
}

/// A fix with status NO_FIX is still returned (the caller decides); NaN coordinates, which
/// drivers use for "no fix", are only accepted together with status −1.
pub fn read_gnss(msg: &[u8]) -> Result<GnssFix, CdrError> {
    let mut r = CdrReader::new(msg)?;
    let (t, _) = read_header(&mut r)?;
    let status = r.i8()?;
    let _service = r.u16()?;
    let m = GnssFix {
        t,
        status,
        latitude_deg: r.f64()?,
        longitude_deg: r.f64()?,
        altitude_m: r.f64()?,
        position_covariance: r.f64_array()?,
        position_covariance_type: r.u8()?,
    };
    if status >= 0 {
        require_finite(
            "latitude/longitude/altitude",
            &[m.latitude_deg, m.longitude_deg, m.altitude_m],
        )?;
    }
    Ok(m)
}

/// `geometry_msgs/msg/PoseStamped`: the pose of I in G.
pub fn write_truth(w: &mut CdrWriter, m: &TruthPose, frame_id: &str) -> Result<(), CdrError> {
    write_header(w, m.t, frame_id)?;
    write_vector3(w, &m.p_g_i);
    let q = m.q_g_i.quaternion();
    w.f64_array(&[q.i, q.j, q.k, q.w]);
    Ok(())
}

pub fn read_truth(msg: &[u8]) -> Result<TruthPose, CdrError> {
    let mut r = CdrReader::new(msg)?;
    let (t, _) = read_header(&mut r)?;
    let p_g_i = read_vector3(&mut r)?;
    let [x, y, z, w] = r.f64_array::<4>()?;
    require_finite("pose.position", p_g_i.as_slice())?;
    require_finite("pose.orientation", &[x, y, z, w])?;
    let q = Quaternion::new(w, x, y, z);
    // A written unit quaternion round-trips within 1e-15; far from unit means a broken producer.
    if (q.norm() - 1.0).abs() > 1e-3 {
        return Err(CdrError::Invalid(format!(
            "pose.orientation has norm {} (not a unit quaternion)",
            q.norm()
        )));
    }
    Ok(TruthPose {
        t,
        p_g_i,
        q_g_i: UnitQuaternion::new_normalize(q),
    })
}

fn require_finite(what: &str, values: &[f64]) -> Result<(), CdrError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(CdrError::Invalid(format!("{what} is not finite")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_round_down_before_the_epoch() {
        assert_eq!(stamp_from_ns(-1).unwrap(), (-1, 999_999_999));
        assert_eq!(ns_from_stamp(-1, 999_999_999).unwrap(), -1);
        assert_eq!(
            stamp_from_ns(1_700_000_000_123_456_789).unwrap(),
            (1_700_000_000, 123_456_789)
        );
        assert!(stamp_from_ns(i64::MAX).is_err());
        assert!(ns_from_stamp(0, 1_000_000_000).is_err());
    }

    #[test]
    fn imu_layout_matches_ros2_cdr() {
        let m = ImuSample {
            t: 1_000_000_002,
            gyro: Vector3::new(1.0, 2.0, 3.0),
            accel: Vector3::new(4.0, 5.0, 6.0),
        };
        let mut buf = Vec::new();
        write_imu(&mut CdrWriter::new(&mut buf), &m, "imu").unwrap();
        // header: 4 + sec 4 + nsec 4 + len 4 + "imu\0" 4 = 20 → body offset 16, 8-aligned:
        // quaternion at 4+16, then 9 covariances, then angular_velocity.
        assert_eq!(buf.len(), 4 + 16 + 8 * (4 + 9 + 3 + 9 + 3 + 9));
        let gyro_x_at = 4 + 16 + 8 * 13;
        assert_eq!(&buf[gyro_x_at..gyro_x_at + 8], &1.0f64.to_le_bytes());
        let back = read_imu(&buf).unwrap();
        assert_eq!(back, m);
    }
}
