"""The committed geodesy fixture is what pymap3d computes (so the Rust test compares against pymap3d)."""
import csv
import math

from pymap3d_fixture import FIXTURE, rows


def test_fixture_matches_pymap3d():
    expected = rows()
    with open(FIXTURE) as f:
        got = list(csv.DictReader(f))
    assert len(got) == len(expected)
    for row, exp in zip(got, expected):
        values = [float(v) for v in row.values()]
        for a, b in zip(values, exp):
            assert math.isclose(a, b, rel_tol=0, abs_tol=1e-6), (row, exp)
