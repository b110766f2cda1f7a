"""The live view (issue 22) seen by clients that are not ours: the Foxglove WebSocket protocol as
published (foxglove_ws.py, on the `websockets` package) and the `mcap` reader.

- `minenav run --replay` with `[view]` on: a client subscribes to every channel, every message
  decodes against its advertised schema, and the pose it receives is the iceoryx2 pose of the same
  stamp (examples/pose_consumer.py reads that one), bit for bit.
- `minenav replay --record-view FILE`: the MCAP opens in the `mcap` reader, carries every channel,
  each message decodes against its schema record, and the pose is `published.tum`'s.
- `minenav replay --view` serves a replay to a client that subscribes, while another sends
  garbage; a port in use stops `replay --view` with a clear error but not the daemon.

The log: short-corridor cut to a 3 s static start and 12 m, with a surface patch at the start so
that GNSS fixes come (≈ 4 s to simulate in a debug build)."""

import json
import os
import re
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from mcap.reader import make_reader

sys.path.insert(0, str(Path(__file__).resolve().parent))
from foxglove_ws import Client, Decoder  # noqa: E402
import short_corridor  # noqa: E402

BIN = os.environ.get("MINENAV_BIN", "target/debug/minenav")
ROOT = Path(__file__).resolve().parents[2]
CONSUMER = ROOT / "examples" / "pose_consumer.py"
TOPICS = {
    "/minenav/pose",
    "/tf",
    "/minenav/sweep",
    "/minenav/local_map",
    "/minenav/targets",
    "/minenav/trajectory",
    "/minenav/health",
    "/minenav/degeneracy",
    "/minenav/gnss",
}
SWEEP_POINTS = 5000
LIDAR = "front"


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("view")

    def edit(text):
        text = text.replace("end_still_s = 3.0", "end_still_s = 1.0")
        text = text.replace(
            "[network]\nmesh_step_m = 0.5\n",
            "[network]\nmesh_step_m = 0.5\n\n[network.surface]\nmin_en = [-10.0, -10.0]\nmax_en = [4.0, 10.0]\nheight_m = -1.0\n",
        )
        return text + "\n[sensors.gnss]\nrate_hz = 5.0\nlever_arm_m = [0.0, 0.0, 1.0]\n"

    short_corridor.simulate(out, 3.0, 12.0, edit=edit, sim_out=out / "sim")
    return out


def config(sim, port=0, enabled=True):
    prefix = f"minenav-view-{os.getpid()}-{port}"
    cfg = sim / f"view-{port}.toml"
    cfg.write_text(
        (sim / "sim" / "config.toml").read_text()
        + f'\n[daemon]\nservice_prefix = "{prefix}"\n'
        + f'\n[view]\nenabled = {"true" if enabled else "false"}\nport = {port}\nsweep_points = {SWEEP_POINTS}\n'
    )
    return cfg


class Proc:
    """A minenav process whose stderr is read as it comes (for the address it serves on)."""

    def __init__(self, args):
        self.p = subprocess.Popen([BIN, *args], stderr=subprocess.PIPE, text=True)
        self.lines = []
        self.url = None
        self.ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stderr:
            self.lines.append(line)
            m = re.search(r"ws://([0-9.]+:[0-9]+)", line)
            if m and self.url is None:
                self.url = "ws://" + m.group(1)
                self.ready.set()
        self.ready.set()

    def wait_url(self):
        assert self.ready.wait(60), "no address"
        assert self.url, "".join(self.lines)
        return self.url

    def finish(self, timeout=120):
        self.p.wait(timeout=timeout)
        return self.p.returncode, "".join(self.lines)


def t_ns(stamp):
    return stamp.seconds * 1_000_000_000 + stamp.nanos


def check_message(topic, m):
    """What each channel's message must hold beyond decoding."""
    if topic == "/minenav/pose":
        assert m.frame_id == "G"
        q = m.pose.orientation
        assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1.0) < 1e-9
    elif topic == "/tf":
        assert [(t.parent_frame_id, t.child_frame_id) for t in m.transforms] == [("G", "body"), ("body", LIDAR)]
    elif topic in ("/minenav/sweep", "/minenav/local_map"):
        assert m.frame_id == "G" and m.point_stride in (12, 16)
        n = len(m.data) // m.point_stride
        assert len(m.data) == n * m.point_stride and n > 0
        assert [f.name for f in m.fields][:3] == ["x", "y", "z"]
        if topic == "/minenav/sweep":
            assert n <= SWEEP_POINTS
    elif topic == "/minenav/targets":
        ids = {e.id for e in m.entities}
        assert {"keyframes", "target/1", "target/2"} <= ids
        t1 = next(e for e in m.entities if e.id == "target/1")
        assert t1.texts[0].text == "T1" and len(t1.spheres) == 1
    elif topic == "/minenav/gnss":
        assert 38.9 < m.latitude < 39.1 and 110.2 < m.longitude < 110.4
    elif topic == "/minenav/health":
        assert m["view"]["dropped"] == 0
        assert any(d["kind"] == "view" for d in m["drivers"])


def test_a_foxglove_client_sees_the_daemons_pose(sim):
    cfg = config(sim)
    consumer = subprocess.Popen(
        [sys.executable, str(CONSUMER), "--config", str(cfg), "--count", "1000", "--timeout-s", "60"],
        stdout=subprocess.PIPE,
        text=True,
    )
    daemon = Proc(["run", "--config", str(cfg), "--replay", str(sim / "sim" / "sensors.mcap"), "--speed", "4"])
    client = Client(daemon.wait_url())
    client.read_advertisements(TOPICS)
    client.subscribe_all()
    got = {}
    for topic, log_time, m in client.messages():
        check_message(topic, m)
        got.setdefault(topic, []).append((log_time, m))
    code, err = daemon.finish()
    assert code == 0, err
    stdout, _ = consumer.communicate(timeout=60)
    # GNSS comes only during the first seconds of the log; everything else all along.
    assert TOPICS - {"/minenav/gnss"} <= set(got), (set(got), err)
    iceoryx = {p["t_ns"]: p for p in map(json.loads, stdout.splitlines())}
    matched = 0
    for log_time, m in got["/minenav/pose"]:
        assert log_time == t_ns(m.timestamp)
        p = iceoryx.get(log_time)
        if p is None:
            continue
        pos, q = m.pose.position, m.pose.orientation
        assert [pos.x, pos.y, pos.z] == p["position_m"]
        assert [q.x, q.y, q.z, q.w] == p["quaternion_xyzw"]
        matched += 1
    assert matched >= 50, (matched, len(got["/minenav/pose"]), len(iceoryx))


def read_tum(path):
    poses = {}
    for line in path.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        v = line.split()
        sec, _, frac = v[0].partition(".")
        poses[int(sec) * 1_000_000_000 + int(frac.ljust(9, "0")[:9])] = [float(x) for x in v[1:]]
    return poses


def test_record_view_opens_in_the_mcap_reader_with_every_channel(sim):
    cfg = config(sim, enabled=False)
    out, rec = sim / "rec", sim / "view.mcap"
    rec.unlink(missing_ok=True)
    subprocess.run(
        [BIN, "replay", str(sim / "sim" / "sensors.mcap"), "--config", str(cfg), "-o", str(out), "--quiet", "--record-view", str(rec)],
        check=True,
    )
    published = read_tum(out / "published.tum")
    decoders, counts, poses = {}, {}, 0
    with open(rec, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.id not in decoders:
                decoders[channel.id] = Decoder(channel.topic, channel.message_encoding, schema.name, schema.encoding, schema.data)
            m = decoders[channel.id].decode(message.data)
            check_message(channel.topic, m)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/minenav/pose":
                ref = published[t_ns(m.timestamp)]
                got = [m.pose.position.x, m.pose.position.y, m.pose.position.z]
                got += [m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w]
                assert max(abs(a - b) for a, b in zip(got, ref)) < 1e-8, (got, ref)
                poses += 1
    assert set(counts) == TOPICS, counts
    # 50 Hz of a 14.8 s log; a sweep (and its degeneracy line) per registered LiDAR sweep.
    assert 700 <= poses <= 760, counts
    summary = json.loads((out / "summary.json").read_text())
    assert counts["/minenav/sweep"] == counts["/minenav/degeneracy"] >= summary["counters"]["lidar"]["updates"]


def test_replay_view_serves_a_client_while_another_sends_garbage(sim):
    cfg = config(sim)
    replay = Proc(["replay", str(sim / "sim" / "sensors.mcap"), "--config", str(cfg), "-o", str(sim / "served"), "--quiet", "--view"])
    url = replay.wait_url()
    host, port = url[len("ws://") :].split(":")
    # Not even a WebSocket handshake.
    with socket.create_connection((host, int(port))) as s:
        s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n\x00\xff garbage")
    bad = Client(url)
    for junk in ["not json", '{"op": "nonsense"}', '{"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 987654}]}']:
        bad.ws.send(junk)
    bad.ws.send(b"\x07\x00garbage")
    good = Client(url)
    good.read_advertisements(TOPICS)
    good.subscribe_all()
    got = set()
    for topic, _, m in good.messages():
        check_message(topic, m)
        got.add(topic)
    code, err = replay.finish()
    assert code == 0, err
    assert got == TOPICS, got
    assert "panicked" not in err


def test_a_port_in_use_stops_replay_view_but_not_the_daemon(sim):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        cfg = config(sim, port=port)
        r = subprocess.run(
            [BIN, "replay", str(sim / "sim" / "sensors.mcap"), "--config", str(cfg), "-o", str(sim / "x"), "--quiet", "--view"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode != 0 and f"cannot serve on 127.0.0.1:{port}" in r.stderr, r.stderr
        r = subprocess.run(
            [BIN, "run", "--config", str(cfg), "--replay", str(sim / "sim" / "sensors.mcap"), "--speed", "8"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stderr
        assert f"cannot serve on 127.0.0.1:{port}" in r.stderr and "navigating on" in r.stderr, r.stderr
        assert re.search(r"run: [1-9][0-9]* poses published", r.stderr), r.stderr
