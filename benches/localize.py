"""Localization on a saved map, on roadway-500m (issue 18).

    python3 benches/localize.py [--bin target/release/minenav] [--dir /tmp/localize]

1. `minenav sim roadway-500m`, replayed (mapping) into the saved map.
2. scenarios/variants/roadway-500m-second-drive.toml (reversed, from the east roadway, 2.0 m/s,
   its own noise) replayed twice on the same binary, one after the other: mapping on its own,
   and localizing on the saved map (`--localize`) — the time per sweep of both, APE of both.
3. scenarios/variants/roadway-500m-second-drive-relined.toml (20 m relined after the mapping
   drive): localizing — the lock lost there, the re-lock, APE through it.
4. The second drive with its start typed 3 m wrong along the roadway (`position_source =
   "configured"`, claimed to 1 cm): localizing with targets (they relocalize it) and without
   (`--disable targets`) — the relocalization, and the APE from 2 s after the first sweep on.
Every other replay takes its start position from a target (`position_source = "target"`), not from the
simulator's true start. Prints one JSON object; logs and outputs stay in --dir (reused: a
simulated log already there is not simulated again)."""

import argparse
import bisect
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


def read_tum(path):
    rows = [l.split() for l in path.read_text().splitlines() if l and not l.startswith("#")]
    return [(float(r[0]), tuple(map(float, r[1:4]))) for r in rows]


def ape_max_after(truth_path, est_path, t_from):
    """Largest position error of the estimate against the truth (nearest stamp within 5 ms)
    from `t_from` (s) on."""
    truth = read_tum(truth_path)
    stamps = [t for t, _ in truth]
    worst = 0.0
    for t, p in read_tum(est_path):
        if t < t_from:
            continue
        i = bisect.bisect_left(stamps, t)
        near = min((j for j in (i - 1, i) if 0 <= j < len(stamps)), key=lambda j: abs(stamps[j] - t))
        if abs(stamps[near] - t) > 0.005:
            continue
        q = truth[near][1]
        worst = max(worst, sum((a - b) ** 2 for a, b in zip(p, q)) ** 0.5)
    return worst


def replay(binary, log_dir, cfg, out, localize=None, disable=None):
    args = [binary, "replay", log_dir / "sensors.mcap", "--config", cfg, "-o", out]
    if localize:
        args += ["--localize", localize]
    if disable:
        args += ["--disable", disable]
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
        row["localize_targets"] = summary["counters"].get("localize_targets")
        if first_sweep:
            row["ape_max_from_2s_after_first_sweep_m"] = ape_max_after(
                log_dir / "truth.tum", out / "trajectory.tum", first_sweep + 2.0)
        row["first_lock_after_first_sweep_s"] = (
            loc["first_lock_s"] - first_sweep if loc.get("first_lock_s") and first_sweep else None)
        refused = [s["t"] for s in sweeps if s.get("refusal") == "map_mismatch"]
        if refused:
            row["mismatch_from_to_s"] = [refused[0] - first_sweep, refused[-1] - first_sweep]
    return row


def wrong_start(log_dir, metres=3.0):
    """The config with the start position moved `metres` along -y (the second drive's first
    leg), claimed to 1 cm."""
    import re
    import tomllib
    text = (log_dir / "config.toml").read_text()
    a = tomllib.loads(text)["alignment"]
    p = a["position_m"]
    head, sep, rest = text.partition("[alignment]")
    rest = re.sub(r"position_m = \[[^\]]*\]",
                  f"position_m = [{p[0]!r}, {p[1] - metres!r}, {p[2]!r}]", rest, count=1)
    rest = re.sub(r"position_sigma_m = [^\n]*", "position_sigma_m = 0.01", rest, count=1)
    out = log_dir / "config-wrong-start.toml"
    out.write_text(head + sep + rest)
    assert tomllib.loads(out.read_text())["alignment"]["position_m"][1] == p[1] - metres
    return out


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
    wrong = wrong_start(second)
    out["wrong_start_localizing"] = replay(a.bin, second, wrong, second / "wrong", saved)
    out["wrong_start_no_targets"] = replay(
        a.bin, second, wrong, second / "wrong-no-targets", saved, disable="targets")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
