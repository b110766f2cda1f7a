//! ROS 2 message definitions for the MCAP schema records (encoding `ros2msg`).
//!
//! A schema's data is the "complete message definition" as rosbag2 writes it: the type's own
//! `.msg` text first, then every type it depends on (recursively, each once), each preceded by a
//! line of 80 `=` and a line `MSG: pkg/msg/Type` (ros2/rosbag2 docs/message_definition_encoding.md).
//! The texts are those of the ROS 2 Humble interface packages with comments dropped; field names,
//! types, constants and defaults are kept, since decoders such as `mcap-ros2-support` build their
//! deserialiser from them.

/// One `.msg` definition and the types its fields use directly.
pub struct MsgDef {
    /// `pkg/msg/Type`, as the MCAP schema name.
    pub name: &'static str,
    pub text: &'static str,
    pub deps: &'static [&'static MsgDef],
}

pub const TIME: MsgDef = MsgDef {
    name: "builtin_interfaces/msg/Time",
    text: "int32 sec\nuint32 nanosec\n",
    deps: &[],
};

pub const HEADER: MsgDef = MsgDef {
    name: "std_msgs/msg/Header",
    text: "builtin_interfaces/Time stamp\nstring frame_id\n",
    deps: &[&TIME],
};

pub const VECTOR3: MsgDef = MsgDef {
    name: "geometry_msgs/msg/Vector3",
    text: "float64 x\nfloat64 y\nfloat64 z\n",
    deps: &[],
};

pub const POINT: MsgDef = MsgDef {
    name: "geometry_msgs/msg/Point",
    text: "float64 x\nfloat64 y\nfloat64 z\n",
    deps: &[],
};

pub const QUATERNION: MsgDef = MsgDef {
    name: "geometry_msgs/msg/Quaternion",
    text: "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    deps: &[],
};

pub const POSE: MsgDef = MsgDef {
    name: "geometry_msgs/msg/Pose",
    text: "Point position\nQuaternion orientation\n",
    deps: &[&POINT, &QUATERNION],
};

pub const POSE_STAMPED: MsgDef = MsgDef {
    name: "geometry_msgs/msg/PoseStamped",
    text: "std_msgs/Header header\nPose pose\n",
    deps: &[&HEADER, &POSE],
};

pub const IMU: MsgDef = MsgDef {
    name: "sensor_msgs/msg/Imu",
    text: "std_msgs/Header header\n\
geometry_msgs/Quaternion orientation\n\
float64[9] orientation_covariance\n\
geometry_msgs/Vector3 angular_velocity\n\
float64[9] angular_velocity_covariance\n\
geometry_msgs/Vector3 linear_acceleration\n\
float64[9] linear_acceleration_covariance\n",
    deps: &[&HEADER, &QUATERNION, &VECTOR3],
};

pub const POINT_FIELD: MsgDef = MsgDef {
    name: "sensor_msgs/msg/PointField",
    text: "uint8 INT8    = 1\n\
uint8 UINT8   = 2\n\
uint8 INT16   = 3\n\
uint8 UINT16  = 4\n\
uint8 INT32   = 5\n\
uint8 UINT32  = 6\n\
uint8 FLOAT32 = 7\n\
uint8 FLOAT64 = 8\n\
string name\n\
uint32 offset\n\
uint8  datatype\n\
uint32 count\n",
    deps: &[],
};

pub const POINT_CLOUD2: MsgDef = MsgDef {
    name: "sensor_msgs/msg/PointCloud2",
    text: "std_msgs/Header header\n\
uint32 height\n\
uint32 width\n\
PointField[] fields\n\
bool    is_bigendian\n\
uint32  point_step\n\
uint32  row_step\n\
uint8[] data\n\
bool is_dense\n",
    deps: &[&HEADER, &POINT_FIELD],
};

pub const NAV_SAT_STATUS: MsgDef = MsgDef {
    name: "sensor_msgs/msg/NavSatStatus",
    text: "int8 STATUS_NO_FIX =  -1\n\
int8 STATUS_FIX =      0\n\
int8 STATUS_SBAS_FIX = 1\n\
int8 STATUS_GBAS_FIX = 2\n\
int8 status\n\
uint16 SERVICE_GPS =     1\n\
uint16 SERVICE_GLONASS = 2\n\
uint16 SERVICE_COMPASS = 4\n\
uint16 SERVICE_GALILEO = 8\n\
uint16 service\n",
    deps: &[],
};

pub const NAV_SAT_FIX: MsgDef = MsgDef {
    name: "sensor_msgs/msg/NavSatFix",
    text: "std_msgs/Header header\n\
NavSatStatus status\n\
float64 latitude\n\
float64 longitude\n\
float64 altitude\n\
float64[9] position_covariance\n\
uint8 COVARIANCE_TYPE_UNKNOWN = 0\n\
uint8 COVARIANCE_TYPE_APPROXIMATED = 1\n\
uint8 COVARIANCE_TYPE_DIAGONAL_KNOWN = 2\n\
uint8 COVARIANCE_TYPE_KNOWN = 3\n\
uint8 position_covariance_type\n",
    deps: &[&HEADER, &NAV_SAT_STATUS],
};

pub const WHEEL_TICKS: MsgDef = MsgDef {
    name: "minenav_msgs/msg/WheelTicks",
    text: "# Cumulative encoder pulses of the left and right wheel.\n\
std_msgs/Header header\n\
int64 left\n\
int64 right\n",
    deps: &[&HEADER],
};

pub const TARGET_BEACON: MsgDef = MsgDef {
    name: "minenav_msgs/msg/TargetBeacon",
    text: "# What a target's UWB tag broadcasts: its id and surveyed WGS-84 position.\n\
std_msgs/Header header\n\
uint32 id\n\
float64 latitude_deg\n\
float64 longitude_deg\n\
float64 height_m\n\
float32 rssi_dbm\n",
    deps: &[&HEADER],
};

/// The complete `ros2msg` definition of `def`: its text, then each transitive dependency once.
pub fn full_definition(def: &MsgDef) -> String {
    let mut seen: Vec<&'static str> = Vec::new();
    let mut order: Vec<&MsgDef> = Vec::new();
    collect_deps(def, &mut seen, &mut order);
    let mut out = String::from(def.text);
    for dep in order {
        out.push_str(&"=".repeat(80));
        out.push_str("\nMSG: ");
        out.push_str(dep.name);
        out.push('\n');
        out.push_str(dep.text);
    }
    out
}

fn collect_deps<'d>(def: &'d MsgDef, seen: &mut Vec<&'static str>, order: &mut Vec<&'d MsgDef>) {
    for dep in def.deps {
        if !seen.contains(&dep.name) {
            seen.push(dep.name);
            order.push(dep);
            collect_deps(dep, seen, order);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_stamped_lists_each_dependency_once() {
        let text = full_definition(&POSE_STAMPED);
        assert!(text.starts_with("std_msgs/Header header\nPose pose\n"));
        for dep in [
            "std_msgs/msg/Header",
            "builtin_interfaces/msg/Time",
            "geometry_msgs/msg/Pose",
            "geometry_msgs/msg/Point",
            "geometry_msgs/msg/Quaternion",
        ] {
            assert_eq!(text.matches(&format!("\nMSG: {dep}\n")).count(), 1, "{dep}");
        }
        let separator = format!("{}\nMSG: ", "=".repeat(80));
        assert_eq!(text.matches(&separator).count(), 5);
    }
}
