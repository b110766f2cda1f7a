"""The map files of `minenav replay` open in the readers people use, and agree with each other:
PCD (pypcd4), LAS 1.4 and LAZ (laspy, its CRS through pyproj), PLY (plyfile), GeoJSON (the
geojson package's RFC 7946 checks, shapely), PNG (Pillow). The point count and the extent are
the same in every format and match `minenav map info`; the LAS georeference puts the points
where pymap3d's ENU → WGS-84 puts them."""

import json
import os
import subprocess
from pathlib import Path

import geojson
import laspy
import numpy as np
import pymap3d
import pyproj
import pytest
import shapely.geometry
from PIL import Image
from plyfile import PlyData
from pypcd4 import PointCloud

BIN = os.environ.get("MINENAV_BIN", "target/debug/minenav")
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("map")
    text = (ROOT / "scenarios" / "short-corridor.toml").read_text()
    text = text.replace("static_start_s = 10.0", "static_start_s = 3.0")
    (out / "scenario.toml").write_text(text)
    subprocess.run([BIN, "sim", str(out / "scenario.toml"), "-q", "-o", str(out / "sim")], check=True)
    cfg = out / "run.toml"
    cfg.write_text(
        (out / "sim" / "config.toml").read_text()
        + '\n[map]\nvoxel_m = 0.1\nformats = ["pcd", "las", "laz", "ply", "geojson", "png", "svg"]\n'
    )
    est = out / "est"
    subprocess.run([BIN, "replay", str(out / "sim" / "sensors.mcap"), "--config", str(cfg), "-o", str(est), "--quiet"], check=True)
    info = json.loads(subprocess.run([BIN, "map", "info", str(est), "--json"], check=True, capture_output=True, text=True).stdout)
    return est, info, json.loads((est / "map.json").read_text())


def xyz_extent(x, y, z):
    return np.array([[np.min(x), np.min(y), np.min(z)], [np.max(x), np.max(y), np.max(z)]])


def test_map_info_describes_a_real_map(run):
    est, info, _ = run
    assert info["points"] > 10_000 and info["keyframes"] > 10
    assert info["targets_surveyed"] == 2
    assert 40.0 < info["length_driven_m"] < 80.0
    assert info["duration_s"] > 20.0


def test_pcd_opens_in_pypcd4_with_the_same_points(run):
    est, info, _ = run
    pc = PointCloud.from_path(str(est / "map.pcd"))
    assert pc.fields == ("x", "y", "z", "intensity", "keyframe", "time")
    a = pc.numpy(("x", "y", "z"))
    assert len(a) == info["points"]
    ext = xyz_extent(a[:, 0], a[:, 1], a[:, 2])
    np.testing.assert_allclose(ext, [info["extent_min_m"], info["extent_max_m"]], atol=1e-4)
    assert pc.metadata.data == "binary"


def test_ply_opens_in_plyfile_with_the_same_points(run):
    est, info, _ = run
    ply = PlyData.read(str(est / "map.ply"))
    assert ply.text is False and ply.byte_order == "<"
    v = ply["vertex"]
    assert v.count == info["points"]
    ext = xyz_extent(v["x"], v["y"], v["z"])
    np.testing.assert_allclose(ext, [info["extent_min_m"], info["extent_max_m"]], atol=1e-4)
    assert v["keyframe"].max() < info["keyframes"]


@pytest.mark.parametrize("name", ["map.las", "map.laz"])
def test_las_opens_in_laspy_georeferenced(run, name):
    est, info, meta = run
    las = laspy.read(str(est / name))
    assert (las.header.version.major, las.header.version.minor) == (1, 4)
    assert las.header.point_format.id == 6
    assert las.header.point_count == info["points"]
    ext = xyz_extent(las.x, las.y, las.z)
    # LAS stores mm.
    np.testing.assert_allclose(ext, [info["extent_min_m"], info["extent_max_m"]], atol=1.5e-3)
    assert np.asarray(las["keyframe_id"]).max() < info["keyframes"]
    # The CRS: pyproj takes the points to WGS-84 where pymap3d puts them from the origin.
    crs = las.header.parse_crs()
    assert crs is not None and crs.is_projected
    to_wgs84 = pyproj.Transformer.from_crs(crs, "EPSG:4979", always_xy=True)
    x, y, z = np.asarray(las.x[:50]), np.asarray(las.y[:50]), np.asarray(las.z[:50])
    lon, lat, h = to_wgs84.transform(x, y, z)
    lat2, lon2, h2 = pymap3d.enu2geodetic(x, y, z, meta["origin_latitude_deg"], meta["origin_longitude_deg"], meta["origin_height_m"])
    np.testing.assert_allclose(lat, lat2, atol=1e-9)
    np.testing.assert_allclose(lon, lon2, atol=1e-9)
    np.testing.assert_allclose(h, h2, atol=1e-3)


def test_las_in_wgs84_is_epsg_4979(run, tmp_path):
    est, info, meta = run
    subprocess.run([BIN, "map", "export", str(est), "-o", str(tmp_path), "--format", "las", "--frame", "wgs84"], check=True)
    las = laspy.read(str(tmp_path / "map.las"))
    assert las.header.parse_crs().to_epsg() == 4979
    assert las.header.point_count == info["points"]
    assert abs(np.mean(las.x) - meta["origin_longitude_deg"]) < 0.01  # x = longitude
    assert abs(np.mean(las.y) - meta["origin_latitude_deg"]) < 0.01


def test_export_at_a_coarser_voxel_keeps_fewer_points(run, tmp_path):
    est, info, _ = run
    subprocess.run([BIN, "map", "export", str(est), "-o", str(tmp_path), "--format", "ply", "--voxel", "0.5"], check=True)
    n = PlyData.read(str(tmp_path / "map.ply"))["vertex"].count
    assert 0 < n < info["points"]


def positions(obj):
    return list(geojson.utils.coords(obj))


def test_geojson_is_valid_rfc7946_in_lon_lat_order(run):
    est, info, meta = run
    for name in ["trajectory.geojson", "targets.geojson"]:
        fc = geojson.loads((est / name).read_text())
        assert isinstance(fc, geojson.FeatureCollection) and fc.is_valid, fc.errors()
        for lon, lat, h in positions(fc):
            assert -180 <= lon <= 180 and -90 <= lat <= 90
            # lon first: near the origin's longitude (110.3°), not its latitude (39°).
            assert abs(lon - meta["origin_longitude_deg"]) < 0.01
            assert abs(lat - meta["origin_latitude_deg"]) < 0.01
    traj = geojson.loads((est / "trajectory.geojson").read_text())
    lines = [f for f in traj.features if f.properties["kind"] == "trajectory"]
    keyframes = [f for f in traj.features if f.properties["kind"] == "keyframe"]
    assert len(lines) == 1 and len(keyframes) == info["keyframes"]
    assert shapely.geometry.shape(lines[0].geometry).is_valid
    assert abs(lines[0].properties["length_m"] - info["length_driven_m"]) < 1.0
    targets = geojson.loads((est / "targets.geojson").read_text())
    assert sorted(f.properties["id"] for f in targets.features) == [1, 2]
    # A target where pymap3d puts its surveyed ENU centre.
    t = meta["targets"][0]
    lat, lon, h = pymap3d.enu2geodetic(*t["p_g"], meta["origin_latitude_deg"], meta["origin_longitude_deg"], meta["origin_height_m"])
    f = next(f for f in targets.features if f.properties["id"] == t["id"])
    # Written to 1e-8° and 1 mm.
    np.testing.assert_allclose(f.geometry.coordinates[:2], [lon, lat], atol=1e-8)
    assert abs(f.geometry.coordinates[2] - h) <= 5e-4


def test_png_is_a_picture_of_the_map(run):
    est, info, _ = run
    img = Image.open(est / "map.png")
    img.load()
    assert img.format == "PNG" and img.mode == "RGB"
    assert max(img.size) <= 2000 + 60 and max(img.size) >= 1900
    px = np.asarray(img).reshape(-1, 3)
    white = np.all(px == 255, axis=1)
    # The map covers part of the picture, not all of it, and the trajectory is drawn in red.
    assert 0.01 < 1.0 - white.mean() < 0.9
    red = np.all(px == [214, 39, 40], axis=1)
    assert red.sum() > 100
    svg = (est / "map.svg").read_text()
    assert svg.startswith("<svg") and "data:image/png;base64," in svg and "T1" in svg
