"""Reference geodesy from pymap3d (WGS-84): tests/data/pymap3d_enu.csv.

Run as `python3 tests/python/pymap3d_fixture.py` to (re)write the fixture that the Rust test
`tests/geodesy_pymap3d.rs` compares minenav's conversions against; `test_pymap3d_fixture.py`
checks in CI that the committed file is what pymap3d computes today.
"""
import random
import sys
from pathlib import Path

import pymap3d

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "pymap3d_enu.csv"
HEADER = "lat0_deg,lon0_deg,h0_m,lat_deg,lon_deg,h_m,east_m,north_m,up_m"


def rows():
    rng = random.Random(20261214)
    out = []
    for _ in range(400):
        lat0 = rng.uniform(-80.0, 80.0)
        lon0 = rng.uniform(-180.0, 180.0)
        h0 = rng.uniform(-1500.0, 3000.0)
        e, n, u = (rng.uniform(-50e3, 50e3), rng.uniform(-50e3, 50e3), rng.uniform(-2e3, 2e3))
        lat, lon, h = pymap3d.enu2geodetic(e, n, u, lat0, lon0, h0)
        # and the forward direction from that geodetic point, as pymap3d computes it
        e2, n2, u2 = pymap3d.geodetic2enu(lat, lon, h, lat0, lon0, h0)
        out.append((lat0, lon0, h0, lat, lon, h, e2, n2, u2))
    return out


def render(rs):
    return HEADER + "\n" + "".join(",".join(repr(float(v)) for v in r) + "\n" for r in rs)


if __name__ == "__main__":
    FIXTURE.write_text(render(rows()))
    print(f"wrote {FIXTURE}", file=sys.stderr)
