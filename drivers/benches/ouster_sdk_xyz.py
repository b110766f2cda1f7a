"""The vendor SDK's side of the Ouster checks (pip install ouster-sdk; tested with 1.0.1).

  python3 drivers/benches/ouster_sdk_xyz.py facts > drivers/tests/data/ouster_sdk_facts.json
      Per frame of each capture in ../shared/data/ouster: frame id, completeness, valid pixels,
      range sum, and range + XYZ (sensor frame, m) of a fixed sample of pixels, as
      ouster.sdk.core.XYZLut computes them. drivers/tests/ouster_sdk_facts.rs checks our decoder
      against this file.
  python3 drivers/benches/ouster_sdk_xyz.py time
      Seconds per frame of the SDK's XYZLut (and of its packet → LidarScan batching) on the
      OS-1-128 1024x10 low-bandwidth frames, to compare with `cargo bench --bench ouster_decode`.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
from ouster.sdk import open_source
from ouster.sdk.core import ChanField, XYZLut

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "ouster"
CAPTURES = [
    ("OS-2-128-U1_v2.3.0_1024x10.pcap", "OS-2-128-U1_v2.3.0_1024x10.json"),
    ("OS-1-32-G_v2.1.1_1024x10.pcap", "OS-1-32-G_v2.1.1_1024x10.json"),
    ("OS-1-128_v2.3.0_1024x10_lb_n3.pcap", "OS-1-128_v2.3.0_1024x10.json"),
    ("crc_test.pcap", "crc_test.json"),
]


def scans_of(pcap, meta):
    src = open_source(str(DATA / pcap), meta=[str(DATA / meta)], index=False)
    info = src.sensor_info[0]
    for frames in src:
        for scan in frames.valid_frames():
            yield info, scan


def sample_pixels(h, w, n=64):
    """A fixed spread of (row, staggered column): every row and column class is hit."""
    rng = np.random.default_rng(20240501)
    rows = rng.integers(0, h, n)
    cols = rng.integers(0, w, n)
    return [(0, 0), (h - 1, w - 1)] + list(zip(rows.tolist(), cols.tolist()))


def facts():
    out = []
    for pcap, meta in CAPTURES:
        for info, scan in scans_of(pcap, meta):
            lut = XYZLut(info, use_extrinsics=False)
            rng = scan.field(ChanField.RANGE)
            xyz = lut(scan)
            h, w = rng.shape
            pixels = []
            for r, c in sample_pixels(h, w):
                # [row, staggered column, range mm, x, y, z m]
                pixels.append([r, c, int(rng[r, c])] + [float(v) for v in xyz[r, c]])
            out.append({
                "pcap": pcap, "metadata": meta, "frame_id": int(scan.frame_id),
                "complete": bool(scan.complete()), "valid_pixels": int((rng > 0).sum()),
                "range_sum_mm": int(rng.astype(np.uint64).sum()),
                "first_column_timestamp_ns": int(scan.timestamp[scan.timestamp > 0].min()),
                "pixels": pixels,
            })
    doc = {
        "sdk": "ouster-sdk " + __import__("ouster.sdk").sdk.__version__,
        "origin": "drivers/benches/ouster_sdk_xyz.py facts, on ../shared/data/ouster (ouster-sdk "
                  "test captures, BSD-3-Clause, see LICENSE.ouster-sdk there)",
        "pixel_columns": ["row", "col", "range_mm", "x_m", "y_m", "z_m"],
        "frames": out,
    }
    json.dump(doc, sys.stdout, indent=None, separators=(",", ":"))
    print()


def timing():
    pcap, meta = CAPTURES[2]
    scans = [s for _, s in scans_of(pcap, meta)]
    info = next(scans_of(pcap, meta))[0]
    lut = XYZLut(info, use_extrinsics=False)
    n = 300
    for s in scans:
        lut(s)  # warm up
    ranges = [s.field(ChanField.RANGE) for s in scans]
    # Wall time and this process's CPU time (the per-core figure on a loaded machine; run with
    # OMP_NUM_THREADS=1 so the SDK uses one thread).
    for name, inputs in [("XYZLut(scan)", scans), ("XYZLut(range image)", ranges)]:
        t, c = time.perf_counter(), time.process_time()
        for i in range(n):
            lut(inputs[i % len(inputs)])
        wall, cpu = (time.perf_counter() - t) / n, (time.process_time() - c) / n
        print(f"ouster-sdk {name:20s} OS-1-128 1024x128: wall {wall * 1e3:.3f} ms/frame "
              f"({1 / wall:.0f}/s), CPU {cpu * 1e3:.3f} ms/frame ({1 / cpu:.0f}/s)")
    t = time.perf_counter()
    k = 0
    while k < 30:
        for _ in scans_of(pcap, meta):
            k += 1
    per = (time.perf_counter() - t) / k
    print(f"ouster-sdk pcap -> LidarScan (open_source):   {per * 1e3:.3f} ms/frame = "
          f"{1 / per:.0f} frames/s (includes file reading)")


if __name__ == "__main__":
    {"facts": facts, "time": timing}[sys.argv[1] if len(sys.argv) > 1 else "time"]()
