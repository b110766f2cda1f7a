#!/usr/bin/env python3
"""minenav's incremental solver and GTSAM's ISAM2 on the same run: a helix chain (laps of 300
nodes, a loop from node k to k - 300, a unary position factor every 50 nodes), the same factors in
the same order of arrival, an update after every node and the newest pose read after it.

Usage (from the repository root):
    python3 benches/isam2_vs_gtsam.py [--bin BENCH] [--nodes 3000 10000 30000] [--wrong-loops 0.1 0.3]
        [--marginal] [--budget-ms MS]

BENCH is the built `pose_graph_incremental` bench binary (default: `cargo bench --bench
pose_graph_incremental --no-run` builds it and the script finds it). For each size the bench runs
once, writing its events (node guesses, factors, updates, the truth and its final estimate); this
script replays them in GTSAM's ISAM2 (PyPI `gtsam`, default ISAM2Params; node 0 held by a prior
of 1e-6 m / rad, our graph fixes it), times `update` + `calculateEstimatePose3(newest)`, and
evaluates both final estimates with the same GTSAM factor graph (0.5 Σ rᵀΩr, the prior left out)
beside the batch optimum of that graph (`batch_optimum_error`: GTSAM's LM run to convergence).
`--wrong-loops F` runs the robust comparison: F of the loops replaced by wrong ones; ours under
Geman-McClure with GNC, GTSAM without a robust kernel and with a Cauchy kernel of the same scale.
"""
import argparse
import json
import pathlib
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import gtsam
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
CAUCHY_K = 22.46 ** 0.5  # the scale of our Geman-McClure loops (χ²₆ at 99.9 %)


def find_bench():
    out = subprocess.run(
        ["cargo", "bench", "--bench", "pose_graph_incremental", "--no-run", "--message-format=json"],
        cwd=ROOT, check=True, capture_output=True, text=True,
    )
    for line in out.stdout.splitlines():
        m = json.loads(line)
        if m.get("reason") == "compiler-artifact" and m.get("target", {}).get("name") == "pose_graph_incremental":
            if m.get("executable"):
                return m["executable"]
    sys.exit("could not find the pose_graph_incremental bench binary")


def pose3(v):
    x, y, z, qx, qy, qz, qw = map(float, v)
    return gtsam.Pose3(gtsam.Rot3.Quaternion(qw, qx, qy, qz), gtsam.Point3(x, y, z))


def between_noise(st, sr):
    # GTSAM's Pose3 tangent is rotation first.
    return gtsam.noiseModel.Diagonal.Sigmas(np.array([sr, sr, sr, st, st, st]))


def parse(path):
    steps, truth, ours, fix = [], {}, {}, []
    cur = []
    for line in open(path):
        f = line.split()
        if not f:
            continue
        if f[0] == "UPDATE":
            steps.append(cur)
            cur = []
        elif f[0] == "TRUTH":
            truth[int(f[1])] = pose3(f[2:9])
        elif f[0] == "ESTIMATE":
            ours[int(f[1])] = pose3(f[2:9])
        else:
            cur.append(f)
    # NODE 0 and FIX 0 have no UPDATE of their own: they arrive with node 1.
    return steps, truth, ours


def factor_of(f, loop_kernel):
    if f[0] in ("BETWEEN", "LOOP"):
        i, j = int(f[1]), int(f[2])
        noise = between_noise(float(f[10]), float(f[11]))
        if f[0] == "LOOP" and loop_kernel == "cauchy":
            noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(CAUCHY_K), noise)
        return gtsam.BetweenFactorPose3(i, j, pose3(f[3:10]), noise)
    if f[0] == "POSITION":
        k = int(f[1])
        p = gtsam.Point3(float(f[2]), float(f[3]), float(f[4]))
        return gtsam.GPSFactor(k, p, gtsam.noiseModel.Isotropic.Sigma(3, float(f[5])))
    return None


def replay(steps, loop_kernel):
    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    plain, events = [], []
    evaluation = gtsam.NonlinearFactorGraph()  # without the gauge prior, plain loops
    first = True
    for step in steps:
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        newest, special = None, False
        for f in step:
            if f[0] == "NODE":
                newest = int(f[1])
                values.insert(newest, pose3(f[2:9]))
            elif f[0] == "FIX":
                k = int(f[1])
                graph.add(gtsam.PriorFactorPose3(k, values.atPose3(k), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
            else:
                graph.add(factor_of(f, loop_kernel))
                evaluation.add(factor_of(f, "none"))
                special |= f[0] in ("LOOP", "POSITION")
        t0 = time.perf_counter()
        isam.update(graph, values)
        isam.calculateEstimatePose3(newest)
        dt = (time.perf_counter() - t0) * 1e3
        if not first:
            (events if special else plain).append(dt)
        first = False
    return isam.calculateEstimate(), plain, events, evaluation


def batch_optimum(evaluation, first, start):
    """The error both incremental solvers approach: GTSAM's batch LM run to convergence from
    ISAM2's final estimate, node 0 held as in the replay."""
    g = gtsam.NonlinearFactorGraph(evaluation)
    g.add(gtsam.PriorFactorPose3(0, first, gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    p = gtsam.LevenbergMarquardtParams()
    p.setRelativeErrorTol(1e-10)
    p.setAbsoluteErrorTol(1e-10)
    p.setMaxIterations(100)
    return evaluation.error(gtsam.LevenbergMarquardtOptimizer(g, start, p).optimize())


def stats(v):
    v = sorted(v)
    pct = lambda p: v[round((len(v) - 1) * p)]
    return {"n": len(v), "median_ms": statistics.median(v), "p99_ms": pct(0.99), "max_ms": v[-1]}


def ape(est, truth, get):
    d = [np.linalg.norm(get(est, k).translation() - t.translation()) for k, t in truth.items()]
    return float(np.sqrt(np.mean(np.square(d))))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin")
    ap.add_argument("--nodes", type=int, nargs="*", default=[3000, 10000, 30000])
    ap.add_argument("--wrong-loops", type=float, nargs="*", default=[])
    ap.add_argument("--marginal", action="store_true", help="ours with the newest marginal on")
    ap.add_argument("--budget-ms", type=float, help="our time budget per update")
    a = ap.parse_args()
    binary = a.bin or find_bench()
    runs = [(n, 0.0) for n in a.nodes] if not a.wrong_loops else [(n, w) for n in a.nodes for w in a.wrong_loops]
    for n, wrong in runs:
        with tempfile.TemporaryDirectory() as tmp:
            ev = pathlib.Path(tmp) / "events.txt"
            cmd = [binary, "--nodes", str(n), "--events", str(ev)]
            if wrong:
                cmd += ["--wrong-loops", str(wrong)]
            if a.marginal:
                cmd += ["--marginal"]
            if a.budget_ms:
                cmd += ["--budget-ms", str(a.budget_ms)]
            ours = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
            steps, truth, our_est = parse(ev)
        kernels = ["none", "cauchy"] if wrong else ["none"]
        result = {"nodes": n, "wrong_loops": wrong, "ours": ours}
        for kernel in kernels:
            est, plain, events, evaluation = replay(steps, kernel)
            ours_values = gtsam.Values()
            for k, p in our_est.items():
                ours_values.insert(k, p)
            result[f"gtsam_{kernel}"] = {
                "no_loop_or_unary": stats(plain),
                "loop_or_unary": stats(events),
                "final_error": evaluation.error(est),
                "ape_m": ape(est, truth, lambda e, k: e.atPose3(k)),
            }
            result["ours_final_error_gtsam_eval"] = evaluation.error(ours_values)
        if not wrong:
            result["batch_optimum_error"] = batch_optimum(evaluation, truth[0], est)
        result["python_peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(json.dumps(result))
        sys.stdout.flush()


if __name__ == "__main__":
    main()
