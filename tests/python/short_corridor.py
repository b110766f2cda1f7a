"""The short corridor cut down for the Python checks (a short static start, the first metres of
the main roadway), simulated with `minenav sim` ($MINENAV_BIN, else the debug build)."""

import os
import subprocess
from pathlib import Path

BIN = os.environ.get("MINENAV_BIN", "target/debug/minenav")
ROOT = Path(__file__).resolve().parents[2]


def simulate(out, static_s, end_x, edit=None, sim_out=None, no_lidar=False):
    """Writes `out/scenario.toml` — short-corridor with a `static_s` s static start, driven from
    the origin to x = `end_x` m, then passed through `edit` — and simulates it into `sim_out`
    (default `out`). Returns the scenario text."""
    text = (ROOT / "scenarios" / "short-corridor.toml").read_text()
    for old, new in [
        ("static_start_s = 10.0", f"static_start_s = {static_s:.1f}"),
        ("[40.0, 0.0, 0.0], [40.0, 21.5, 0.0]", f"[{end_x:.1f}, 0.0, 0.0]"),
    ]:
        assert old in text, old
        text = text.replace(old, new)
    if edit is not None:
        text = edit(text)
    (out / "scenario.toml").write_text(text)
    args = [BIN, "sim", str(out / "scenario.toml"), "-q", "-o", str(sim_out or out)]
    if no_lidar:
        args.insert(3, "--no-lidar")
    subprocess.run(args, check=True)
    return text
