"""`minenav eval --json` must give evo's numbers on the same TUM files.

Random but realistic trajectories: a vehicle driving straights and right-angle turns at ~3 m/s,
truth at 100 Hz; estimates with position drift, a heading drift, a scale error and white noise,
at other rates and with jitter, gaps and partial overlap, so that the association matters.
evo (pinned in requirements.txt) computes the reference values through its Python API exactly as
`evo_ape tum` / `evo_rpe tum --delta 1 --delta_unit m` do.
"""

import copy
import json
import os
import subprocess

import numpy as np
import pytest
from evo.core import metrics, sync
from evo.tools import file_interface

BIN = os.environ.get("MINENAV_BIN", "target/debug/minenav")
EPOCH = 1_700_000_000  # s; real logs carry Unix time, where f64 seconds keep only ~0.2 µs
REL = 1e-6
ABS = 1e-9


def yaw_quat(yaw, roll=0.0, pitch=0.0):
    """Hamilton quaternion (x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return np.stack([x, y, z, w], axis=-1)


def drive(rng, duration_s, rate_hz):
    """Truth: straights and ±90° turns (yaw rate ≤ 0.5 rad/s), 3 m/s, gentle grade, small roll."""
    n = int(duration_s * rate_hz) + 1
    t = np.arange(n) / rate_hz
    dt = 1.0 / rate_hz
    yaw_rate = np.zeros(n)
    k = int(5 * rate_hz)
    while k < n:
        turn_len = int(np.pi / 2 / 0.4 * rate_hz)
        yaw_rate[k : k + turn_len] = 0.4 * rng.choice([-1.0, 1.0])
        k += turn_len + int(rng.uniform(8, 20) * rate_hz)
    yaw = rng.uniform(-np.pi, np.pi) + np.cumsum(yaw_rate) * dt
    speed = 3.0 * np.clip(t / 3.0, 0.0, 1.0)  # starts at rest
    grade = 0.03 * np.sin(t / 40.0)
    vel = np.stack([speed * np.cos(yaw), speed * np.sin(yaw), speed * grade], axis=1)
    pos = np.cumsum(vel, axis=0) * dt + rng.uniform(-50, 50, size=3)
    quat = yaw_quat(yaw, roll=0.01 * np.sin(t), pitch=-np.arctan(grade))
    return t, pos, quat, yaw


def estimate_of(rng, t_truth, pos, yaw, rate_hz, t_shift, jitter_s, gaps):
    """Estimate sampled at its own rate: drift, scale error, heading drift, noise."""
    t = np.arange(t_truth[0] + t_shift, t_truth[-1] + 0.5, 1.0 / rate_hz)
    t = t + rng.uniform(-jitter_s, jitter_s, size=t.size)
    for a, b in gaps:
        t = t[(t < a) | (t > b)]
    t = np.unique(np.round(t, 9))
    p = np.stack([np.interp(t, t_truth, pos[:, i]) for i in range(3)], axis=1)
    y = np.interp(t, t_truth, yaw)
    scale = 1.0 + rng.uniform(-0.01, 0.01)
    p = pos[0] + scale * (p - pos[0])
    p += np.cumsum(rng.normal(0, 0.004, size=p.shape), axis=0)  # random-walk drift
    p += rng.normal(0, 0.02, size=p.shape)
    y = y + np.radians(0.5) * (t - t[0]) / 60.0 + rng.normal(0, np.radians(0.2), size=t.size)
    q = yaw_quat(y, roll=rng.normal(0, 0.003, size=t.size), pitch=rng.normal(0, 0.003, size=t.size))
    return t, p, q


def write_tum(path, t_rel, pos, quat):
    with open(path, "w") as f:
        f.write("# t tx ty tz qx qy qz qw\n")
        for ti, p, q in zip(t_rel, pos, quat):
            ns = EPOCH * 1_000_000_000 + int(round(ti * 1e9))
            f.write(
                f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d} "
                f"{p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n"
            )


def stats(pe):
    """evo's statistics except the sum of squares, which minenav does not report."""
    return {k: v for k, v in pe.get_all_statistics().items() if k != "sse"}


def evo_numbers(truth_path, est_path):
    ref = file_interface.read_tum_trajectory_file(str(truth_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.01)
    out = {"pairs": ref.num_poses}

    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    for name, value in stats(ape).items():
        out[f"ape_{name}_m"] = value

    est_aligned = copy.deepcopy(est)
    est_aligned.align(ref, correct_scale=False)
    ape_al = metrics.APE(metrics.PoseRelation.translation_part)
    ape_al.process_data((ref, est_aligned))
    for name, value in stats(ape_al).items():
        out[f"ape_{name}_aligned_m"] = value

    for delta in (1, 10):
        rpe = metrics.RPE(
            metrics.PoseRelation.translation_part,
            delta=float(delta),
            delta_unit=metrics.Unit.meters,
            all_pairs=False,
        )
        rpe.process_data((ref, est))
        for name, value in stats(rpe).items():
            out[f"rpe_{delta}m_{name}_m"] = value
        out[f"rpe_{delta}m_pairs"] = len(rpe.error)

    p_ref, p_est = ref.positions_xyz, est.positions_xyz
    out["start_end_m"] = float(np.linalg.norm((p_est[-1] - p_est[0]) - (p_ref[-1] - p_ref[0])))
    yaw = lambda poses: np.array([np.arctan2(T[1, 0], T[0, 0]) for T in poses])
    d = np.degrees(yaw(est.poses_se3) - yaw(ref.poses_se3))
    d = np.mod(d, 360.0)
    d[d > 180.0] -= 360.0
    out["yaw_rmse_deg"] = float(np.sqrt(np.mean(d**2)))
    out["yaw_mean_deg"] = float(np.mean(d))
    out["yaw_max_abs_deg"] = float(np.max(np.abs(d)))
    out["distance_m"] = float(ref.distances[-1])
    return out


CASES = [
    # seed, duration, est rate, shift, jitter, gaps
    (1, 240.0, 20.0, 0.0, 0.004, []),  # estimate sparser: it drives the association
    (2, 180.0, 200.0, 0.003, 0.0, [(60.0, 75.0)]),  # estimate denser, with a dropout
    (3, 300.0, 100.0, 0.0049, 0.002, [(10.0, 10.5), (200.0, 230.0)]),  # near-tie stamps
    (4, 120.0, 33.0, 30.0, 0.006, []),  # estimate starts late: partial overlap
]


@pytest.mark.parametrize("seed,duration,rate,shift,jitter,gaps", CASES)
def test_eval_matches_evo(tmp_path, seed, duration, rate, shift, jitter, gaps):
    rng = np.random.default_rng(seed)
    t, pos, quat, yaw = drive(rng, duration, 100.0)
    te, pe, qe = estimate_of(rng, t, pos, yaw, rate, shift, jitter, gaps)
    truth_path, est_path = tmp_path / "truth.tum", tmp_path / "est.tum"
    write_tum(truth_path, t, pos, quat)
    write_tum(est_path, te, pe, qe)

    run = subprocess.run([BIN, "eval", str(truth_path), str(est_path), "--json"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    ours = json.loads(run.stdout)
    ref = evo_numbers(truth_path, est_path)

    required = ["ape_rmse_m", "ape_rmse_aligned_m", "ape_max_m", "rpe_1m_rmse_m", "rpe_10m_rmse_m",
                "start_end_m", "yaw_rmse_deg"]
    for key in required:
        assert key in ours, key
    assert ours["pairs"] == ref["pairs"]
    assert ours["rpe_1m_pairs"] == ref["rpe_1m_pairs"] > 100
    assert ours["rpe_10m_pairs"] == ref["rpe_10m_pairs"] > 10
    for key, expected in ref.items():
        assert ours[key] == pytest.approx(expected, rel=REL, abs=ABS), key
    # The errors are not trivially zero: the comparison checks real numbers.
    assert ours["ape_rmse_m"] > 0.05 and ours["ape_rmse_aligned_m"] < ours["ape_rmse_m"]
