#!/usr/bin/env python3
"""minenav's `graph solve` and GTSAM's Levenberg-Marquardt side by side on the g2o benchmarks.

Usage (from the repository root, after `cargo build --release`):
    python3 benches/posegraph_vs_gtsam.py [--bin target/release/minenav] [--runs 3] [FILES...]
    python3 benches/posegraph_vs_gtsam.py --incremental [FILES...]

For each file and each run: GTSAM (PyPI `gtsam`) reads the file with readG2o, adds a tight prior
on the first pose (its examples' gauge), and runs LM with default parameters; minenav runs
`graph solve FILE --json` as a subprocess. Wall times cover the whole job, file reading included
(for minenav also the process start). The table gives the median over the runs; the last columns
are minenav's final error with the chordal initialisation.
"""
import argparse
import json
import pathlib
import statistics
import subprocess
import sys
import time

import gtsam
import numpy as np

DATA = pathlib.Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "posegraph"
FILES = ["tinyGrid3D.g2o", "smallGrid3D.g2o", "parking-garage.g2o", "sphere2500.g2o"]


def run_gtsam(path):
    t0 = time.perf_counter()
    graph, initial = gtsam.readG2o(str(path), True)
    first = min(initial.keys())
    prior = gtsam.noiseModel.Diagonal.Variances(np.array([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4]))
    graph.add(gtsam.PriorFactorPose3(first, initial.atPose3(first), prior))
    params = gtsam.LevenbergMarquardtParams()
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    initial_error = graph.error(initial)
    result = optimizer.optimize()
    seconds = time.perf_counter() - t0
    return {
        "initial_error": initial_error,
        "final_error": graph.error(result),
        "iterations": optimizer.iterations(),
        "seconds": seconds,
    }


def run_gtsam_isam2(path):
    """ISAM2 (default parameters) fed as `graph solve --incremental` feeds ours: the vertices in
    order, each with its edges to earlier vertices, its guess the previous vertex's estimate
    composed with the odometry edge (the file's pose when there is none), one update each."""
    graph, initial = gtsam.readG2o(str(path), True)
    keys = sorted(initial.keys())
    index = {k: i for i, k in enumerate(keys)}
    arriving = [[] for _ in keys]
    for i in range(graph.size()):
        f = graph.at(i)
        a, b = f.keys()
        arriving[max(index[a], index[b])].append(f)
    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    prior = gtsam.noiseModel.Diagonal.Variances(np.array([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4]))
    times = []
    t_all = time.perf_counter()
    estimate = {}
    for v, k in enumerate(keys):
        new, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        guess = initial.atPose3(k)
        for f in arriving[v]:
            a, b = f.keys()
            other = a if b == k else b
            if v > 0 and other == keys[v - 1]:
                z = f.measured()
                guess = estimate[other].compose(z) if b == k else estimate[other].compose(z.inverse())
                break
        values.insert(k, guess)
        if v == 0:
            new.add(gtsam.PriorFactorPose3(k, guess, prior))
        for f in arriving[v]:
            new.add(f)
        t0 = time.perf_counter()
        isam.update(new, values)
        estimate[k] = isam.calculateEstimatePose3(k)
        times.append((time.perf_counter() - t0) * 1e3)
        if v > 0:
            estimate[keys[v - 1]] = isam.calculateEstimatePose3(keys[v - 1])
    seconds = time.perf_counter() - t_all
    result = isam.calculateEstimate()
    times.sort()
    return {
        "final_error": graph.error(result),
        "median_update_ms": statistics.median(times),
        "p99_update_ms": times[round((len(times) - 1) * 0.99)],
        "seconds": seconds,
    }


def incremental_table(binary, files):
    head = ("file", "batch final (ours)", "ISAM2 final", "ISAM2 median / p99 ms", "ISAM2 s",
            "ours final", "ours median / p99 ms", "ours s")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for f in files:
        batch = run_minenav(binary, f, "odometry")
        g = run_gtsam_isam2(f)
        out = subprocess.run([binary, "graph", "solve", str(f), "--incremental", "--json"],
                             check=True, capture_output=True, text=True)
        m = json.loads(out.stdout)
        print(f"| {f.name} | {batch['final_error']:.6g} | {g['final_error']:.6g} "
              f"| {g['median_update_ms']:.3f} / {g['p99_update_ms']:.2f} | {g['seconds']:.2f} "
              f"| {m['final_error']:.6g} | {m['median_update_ms']:.3f} / {m['p99_update_ms']:.2f} "
              f"| {m['seconds']:.2f} |")
        sys.stdout.flush()


def run_minenav(binary, path, init):
    t0 = time.perf_counter()
    out = subprocess.run(
        [binary, "graph", "solve", str(path), "--json", "--init", init],
        check=True, capture_output=True, text=True,
    )
    wall = time.perf_counter() - t0
    r = json.loads(out.stdout)
    r["wall"] = wall
    return r


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default="target/release/minenav")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--incremental", action="store_true",
                    help="`graph solve --incremental` against ISAM2 fed the same way")
    ap.add_argument("files", nargs="*")
    a = ap.parse_args()
    files = [pathlib.Path(f) for f in a.files] or [DATA / f for f in FILES]
    if a.incremental:
        incremental_table(a.bin, files)
        return
    head = ("file", "init err", "GTSAM final", "it", "GTSAM s", "ours final", "it", "ours s (wall)",
            "Δfinal %", "chordal final", "it")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for f in files:
        g = [run_gtsam(f) for _ in range(a.runs)]
        m = [run_minenav(a.bin, f, "odometry") for _ in range(a.runs)]
        c = run_minenav(a.bin, f, "chordal")
        gs = statistics.median(x["seconds"] for x in g)
        ms = statistics.median(x["wall"] for x in m)
        g0, m0 = g[0], m[0]
        rel = 100.0 * (m0["final_error"] - g0["final_error"]) / g0["final_error"]
        print(f"| {f.name} | {m0['initial_error']:.6g} | {g0['final_error']:.6g} | {g0['iterations']} | {gs:.3f} "
              f"| {m0['final_error']:.6g} | {m0['iterations']} | {ms:.3f} | {rel:+.4f} "
              f"| {c['final_error']:.6g} | {c['iterations']} |")


if __name__ == "__main__":
    main()
