"""`minenav sim` output opens in standard ROS 2 tooling: mcap-ros2-support decodes every topic
of a simulated log from its schema records alone, and the values are physically right (gravity
and Earth rate at rest, cumulative wheel ticks, beacons of the scenario's targets, PointCloud2
layout of docs/formats.md)."""

import math
import struct
import sys
from pathlib import Path

import pytest
from mcap_ros2.reader import read_ros2_messages

sys.path.insert(0, str(Path(__file__).resolve().parent))
import short_corridor  # noqa: E402


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    # short-corridor, cut down: 3 s static start and only the first 30 m (keeps the test quick).
    short_corridor.simulate(out, 3.0, 30.0)
    return out


@pytest.fixture(scope="module")
def messages(sim_dir):
    out = {}
    for m in read_ros2_messages(str(sim_dir / "sensors.mcap"), log_time_order=False):
        out.setdefault(m.channel.topic, []).append(m)
    return out


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def test_topics_and_types(messages):
    types = {t: ms[0].schema.name for t, ms in messages.items()}
    assert types == {
        "/imu": "sensor_msgs/msg/Imu",
        "/truth/pose": "geometry_msgs/msg/PoseStamped",
        "/wheel/ticks": "minenav_msgs/msg/WheelTicks",
        "/uwb/beacon": "minenav_msgs/msg/TargetBeacon",
        "/lidar/front/points": "sensor_msgs/msg/PointCloud2",
    }


def test_imu_at_rest_measures_gravity_and_earth_rate(messages):
    imu = [m.ros_msg for m in messages["/imu"]]
    t0 = stamp_ns(imu[0].header)
    still = [m for m in imu if stamp_ns(m.header) < t0 + 2_900_000_000]
    assert len(still) == 290
    assert all(m.header.frame_id == "imu" and m.orientation_covariance[0] == -1 for m in still)
    n = len(still)
    fz = sum(m.linear_acceleration.z for m in still) / n
    wx = sum(m.angular_velocity.x for m in still) / n
    wy = sum(m.angular_velocity.y for m in still) / n
    wz = sum(m.angular_velocity.z for m in still) / n
    # Normal gravity at 39° N, ~1201 m: 9.7971 m/s² (bias 50 µg, noise averages down).
    assert abs(fz - 9.7971) < 3e-3
    # Facing East: the Earth rate is (0, Ω cos φ, Ω sin φ) in the body.
    omega = 7.292115e-5
    lat = math.radians(39.0)
    assert abs(wx) < 2e-6
    assert abs(wy - omega * math.cos(lat)) < 2e-6
    assert abs(wz - omega * math.sin(lat)) < 2e-6
    # Stamps are 10 ms apart, exactly.
    stamps = [stamp_ns(m.header) for m in imu]
    assert all(b - a == 10_000_000 for a, b in zip(stamps, stamps[1:]))


def test_truth_pose_frame_and_start(messages):
    truth = [m.ros_msg for m in messages["/truth/pose"]]
    assert truth[0].header.frame_id == "G"
    p = truth[0].pose.position
    # O starts at (0, 0, r_true); T_I_O = (-0.3, 0, -0.5) puts I at (0.3, 0, 0.8514).
    assert (round(p.x, 6), round(p.y, 6), round(p.z, 6)) == (0.3, 0.0, 0.8514)
    q = truth[0].pose.orientation
    assert abs(q.w - 1.0) < 1e-12


def test_wheel_ticks_are_cumulative_and_cover_the_route(messages):
    ticks = [m.ros_msg for m in messages["/wheel/ticks"]]
    assert ticks[0].left == 0 and ticks[0].right == 0
    assert all(b.left >= a.left and b.right >= a.right for a, b in zip(ticks, ticks[1:]))
    metres = (ticks[-1].left + ticks[-1].right) / 2 / 2048 * 2 * math.pi * 0.3514
    assert abs(metres - 30.0) < 0.03


def test_beacon_of_target_1(messages):
    pymap3d = pytest.importorskip("pymap3d")
    beacons = [m.ros_msg for m in messages["/uwb/beacon"]]
    # Target 1 at (43.4, -2.0, 1.5) in G comes within the 15 m range near the end of the route
    # (the vehicle stops with I at x = 30.3 m); target 2 (in the branch) never does.
    assert beacons and all(b.id == 1 for b in beacons)
    lat, lon, h = pymap3d.enu2geodetic(43.4, -2.0, 1.5, 39.0, 110.3, 1200.0)
    for b in beacons:
        assert abs(b.latitude_deg - lat) < 1e-9 and abs(b.longitude_deg - lon) < 1e-9
        assert abs(b.height_m - h) < 1e-4
        # Log-distance model: -40 dBm at 1 m, exponent 2, 2 dB noise, 10..15 m away.
        assert -40 - 20 * math.log10(15.0) - 8 < b.rssi_dbm < -40 - 20 * math.log10(10.0) + 8


def test_point_cloud_layout(messages):
    clouds = [m.ros_msg for m in messages["/lidar/front/points"]]
    assert len(clouds) >= 50
    c = clouds[0]
    assert c.header.frame_id == "front"
    fields = [(f.name, f.datatype) for f in c.fields]
    # FLOAT32 = 7, UINT32 = 6, UINT16 = 4 (sensor_msgs/PointField).
    assert fields == [("x", 7), ("y", 7), ("z", 7), ("intensity", 7), ("t", 6), ("ring", 4)]
    assert c.height == 1 and c.width * c.point_step == len(c.data) and c.width > 15_000
    offs = {f.name: f.offset for f in c.fields}
    ranges = []
    for i in range(0, c.width, 97):
        base = i * c.point_step
        x, y, z = struct.unpack_from("<fff", c.data, base + offs["x"])
        t, = struct.unpack_from("<I", c.data, base + offs["t"])
        ring, = struct.unpack_from("<H", c.data, base + offs["ring"])
        assert 0 <= t < 100_000_000 and 0 <= ring < 64
        ranges.append(math.sqrt(x * x + y * y + z * z))
    # Inside a 5 m wide, 4 m high roadway: most returns are within a few metres.
    ranges.sort()
    assert 1.0 < ranges[len(ranges) // 2] < 10.0
