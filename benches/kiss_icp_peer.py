#!/usr/bin/env python3
"""KISS-ICP on the LiDAR sweeps of a `minenav sim` log: the speed (and accuracy) peer of issue 12.

The frontend's speed target is measured against KISS-ICP (PyPI `kiss-icp`, C++ core) on the same
scans. This script reads DIR/sensors.mcap and DIR/config.toml of a simulator run, merges the
scans of each sweep (one per `[[lidar]]` of the config, same sweep time within half a period)
into one cloud in the body frame I (p_I = R_I_L p_L + t_I_L, from extrinsic_R / extrinsic_T),
with every point's time, and runs KISS-ICP's odometry (`kiss_icp.kiss_icp.KissICP`, deskew on,
default voxel size for the range: max_range / 100) over the first N merged sweeps after the
static start. Only `KissICP.register_frame` is timed (deskew, voxelisation, ICP, map update):
not the MCAP decoding.

KISS-ICP sets its thread count (`max_num_threads`; 0 = all cores) once per process (a static
TBB global_control), so each thread setting runs in a child process of its own that reads the
merged sweeps from the dump directory.

Setup (a benchmark peer, not a test dependency: not in tests/python/requirements.txt):

    python3 -m pip install kiss-icp==1.3.0 mcap-ros2-support==0.6.0

Run (a log with LiDARs: `target/release/minenav sim roadway-500m -o /work/runs/r500 -q`):

    python3 benches/kiss_icp_peer.py /work/runs/r500 --frames 200 --dump /work/runs/r500/sweeps \
        --tum /work/runs/r500/kiss.tum --truth

It prints one JSON object: for each thread setting the per-frame wall time median / p99 (ms),
frames per second, the CPU time per frame, points in per frame, the 1-minute load average
before and after (wall times on a shared machine are only as good as that), and where the
trajectory went. `--tum` writes KISS-ICP's poses
of I (single-thread run; the others get `.threads-N` before the suffix), one per merged sweep
at the sweep's last point; with `--truth` they are put in G by the true pose at the first sweep
(DIR/truth.tum), so `minenav eval DIR/truth.tum OUT.tum` compares without alignment.

The dump (`--dump DIR`, reusable by a Rust criterion bench; format "minenav-merged-sweeps-1"):
  index.json   {"format", "frame": "I", "source", "lidars": [names], "count": sweeps,
                "points": total, "sweeps": [{"t0_ns", "t1_ns", "offset", "count"}, ...]}
               t0_ns / t1_ns: first / last point time of the merged sweep (ns since the Unix
               epoch); offset / count: the sweep's range of rows in the files below.
  xyz.f32      little-endian float32, 3 per point: x y z in I, m.
  t.f32        little-endian float32, 1 per point: time after the sweep's t0_ns, s.
  lidar.u8     1 byte per point: index into "lidars".
Sweeps are in time order; within a sweep, the first LiDAR's points, then the next's.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np

FORMAT = "minenav-merged-sweeps-1"

# sensor_msgs/PointField datatypes -> numpy scalar types (little-endian).
POINTFIELD_DTYPES = {
    1: "i1",
    2: "u1",
    3: "<i2",
    4: "<u2",
    5: "<i4",
    6: "<u4",
    7: "<f4",
    8: "<f8",
}


def fail(message: str) -> None:
    print(f"kiss_icp_peer: {message}", file=sys.stderr)
    sys.exit(2)


def load_lidars(config_path: Path) -> tuple[list[dict], float]:
    """The [[lidar]] tables (name, rate_hz, T_I_L as R 3x3 and t 3) and alignment.static_duration_s."""
    try:
        config = tomllib.loads(config_path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        fail(f"{config_path}: {e}")
    lidars = []
    for k, table in enumerate(config.get("lidar", [])):
        try:
            r = np.array(table["extrinsic_R"], dtype=np.float64).reshape(3, 3)
            t = np.array(table["extrinsic_T"], dtype=np.float64).reshape(3)
            lidars.append({"name": table["name"], "rate_hz": float(table["rate_hz"]), "R": r, "t": t})
        except (KeyError, ValueError) as e:
            fail(f"{config_path}: lidar[{k}]: {e!r} (needs name, rate_hz, extrinsic_T, extrinsic_R)")
    if not lidars:
        fail(f"{config_path}: no [[lidar]] tables (was the log simulated with --no-lidar?)")
    static_s = float(config.get("alignment", {}).get("static_duration_s", 0.0))
    return lidars, static_s


def cloud_points(msg, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """xyz (n, 3) float64 in the LiDAR frame and per-point time (n,) in ns after the stamp,
    from the fields the PointCloud2 declares; NaN / non-finite points dropped."""
    fields = {f.name: f for f in msg.fields}
    for need in ("x", "y", "z", "t"):
        if need not in fields:
            fail(f"{topic}: PointCloud2 has no field {need!r} (fields: {sorted(fields)})")
    if msg.is_bigendian:
        fail(f"{topic}: big-endian PointCloud2 is not supported")
    dtype = np.dtype(
        {
            "names": ["x", "y", "z", "t"],
            "formats": [POINTFIELD_DTYPES[fields[n].datatype] for n in ("x", "y", "z", "t")],
            "offsets": [fields[n].offset for n in ("x", "y", "z", "t")],
            "itemsize": msg.point_step,
        }
    )
    n = msg.width * msg.height
    raw = np.frombuffer(msg.data, dtype=dtype, count=n)
    xyz = np.stack([raw["x"], raw["y"], raw["z"]], axis=1).astype(np.float64)
    keep = np.isfinite(xyz).all(axis=1)
    return xyz[keep], raw["t"][keep].astype(np.int64)


def merged_sweeps(run_dir: Path, lidars: list[dict], start_ns: int, frames: int):
    """Yields (t0_ns, t1_ns, xyz_I float32 (n, 3), t_s float32 (n,), lidar u8 (n,)) for the first
    `frames` complete sweeps whose scans start at or after start_ns."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    topics = {f"/lidar/{l['name']}/points": k for k, l in enumerate(lidars)}
    half_period = int(0.5e9 / max(l["rate_hz"] for l in lidars))
    pending: dict[int, dict[int, tuple]] = {}  # sweep stamp -> lidar index -> scan
    produced = 0
    skipped_incomplete = 0
    with open(run_dir / "sensors.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages(
            topics=list(topics), starting_at=start_ns, log_time_order=True
        ):
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if stamp < start_ns:
                continue
            k = topics[channel.topic]
            key = next((s for s in pending if abs(s - stamp) <= half_period), stamp)
            pending.setdefault(key, {})[k] = (stamp, *cloud_points(msg, channel.topic))
            # A sweep is complete with one scan per LiDAR; older incomplete ones never will be
            # (scans arrive in log-time order): count and drop them.
            for s in sorted(pending):
                if len(pending[s]) == len(lidars):
                    scans = pending.pop(s)
                    yield merge(scans, lidars)
                    produced += 1
                    if produced == frames:
                        return
                elif s < key - 2 * half_period:
                    pending.pop(s)
                    skipped_incomplete += 1
    if produced < frames:
        print(
            f"kiss_icp_peer: only {produced} complete sweeps after the static start "
            f"({skipped_incomplete} incomplete skipped)",
            file=sys.stderr,
        )


def merge(scans: dict[int, tuple], lidars: list[dict]):
    parts_xyz, parts_t, parts_id = [], [], []
    for k in sorted(scans):
        stamp, xyz_l, t_rel = scans[k]
        l = lidars[k]
        parts_xyz.append(xyz_l @ l["R"].T + l["t"])
        parts_t.append(stamp + t_rel)
        parts_id.append(np.full(len(t_rel), k, dtype=np.uint8))
    xyz = np.concatenate(parts_xyz)
    t_abs = np.concatenate(parts_t)
    t0, t1 = int(t_abs.min()), int(t_abs.max())
    return t0, t1, xyz.astype(np.float32), ((t_abs - t0) * 1e-9).astype(np.float32), np.concatenate(parts_id)


def write_dump(run_dir: Path, dump: Path, lidars, start_ns: int, frames: int) -> int:
    dump.mkdir(parents=True, exist_ok=True)
    sweeps = []
    offset = 0
    with open(dump / "xyz.f32", "wb") as fx, open(dump / "t.f32", "wb") as ft, open(
        dump / "lidar.u8", "wb"
    ) as fl:
        for t0, t1, xyz, t_s, ids in merged_sweeps(run_dir, lidars, start_ns, frames):
            fx.write(np.ascontiguousarray(xyz, dtype="<f4").tobytes())
            ft.write(np.ascontiguousarray(t_s, dtype="<f4").tobytes())
            fl.write(ids.tobytes())
            sweeps.append({"t0_ns": t0, "t1_ns": t1, "offset": offset, "count": len(t_s)})
            offset += len(t_s)
    index = {
        "format": FORMAT,
        "frame": "I",
        "source": str(run_dir / "sensors.mcap"),
        "lidars": [l["name"] for l in lidars],
        "count": len(sweeps),
        "points": offset,
        "sweeps": sweeps,
    }
    (dump / "index.json").write_text(json.dumps(index, indent=1) + "\n")
    return len(sweeps)


def read_dump(dump: Path):
    index = json.loads((dump / "index.json").read_text())
    if index.get("format") != FORMAT:
        fail(f"{dump}/index.json: format {index.get('format')!r}, expected {FORMAT!r}")
    n = index["points"]
    xyz = np.fromfile(dump / "xyz.f32", dtype="<f4")
    t_s = np.fromfile(dump / "t.f32", dtype="<f4")
    if xyz.size != 3 * n or t_s.size != n:
        fail(f"{dump}: xyz.f32 / t.f32 hold {xyz.size // 3} / {t_s.size} points, index.json says {n}")
    return index, xyz.reshape(n, 3), t_s


def run_kiss(dump: Path, threads: int, voxel_size: float | None, max_range: float, frames: int):
    """Child process: KISS-ICP over the dumped sweeps with max_num_threads = threads."""
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP
    import time

    index, xyz, t_s = read_dump(dump)
    config = KISSConfig()
    config.data.deskew = True
    config.data.max_range = max_range
    config.mapping.voxel_size = voxel_size if voxel_size else max_range / 100.0
    config.registration.max_num_threads = threads
    odometry = KissICP(config)
    times_ms, cpu_ms, points_in, poses = [], [], [], []
    for sweep in index["sweeps"][:frames]:
        a, n = sweep["offset"], sweep["count"]
        frame = xyz[a : a + n].astype(np.float64)
        stamps = t_s[a : a + n].astype(np.float64)
        span = float(stamps.max()) if n else 0.0
        stamps = stamps / span if span > 0 else stamps  # 0..1 over the sweep
        start, start_cpu = time.perf_counter(), time.process_time()
        odometry.register_frame(frame, stamps)
        times_ms.append((time.perf_counter() - start) * 1e3)
        cpu_ms.append((time.process_time() - start_cpu) * 1e3)
        points_in.append(n)
        poses.append((sweep["t1_ns"], odometry.last_pose.copy()))
    return config, times_ms, cpu_ms, points_in, poses


def percentile(values: list[float], q: float) -> float:
    """Nearest-rank percentile (q in 0..100)."""
    s = sorted(values)
    return s[max(0, math.ceil(q / 100.0 * len(s)) - 1)]


def truth_pose_at(truth_tum: Path, t_ns: int) -> np.ndarray:
    """T_G_I at t_ns, interpolated in DIR/truth.tum (linear position, slerp attitude)."""
    from scipy.spatial.transform import Rotation, Slerp

    data = np.loadtxt(truth_tum)
    t = data[:, 0]
    ts = t_ns * 1e-9
    if not (t[0] <= ts <= t[-1]):
        fail(f"{truth_tum}: {ts:.3f} s is outside the truth ({t[0]:.3f} .. {t[-1]:.3f} s)")
    pose = np.eye(4)
    pose[:3, 3] = [np.interp(ts, t, data[:, k]) for k in (1, 2, 3)]
    j = int(np.clip(np.searchsorted(t, ts), 1, len(t) - 1))
    slerp = Slerp(t[j - 1 : j + 1], Rotation.from_quat(data[j - 1 : j + 1, 4:8]))
    pose[:3, :3] = slerp([ts]).as_matrix()[0]
    return pose


def write_tum(path: Path, poses, origin: np.ndarray) -> None:
    from scipy.spatial.transform import Rotation

    with open(path, "w") as f:
        for t_ns, pose in poses:
            p = origin @ pose
            q = Rotation.from_matrix(p[:3, :3]).as_quat()  # x y z w
            f.write(
                f"{t_ns // 1_000_000_000}.{t_ns % 1_000_000_000:09d} "
                f"{p[0, 3]:.9f} {p[1, 3]:.9f} {p[2, 3]:.9f} "
                f"{q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n"
            )


def child_main(args) -> None:
    load_before = os.getloadavg()[0]
    config, times_ms, cpu_ms, points_in, poses = run_kiss(
        args.child_dump, args.child_threads, args.voxel_size, args.max_range, args.frames
    )
    if not times_ms:
        fail(f"{args.child_dump}: no sweeps to register")
    result = {
        "max_num_threads": args.child_threads,
        "cores": os.cpu_count(),
        "frames": len(times_ms),
        "median_ms": statistics.median(times_ms),
        "p99_ms": percentile(times_ms, 99.0),
        "mean_ms": statistics.fmean(times_ms),
        "frames_per_s": len(times_ms) / (sum(times_ms) * 1e-3),
        # CPU time of the process (all its threads) per frame: with max_num_threads = 1 and a
        # busy machine, closer to the uncontended single-thread time than the wall time above.
        "cpu_median_ms": statistics.median(cpu_ms),
        "cpu_p99_ms": percentile(cpu_ms, 99.0),
        "load_average_1min": [load_before, os.getloadavg()[0]],
        "points_in_median": int(statistics.median(points_in)),
        "voxel_size_m": config.mapping.voxel_size,
        "max_range_m": config.data.max_range,
        "deskew": config.data.deskew,
    }
    if args.child_tum:
        write_tum(args.child_tum, poses, np.load(args.child_origin) if args.child_origin else np.eye(4))
        result["tum"] = str(args.child_tum)
    json.dump(result, sys.stdout)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path, nargs="?", help="a `minenav sim` output directory")
    p.add_argument("--frames", type=int, default=200, help="merged sweeps to register (200)")
    p.add_argument("--skip-s", type=float, default=None,
                   help="seconds after the log's first message to start at (default: config alignment.static_duration_s)")
    p.add_argument("--threads", default="1,0",
                   help="max_num_threads settings, comma-separated; 0 = all cores (1,0); empty: only write the dump")
    p.add_argument("--dump", type=Path, default=None,
                   help="write the merged sweeps here (default: a temporary directory); reused if it holds enough sweeps")
    p.add_argument("--from-dump", type=Path, default=None, help="use an existing dump instead of a log")
    p.add_argument("--tum", type=Path, default=None, help="write KISS-ICP's trajectory of I here (TUM)")
    p.add_argument("--truth", action="store_true",
                   help="start the TUM trajectory at the true pose (RUN_DIR/truth.tum) of the first sweep, in G")
    p.add_argument("--voxel-size", type=float, default=None, help="KISS-ICP voxel size, m (default max_range / 100)")
    p.add_argument("--max-range", type=float, default=100.0, help="KISS-ICP max_range, m (100: the simulator's)")
    p.add_argument("--child-dump", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--child-threads", type=int, help=argparse.SUPPRESS)
    p.add_argument("--child-tum", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--child-origin", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.frames <= 0:
        fail("--frames must be positive")
    if args.child_dump:
        return child_main(args)

    try:
        threads = [int(x) for x in args.threads.split(",") if x.strip()]
    except ValueError:
        fail(f"--threads {args.threads!r}: a comma-separated list of integers")
    if any(t < 0 for t in threads):
        fail("--threads: 0 (all cores) or a positive count")

    tmp = None
    if args.from_dump:
        dump = args.from_dump
        source = str(dump)
    else:
        if args.run_dir is None:
            fail("give a run directory or --from-dump")
        lidars, static_s = load_lidars(args.run_dir / "config.toml")
        from mcap.reader import make_reader

        with open(args.run_dir / "sensors.mcap", "rb") as f:
            stats = make_reader(f).get_summary().statistics
        skip_s = static_s if args.skip_s is None else args.skip_s
        start_ns = stats.message_start_time + int(round(skip_s * 1e9))
        if args.dump:
            dump = args.dump
        else:
            tmp = tempfile.TemporaryDirectory(prefix="kiss-icp-peer-")
            dump = Path(tmp.name)
        reuse = False
        if (dump / "index.json").exists():
            index = json.loads((dump / "index.json").read_text())
            first = index["sweeps"][0]["t0_ns"] if index.get("sweeps") else None
            reuse = (index.get("format") == FORMAT and index.get("count", 0) >= args.frames
                     and first is not None and abs(first - start_ns) < 1e9
                     and index.get("source") == str(args.run_dir / "sensors.mcap"))
        if not reuse:
            count = write_dump(args.run_dir, dump, lidars, start_ns, args.frames)
            if count == 0:
                fail(f"{args.run_dir}/sensors.mcap: no complete sweeps after {skip_s} s")
        source = str(args.run_dir)

    index = json.loads((dump / "index.json").read_text())
    first_t1 = index["sweeps"][0]["t1_ns"]
    origin_file = None
    if args.tum and args.truth:
        if args.run_dir is None:
            fail("--truth needs the run directory (its truth.tum)")
        origin_file = dump / "origin.npy"
        np.save(origin_file, truth_pose_at(args.run_dir / "truth.tum", first_t1))

    runs = []
    for k, n in enumerate(threads):
        cmd = [sys.executable, __file__, "--child-dump", str(dump), "--child-threads", str(n),
               "--frames", str(args.frames), "--max-range", str(args.max_range)]
        if args.voxel_size:
            cmd += ["--voxel-size", str(args.voxel_size)]
        if args.tum:
            tum = args.tum if k == 0 else args.tum.with_name(f"{args.tum.stem}.threads-{n}{args.tum.suffix}")
            cmd += ["--child-tum", str(tum)]
            if origin_file:
                cmd += ["--child-origin", str(origin_file)]
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode != 0:
            fail(f"KISS-ICP run with max_num_threads = {n} failed:\n{out.stderr.strip()}")
        runs.append(json.loads(out.stdout))

    print(json.dumps({
        "peer": "kiss-icp",
        "kiss_icp_version": kiss_version(),
        "source": source,
        "dump": None if tmp else str(dump),
        "sweeps": min(args.frames, index["count"]),
        "first_sweep_t0_ns": index["sweeps"][0]["t0_ns"],
        "points_in_median": runs[0]["points_in_median"] if runs else None,
        "runs": runs,
    }, indent=1))
    if tmp:
        tmp.cleanup()


def kiss_version() -> str | None:
    """KISS-ICP's version; None when it is not installed (a dump alone does not need it)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("kiss-icp")
    except PackageNotFoundError:
        return None


if __name__ == "__main__":
    main()
