"""benches/kiss_icp_peer.py's merged sweeps (the dump a Rust bench reads): on a short simulated
log with two LiDARs, every sweep holds both scans of the same sweep time, each point is the
LiDAR's point moved into I by the config's T_I_L, and its time is the PointCloud2's `t` after
the sweep's first point. Needs only mcap-ros2-support (KISS-ICP itself is not run here)."""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.reader import read_ros2_messages

sys.path.insert(0, str(Path(__file__).resolve().parent))
import short_corridor  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PEER = ROOT / "benches" / "kiss_icp_peer.py"
REAR = """
[[sensors.lidars]]
name = "rear"
model = "os1-32"
columns = 512
rate_hz = 10.0
translation_m = [-1.5, 0.1, 0.6]
rpy_deg = [0.0, 5.0, 170.0]
body_box = { min_m = [-1.4, -0.85, -0.9], max_m = [1.7, 0.85, 0.45] }
"""
FRAMES = 4


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("peer")
    # short-corridor cut down (1 s static start, the first 12 m) with a second, tilted LiDAR.
    text = short_corridor.simulate(
        out, 1.0, 12.0, edit=lambda t: t.replace("[sensors.uwb]", REAR + "\n[sensors.uwb]")
    )
    assert "name = \"rear\"" in text
    dump = out / "sweeps"
    result = subprocess.run(
        [sys.executable, str(PEER), str(out), "--frames", str(FRAMES), "--dump", str(dump), "--threads", ""],
        check=True, capture_output=True, text=True,
    )
    return out, dump, json.loads(result.stdout)


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def test_dump_index_describes_the_files(run):
    _, dump, report = run
    index = json.loads((dump / "index.json").read_text())
    assert index["format"] == "minenav-merged-sweeps-1" and index["frame"] == "I"
    assert index["lidars"] == ["front", "rear"]
    assert index["count"] == FRAMES == report["sweeps"]
    n = index["points"]
    assert (dump / "xyz.f32").stat().st_size == 12 * n
    assert (dump / "t.f32").stat().st_size == 4 * n
    assert (dump / "lidar.u8").stat().st_size == n
    offset = 0
    for s in index["sweeps"]:
        assert s["offset"] == offset and s["count"] > 0
        assert 0 < s["t1_ns"] - s["t0_ns"] < 100_000_000  # within one 10 Hz period
        offset += s["count"]
    assert offset == n


def test_sweeps_are_both_scans_moved_into_i(run):
    out, dump, _ = run
    config = tomllib.loads((out / "config.toml").read_text())
    t_i_l = {
        l["name"]: (np.array(l["extrinsic_R"]).reshape(3, 3), np.array(l["extrinsic_T"]))
        for l in config["lidar"]
    }
    static_end = None
    scans = {}
    for m in read_ros2_messages(str(out / "sensors.mcap")):
        if m.channel.topic == "/imu" and static_end is None:
            static_end = stamp_ns(m.ros_msg.header) + int(config["alignment"]["static_duration_s"] * 1e9)
        if m.channel.topic.startswith("/lidar/"):
            scans[(m.ros_msg.header.frame_id, stamp_ns(m.ros_msg.header))] = m.ros_msg
    index = json.loads((dump / "index.json").read_text())
    xyz = np.fromfile(dump / "xyz.f32", dtype="<f4").reshape(-1, 3)
    t_s = np.fromfile(dump / "t.f32", dtype="<f4")
    lidar = np.fromfile(dump / "lidar.u8", dtype="u1")
    stamps = sorted({s for (_, s) in scans if s >= static_end})
    assert len(stamps) >= FRAMES
    for sweep, stamp in zip(index["sweeps"], stamps):
        a, n = sweep["offset"], sweep["count"]
        assert sweep["t0_ns"] >= stamp
        for k, name in enumerate(index["lidars"]):
            msg = scans[(name, stamp)]
            raw = np.frombuffer(msg.data, dtype=np.dtype({
                "names": ["x", "y", "z", "t"], "formats": ["<f4", "<f4", "<f4", "<u4"],
                "offsets": [0, 4, 8, 16], "itemsize": msg.point_step,
            }))
            p_l = np.stack([raw["x"], raw["y"], raw["z"]], axis=1).astype(np.float64)
            mine = lidar[a : a + n] == k
            assert mine.sum() == len(raw), f"{name}: {mine.sum()} points in the sweep, {len(raw)} in the scan"
            r, t = t_i_l[name]
            expected = p_l @ r.T + t
            assert np.abs(xyz[a : a + n][mine] - expected).max() < 1e-4
            t_abs = stamp + raw["t"].astype(np.int64)
            got = sweep["t0_ns"] + t_s[a : a + n][mine].astype(np.float64) * 1e9
            assert np.abs(got - t_abs).max() < 1e3  # float32 seconds: better than 1 µs
