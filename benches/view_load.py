"""What the live view costs the estimator, and what a slow client loses (issue 22).

    python3 benches/view_load.py sweeps [--bin target/release/minenav] [--clients -1,0,1,3]
        `minenav run --replay` (real time) of a short-corridor LiDAR log with `[view]` on and N
        clients subscribed to every channel (reading, not decoding); the estimator thread's CPU
        time (from /proc, its thread is named "estimator") per LiDAR sweep, and the view's counters.
    python3 benches/view_load.py slow [--bin ...]
        the same with one normal client and one that subscribes to everything and then reads one
        reads 20 messages a second: what each received, the view's queue drops, the iceoryx2 poses.
    python3 benches/view_load.py client --url ws://HOST:PORT --seconds S [--read-every-s X]
        one client (benches/pose_latency.rs starts these with MINENAV_VIEW_CLIENTS=N).

Clients are tests/python/foxglove_ws.py (the published protocol on `websockets`)."""

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "python"))
from foxglove_ws import Client  # noqa: E402

TOPICS = {"/minenav/pose", "/tf", "/minenav/sweep", "/minenav/local_map", "/minenav/targets",
          "/minenav/trajectory", "/minenav/health", "/minenav/degeneracy", "/minenav/gnss"}


def run_client(url, seconds, read_every_s=0.0, out=None):
    """Subscribes to every channel and reads raw frames for `seconds` (or until the server
    closes); counts messages per channel. `read_every_s` > 0: one frame per that many seconds."""
    c = Client(url)
    c.read_advertisements(TOPICS)
    c.subscribe_all()
    counts, last_health, last_pose = {}, None, None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            frame = c.ws.recv(timeout=max(0.01, end - time.monotonic()))
        except TimeoutError:
            break
        except Exception as e:  # the server closed (the run ended) or dropped us
            counts["closed"] = repr(e)[:120]
            break
        if isinstance(frame, str) or frame[0] != 1:
            continue
        sub = int.from_bytes(frame[1:5], "little")
        topic = c.channels[c.subscriptions[sub]]["topic"]
        counts[topic] = counts.get(topic, 0) + 1
        if topic == "/minenav/pose":
            # Poses come every 1/pose_rate_hz (20 ms) of log time: a longer step is a loss.
            t = int.from_bytes(frame[5:13], "little")
            if last_pose is not None and t - last_pose > 30_000_000:
                counts["pose_gaps"] = counts.get("pose_gaps", 0) + 1
                counts["poses_missed"] = counts.get("poses_missed", 0) + round((t - last_pose) / 20e6) - 1
            last_pose = t
        if topic == "/minenav/health":
            last_health = json.loads(frame[13:])
        if read_every_s > 0:
            time.sleep(read_every_s)
    try:
        c.close()
    except Exception:
        pass
    if out is not None:
        out.append({"counts": counts, "health": last_health})
    return counts


def sim_log(dirpath, bin_):
    text = (ROOT / "scenarios" / "short-corridor.toml").read_text()
    text = text.replace("static_start_s = 10.0", "static_start_s = 3.0")
    (dirpath / "scenario.toml").write_text(text)
    subprocess.run([bin_, "sim", str(dirpath / "scenario.toml"), "-q", "-o", str(dirpath / "sim")], check=True)
    # The sweeps the estimator processes on this log (what the daemon's CPU time is divided by).
    subprocess.run([bin_, "replay", str(dirpath / "sim" / "sensors.mcap"), "--config", str(dirpath / "sim" / "config.toml"),
                    "-o", str(dirpath / "est"), "--quiet"], check=True, capture_output=True)
    summary = json.loads((dirpath / "est" / "summary.json").read_text())
    return dirpath / "sim", summary["counters"]["lidar"]["sweeps"]


def thread_cpu_s(pid, name):
    """utime + stime of the thread called `name` of process `pid`, s."""
    tick = os.sysconf("SC_CLK_TCK")
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            if (task / "comm").read_text().strip() == name:
                f = (task / "stat").read_text().rsplit(")", 1)[1].split()
                return (int(f[11]) + int(f[12])) / tick
        except OSError:
            continue
    return None


def daemon_run(bin_, sim, clients, slow=False, speed=1.0):
    prefix = f"minenav-viewload-{os.getpid()}"
    cfg = sim / "view-load.toml"
    cfg.write_text((sim / "config.toml").read_text()
                   + f'\n[daemon]\nservice_prefix = "{prefix}"\n[view]\nenabled = {"true" if clients >= 0 else "false"}\nport = 0\n')
    p = subprocess.Popen([bin_, "run", "--config", str(cfg), "--replay", str(sim / "sensors.mcap"),
                          "--speed", str(speed)], stderr=subprocess.PIPE, text=True)
    lines, url = [], None
    for line in p.stderr if clients >= 0 else []:
        lines.append(line)
        m = re.search(r"ws://([0-9.]+:[0-9]+)", line)
        if m:
            url = "ws://" + m.group(1)
            break
    assert url or clients < 0, "".join(lines)
    threading.Thread(target=lambda: lines.extend(p.stderr), daemon=True).start()
    results, threads = [], []
    for k in range(clients):
        # The slow one reads 20 messages a second (the stream is ~120/s) for the log's length.
        every, seconds = (0.05, 40.0) if slow and k == 1 else (0.0, 3600.0)
        t = threading.Thread(target=run_client, args=(url, seconds, every, results), daemon=True)
        t.start()
        threads.append(t)
    cpu = None
    while p.poll() is None:
        c = thread_cpu_s(p.pid, "estimator")
        cpu = c if c is not None else cpu
        time.sleep(0.2)
    for t in threads:
        t.join(timeout=60)
    return cpu, "".join(lines), results


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["sweeps", "slow", "client"])
    ap.add_argument("--bin", default=os.environ.get("MINENAV_BIN", "target/release/minenav"))
    ap.add_argument("--clients", default="-1,0,1,3", help="-1: the view off")
    ap.add_argument("--url")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--read-every-s", type=float, default=0.0)
    args = ap.parse_args()
    if args.mode == "client":
        print(json.dumps(run_client(args.url, args.seconds, args.read_every_s)))
        return
    with tempfile.TemporaryDirectory() as d:
        sim, sweeps = sim_log(Path(d), args.bin)
        out = []
        plan = [int(n) for n in args.clients.split(",")] if args.mode == "sweeps" else [2]
        for n in plan:
            cpu, err, results = daemon_run(args.bin, sim, n, slow=args.mode == "slow")
            m = re.search(r"run: (\d+) poses published", err)
            row = {"clients": n, "estimator_cpu_s": cpu, "sweeps": sweeps,
                   "estimator_cpu_ms_per_sweep": cpu / sweeps * 1e3 if cpu and sweeps else None,
                   "poses": int(m.group(1)) if m else None,
                   "received": [r["counts"] for r in results],
                   "view": [r["health"]["view"] if r["health"] else None for r in results]}
            out.append(row)
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
