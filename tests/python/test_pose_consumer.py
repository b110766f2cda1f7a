"""examples/pose_consumer.py receives the daemon's poses over iceoryx2 in its own process:
one JSON object per pose with t_ns, seq, position_m, quaternion_xyzw and status, contiguous
sequence numbers, and the same poses as `minenav replay` gives offline."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import short_corridor  # noqa: E402

BIN = os.environ.get("MINENAV_BIN", "target/debug/minenav")
ROOT = Path(__file__).resolve().parents[2]
CONSUMER = ROOT / "examples" / "pose_consumer.py"


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("daemon")
    short_corridor.simulate(out, 3.0, 30.0, no_lidar=True)
    prefix = f"minenav-pytest-{os.getpid()}"
    cfg = out / "run.toml"
    cfg.write_text((out / "config.toml").read_text() + f'\n[daemon]\nservice_prefix = "{prefix}"\n')
    subprocess.run(
        [BIN, "replay", str(out / "sensors.mcap"), "--config", str(cfg), "-o", str(out / "offline"), "--quiet"],
        check=True,
    )
    return out, cfg


def read_tum(path):
    poses = {}
    for line in path.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        v = line.split()
        sec, _, frac = v[0].partition(".")  # exact: a float64 cannot hold 19 digits
        t_ns = int(sec) * 1_000_000_000 + int(frac.ljust(9, "0")[:9])
        poses[t_ns] = [float(x) for x in v[1:4]]
    return poses


def test_python_consumer_gets_the_daemons_poses(sim):
    out, cfg = sim
    count = 300
    consumer = subprocess.Popen(
        [sys.executable, str(CONSUMER), "--config", str(cfg), "--count", str(count), "--timeout-s", "60"],
        stdout=subprocess.PIPE,
        text=True,
    )
    daemon = subprocess.Popen(
        [BIN, "run", "--config", str(cfg), "--replay", str(out / "sensors.mcap"), "--speed", "8"],
        stderr=subprocess.PIPE,
        text=True,
    )
    # Read the consumer's output while it runs (a full pipe would stall it).
    stdout, _ = consumer.communicate(timeout=60)
    _, daemon_err = daemon.communicate(timeout=60)
    assert daemon.returncode == 0, daemon_err
    assert consumer.returncode == 0, daemon_err
    lines = [json.loads(l) for l in stdout.splitlines()]
    assert len(lines) == count
    for key in ("t_ns", "seq", "position_m", "quaternion_xyzw", "status"):
        assert key in lines[0]
    seqs = [l["seq"] for l in lines]
    assert seqs == list(range(seqs[0], seqs[0] + count))
    assert all(l["status"] & (1 << 8) for l in lines), "IMU_OK bit"
    offline = read_tum(out / "offline" / "trajectory.tum")
    for l in lines:
        ref = offline.get(l["t_ns"])
        assert ref is not None, f"no offline pose at {l['t_ns']}"
        d = sum((a - b) ** 2 for a, b in zip(l["position_m"], ref)) ** 0.5
        assert d < 0.02, (l, ref)
    q = lines[-1]["quaternion_xyzw"]
    assert abs(sum(x * x for x in q) - 1.0) < 1e-9
