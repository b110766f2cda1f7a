"""Localization on a saved map, on roadway-500m (issue 18).

    python3 benches/localize.py [--bin target/release/minenav] [--dir /tmp/localize]

1. `minenav sim roadway-500m`, replayed (mapping) into the saved map.
2. scenarios/variants/roadway-500m-second-drive.toml (reversed, from the east roadway, 2.0 m/s,
   its own noise) replayed twice on the same binary, one after the other: mapping on its own,
   and localizing on the saved map (`--localize`) — the time per sweep of both, APE of both.
3. scenarios/variants/roadway-500m-second-drive-relined.toml (20 m relined after the mapping
   drive): localizing — the lock lost there, the re-lock, APE through it.
Every replay takes its start position from a target (`position_source = "target"`), not from the
simulator's true start. Prints one JSON object; logs and outputs stay in --dir (reused: a
simulated log already there is not simulated again)."""

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def sh(args, **kw):
    r = subprocess.run([str(a) for a in args], capture_output=True, text=True, **kw)
    if r.returncode != 0:
        sys.exit(f"{' '.join(map(str, args))} failed:\n{r.stderr[-3000:]}")
    return r


def sim(binary, scenario, out):
    if not (out / "sensors.mcap").exists():
        sh([binary, "sim", scenario, "-o", out, "-q"])
    cfg = out / "config.toml"
    text = cfg.read_text()
    target = out / "config-target.toml"
    target.write_text(text.replace('position_source = "configured"', 'position_source = "target"'))
    return target


def replay(binary, log_dir, cfg, out, localize=None):
    args = [binary, "replay", log_dir / "sensors.mcap", "--config", cfg, "-o", out]
    if localize:
        args += ["--localize", localize]
    t0 = time.monotonic()
    sh(args)
    wall = time.monotonic() - t0
    ev = json.loads(sh([binary, "eval", log_dir / "truth.tum", out / "trajectory.tum", "--json"]).stdout)
    timing = json.loads((out / "timing.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    row = {
        "wall_s": round(wall, 1),
        "ape_rmse_m": ev["ape_rmse_m"],
        "ape_max_m": ev["ape_max_m"],
        "sweep_median_ms": timing["scan"]["median_ms"],
        "sweep_p99_ms": timing["scan"]["p99_ms"],
        "register_median_ms": timing["register"]["median_ms"],
        "anon_peak_mb": summary["memory"].get("peak_anon_rss_mb"),
        "start": summary["start_position"]["source"],
    }
    loc = summary["counters"].get("localize")
    if loc:
        sweeps = [json.loads(l) for l in (out / "degeneracy.jsonl").read_text().splitlines()]
        first_sweep = sweeps[0]["t"] if sweeps else None
        row["localize"] = loc
        row["first_lock_after_first_sweep_s"] = (
            loc["first_lock_s"] - first_sweep if loc.get("first_lock_s") and first_sweep else None)
        refused = [s["t"] for s in sweeps if s.get("refusal") == "map_mismatch"]
        if refused:
            row["mismatch_from_to_s"] = [refused[0] - first_sweep, refused[-1] - first_sweep]
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(ROOT / "target/release/minenav"))
    ap.add_argument("--dir", default="/tmp/minenav-localize")
    a = ap.parse_args()
    d = Path(a.dir)
    d.mkdir(parents=True, exist_ok=True)
    v = ROOT / "scenarios/variants"
    first = d / "roadway-500m"
    cfg = sim(a.bin, "roadway-500m", first)
    out = {"mapping_drive": replay(a.bin, first, cfg, first / "out")}
    saved = first / "out"
    second = d / "second-drive"
    cfg = sim(a.bin, v / "roadway-500m-second-drive.toml", second)
    out["second_drive_mapping"] = replay(a.bin, second, cfg, second / "mapping")
    out["second_drive_localizing"] = replay(a.bin, second, cfg, second / "localize", saved)
    relined = d / "second-drive-relined"
    cfg = sim(a.bin, v / "roadway-500m-second-drive-relined.toml", relined)
    out["relined_localizing"] = replay(a.bin, relined, cfg, relined / "localize", saved)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
