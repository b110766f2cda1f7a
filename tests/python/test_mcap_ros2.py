"""Our sensor log opens in standard ROS 2 tooling: mcap-ros2-support decodes every topic of a
log written by LogWriter (examples/write_sample_log.rs) from the schema records alone, and the
values are the ones the example wrote.
"""

import math
import os
import subprocess

import pytest
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages

EXAMPLE = os.environ.get("MINENAV_SAMPLE_LOG_BIN", "target/debug/examples/write_sample_log")
T0 = 1_714_003_200_500_000_000
MS = 1_000_000


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("log") / "sample.mcap"
    if os.path.exists(EXAMPLE):
        cmd = [EXAMPLE, str(path)]
    else:
        cmd = ["cargo", "run", "--quiet", "--example", "write_sample_log", "--", str(path)]
    subprocess.run(cmd, check=True)
    return path


@pytest.fixture(scope="module")
def messages(log_path):
    out = {}
    for m in read_ros2_messages(str(log_path), log_time_order=False):
        out.setdefault(m.channel.topic, []).append(m)
    return out


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def test_container_follows_the_ros2_profile(log_path):
    with open(log_path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == "ros2"
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert all("offered_qos_profiles" in c.metadata for c in summary.channels.values())
    assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
    names = {summary.schemas[c.schema_id].name: c.topic for c in summary.channels.values()}
    assert names == {
        "sensor_msgs/msg/Imu": "/imu",
        "minenav_msgs/msg/WheelTicks": "/wheel/ticks",
        "sensor_msgs/msg/PointCloud2": "/lidar/front/points",
        "minenav_msgs/msg/TargetBeacon": "/uwb/beacon",
        "sensor_msgs/msg/NavSatFix": "/gnss/fix",
        "geometry_msgs/msg/PoseStamped": "/truth/pose",
    }


def test_imu(messages):
    imu = messages["/imu"]
    assert len(imu) == 3
    for i, m in enumerate(imu):
        msg = m.ros_msg
        assert stamp_ns(msg.header) == T0 + 10 * MS * i
        assert m.publish_time_ns == m.log_time_ns == T0 + 10 * MS * i
        assert msg.header.frame_id == "imu"
        assert msg.orientation_covariance[0] == -1.0
        assert msg.orientation.w == 1.0
        g, a = msg.angular_velocity, msg.linear_acceleration
        assert (g.x, g.y, g.z) == (0.001 * i, -0.002, 7.292115e-5)
        assert (a.x, a.y, a.z) == (0.01, 0.02 * i, 9.80665)


def test_wheel_ticks(messages):
    (m,) = messages["/wheel/ticks"]
    assert (m.ros_msg.left, m.ros_msg.right) == (1024, -3)
    assert stamp_ns(m.ros_msg.header) == T0 + 50 * MS
    assert m.ros_msg.header.frame_id == "odometer"


def test_point_cloud(messages):
    (m,) = messages["/lidar/front/points"]
    msg = m.ros_msg
    assert stamp_ns(msg.header) == T0 + 60 * MS
    # Received when the sweep is complete: at its last point, 75 µs after the first.
    assert m.log_time_ns == T0 + 60 * MS + 75_000
    assert msg.header.frame_id == "front"
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 4, 24, 96)
    assert not msg.is_bigendian and msg.is_dense
    fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    assert fields == [
        ("x", 0, 7, 1),
        ("y", 4, 7, 1),
        ("z", 8, 7, 1),
        ("intensity", 12, 7, 1),
        ("t", 16, 6, 1),
        ("ring", 20, 4, 1),
    ]
    import struct

    data = bytes(msg.data)
    assert len(data) == 96
    for i in range(4):
        x, y, z, inten, t, ring = struct.unpack_from("<ffffIH", data, 24 * i)
        assert (x, y, z, inten, t, ring) == (1.5 + i, -0.25 * i, 2.0, 100.0 + i, 25_000 * i, 10 + i)


def test_beacon(messages):
    (m,) = messages["/uwb/beacon"]
    msg = m.ros_msg
    assert msg.id == 42
    assert (msg.latitude_deg, msg.longitude_deg, msg.height_m) == (39.123456789, 116.987654321, -250.5)
    assert msg.rssi_dbm == -68.5
    assert msg.header.frame_id == "uwb"


def test_gnss(messages):
    (m,) = messages["/gnss/fix"]
    msg = m.ros_msg
    assert msg.status.status == 2
    assert msg.status.service == 1
    assert (msg.latitude, msg.longitude, msg.altitude) == (39.5, 116.25, 48.75)
    assert list(msg.position_covariance) == [0.0004, 0, 0, 0, 0.0004, 0, 0, 0, 0.0025]
    assert msg.position_covariance_type == 2
    assert msg.header.frame_id == "gnss"


def test_truth_pose(messages):
    (m,) = messages["/truth/pose"]
    msg = m.ros_msg
    assert msg.header.frame_id == "G"
    p, q = msg.pose.position, msg.pose.orientation
    assert (p.x, p.y, p.z) == (10.0, -20.0, -300.5)
    s = math.sqrt(0.5)
    assert (q.x, q.y) == (0.0, 0.0)
    assert q.z == pytest.approx(s, abs=1e-15) and q.w == pytest.approx(s, abs=1e-15)
