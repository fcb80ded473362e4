"""The copilot's aerial map (copilot::mapping, thesis chapter 4) against independent tools.

Flown: the rubble field (scenarios/rubble_field.toml, its world, camera, RTK receiver and
[copilot.mapping] as shipped) on a short mission: two 120 m lines at 40 m, 16 m apart,
astride the north-south road (its edges at 92 m and 84 m west of the origin). The run
writes map.png, map.tif, map.kml and map.json (scenarios/src/map/mod.rs) and records the
map on /copilot/map.

- rasterio (GDAL) reads the GeoTIFF: its CRS, bounds and pixels;
- the KML validates against OGC KML 2.2's schema and its GroundOverlay covers the GeoTIFF's
  bounds;
- the road's two long edges, found in the map by rasterio's own pixel lookup of points that
  pymap3d puts at known north-east offsets, lie where the world has them;
- COLMAP (pycolmap, SIFT and incremental SfM, its own bundle adjustment) reconstructs the
  same images; after a similarity alignment its camera centres agree with ours.
"""
import json
import pathlib
import re
import subprocess
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pycolmap
import pymap3d
import pytest
import rasterio
from lxml import etree
from pykml.parser import Schema
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from test_mapping_camera import with_mission, without_search

HERE = pathlib.Path(__file__).resolve().parent
SCENARIOS = HERE.parents[1] / "scenarios"

MISSION = """[mission]
takeoff_alt_m = 40.0
speed_mps = 6.0
end = "rtl"
waypoints = [
  { ne_m = [-60.0, -96.0], alt_m = 40.0, acceptance_m = 2.0 },
  { ne_m = [60.0, -96.0], alt_m = 40.0, acceptance_m = 2.0 },
  { ne_m = [60.0, -80.0], alt_m = 40.0, acceptance_m = 2.0 },
  { ne_m = [-60.0, -80.0], alt_m = 40.0, acceptance_m = 2.0 },
]

"""
# The road's edges (the scenario's box centred 88 m west, 8 m wide), m east of the origin.
ROAD_EDGES_E_M = (-92.0, -84.0)


@pytest.fixture(scope="module")
def run(sartwin, tmp_path_factory):
    # Its own checks are for the whole survey; the run ends over the second line.
    text = with_mission(SCENARIOS / "rubble_field.toml", MISSION, drop=["expect.map"])
    text = without_search(text)
    text = re.sub(r"^duration_s = .*$", "duration_s = 150", text, count=1, flags=re.M)
    tmp = tmp_path_factory.mktemp("map")
    (tmp / "strips.toml").write_text(text)
    out = tmp / "out"
    r = subprocess.run([sartwin, "run", str(tmp / "strips.toml"), "--out", str(out), "--no-plots"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    origin = next(v for v in text.splitlines() if v.startswith("origin"))
    lat0, lon0, h0 = (float(x) for x in re.findall(r"[-\d.]+", origin))
    return out, (lat0, lon0, h0)


def test_the_run_made_a_map_that_meets_its_checkpoints(run):
    out, _ = run
    m = json.loads((out / "summary.json").read_text())["run"]["map"]
    r, c = m["report"], m["checkpoints"]
    print(f"{r['mapped']} of {r['images']} images, {r['pairs_verified']} of {r['pairs_tried']} pairs, "
          f"adjust {r['adjust']['rmse_before_px']:.2f} -> {r['adjust']['rmse_after_px']:.2f} px; "
          f"checkpoints {c['count']}: median {c['median_m']:.3f} m, 95% {c['p95_m']:.3f} m")
    assert r["mapped"] >= 0.95 * r["images"] and r["images"] >= 30
    assert r["adjust"]["rmse_after_px"] < 1.0
    assert c["count"] >= 2 and c["median_m"] < 1.0


def test_the_geotiff_reads_in_rasterio_with_its_crs_bounds_and_pixels(run):
    out, _ = run
    meta = json.loads((out / "map.json").read_text())
    north, south, east, west = meta["bounds_deg"]
    with rasterio.open(out / "map.tif") as ds:
        assert ds.crs.to_epsg() == 4326
        assert ds.count == 4 and all(d == "uint8" for d in ds.dtypes)
        b = ds.bounds
        assert np.allclose([b.left, b.bottom, b.right, b.top], [west, south, east, north], atol=1e-10, rtol=0)
        assert (ds.width, ds.height) == (meta["report"]["width"], meta["report"]["height"])
        bands = ds.read()
    png = cv2.imread(str(out / "map.png"), cv2.IMREAD_UNCHANGED)
    rgba = cv2.cvtColor(png, cv2.COLOR_BGRA2RGBA)
    assert np.array_equal(np.moveaxis(bands, 0, -1), rgba), "the GeoTIFF's pixels are the PNG's"
    covered = (bands[3] > 0).mean()
    assert abs(covered - meta["report"]["coverage"]) < 1e-6


def test_the_kml_overlay_covers_the_geotiff(run):
    """It validates against OGC KML 2.2's schema (the XSD pykml ships, through lxml: the
    standard Google Earth reads), and its overlay is the GeoTIFF's box."""
    out, _ = run
    schema = Schema("ogckml22.xsd")
    doc = etree.parse(str(out / "map.kml"))
    schema.assertValid(doc)
    # The check can fail: a misspelt element is refused.
    broken = (out / "map.kml").read_text().replace("<north>", "<nord>").replace("</north>", "</nord>")
    assert not schema.validate(etree.fromstring(broken.encode()))
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    root = ET.parse(out / "map.kml").getroot()
    box = root.find(".//k:GroundOverlay/k:LatLonBox", ns)
    href = root.find(".//k:GroundOverlay/k:Icon/k:href", ns).text
    assert (out / href).exists()
    north, south, east, west = json.loads((out / "map.json").read_text())["bounds_deg"]
    got = [float(box.find(f"k:{k}", ns).text) for k in ("north", "south", "east", "west")]
    assert np.allclose(got, [north, south, east, west], atol=1e-8, rtol=0)
    coords = root.find(".//k:Placemark/k:LineString/k:coordinates", ns).text.split()
    assert len(coords) == json.loads((out / "map.json").read_text())["report"]["mapped"]


def greenness(rgb):
    r, g, b = (rgb[..., k].astype(float) for k in range(3))
    return g - (r + b) / 2


def test_the_roads_edges_are_where_the_world_has_them(run):
    """Profiles across the north-south road every 10 m along it: rasterio's index of each
    point (pymap3d from the world's north-east to WGS84) samples the map; grass is green and
    asphalt grey, and the two steps of greenness are the edges."""
    out, (lat0, lon0, h0) = run
    east = np.arange(-104.0, -72.0, 0.05)
    found = []
    with rasterio.open(out / "map.tif") as ds:
        img = np.moveaxis(ds.read(), 0, -1)
        for north in np.arange(-40.0, 41.0, 10.0):
            lat, lon, _ = pymap3d.ned2geodetic(np.full_like(east, north), east, 0.0, lat0, lon0, h0)
            rows, cols = rasterio.transform.rowcol(ds.transform, lon, lat)
            rows, cols = np.asarray(rows), np.asarray(cols)
            px = img[rows, cols]
            assert (px[:, 3] > 0).all(), f"the map does not cover the profile at {north} m north"
            g = np.convolve(greenness(px[:, :3]), np.ones(9) / 9, mode="same")
            grass, road = np.median(g[:80]), np.median(g[(east > -90) & (east < -86)])
            assert grass > road + 10, f"{north} m: grass {grass:.1f} vs road {road:.1f}"
            mid = (grass + road) / 2
            # The run of road-coloured samples around the road's middle (a bare patch in
            # the grass is grey too, but not joined to the road).
            centre = int(np.argmin(np.abs(east - np.mean(ROAD_EDGES_E_M))))
            left, right = centre, centre
            while left > 0 and g[left - 1] < mid:
                left -= 1
            while right < len(g) - 1 and g[right + 1] < mid:
                right += 1
            found.append((east[left], east[right]))
    found = np.array(found)
    err = found - np.array(ROAD_EDGES_E_M)
    print(f"road edges found at {np.median(found, axis=0)} m east (true {ROAD_EDGES_E_M}); "
          f"error median {np.median(np.abs(err)):.2f} m, max {np.abs(err).max():.2f} m")
    assert np.abs(err).max() < 0.5


def test_the_maps_in_flight_and_at_the_end_are_recorded_as_foxglove_grids(run):
    out, _ = run
    factory = DecoderFactory()
    with open(out / "run.mcap", "rb") as f:
        msgs = [(s, c, m) for s, c, m in make_reader(f).iter_messages(topics=["/copilot/map"])]
    # One map at the end of each leg while flying (the first line's), then the final one.
    in_flight = json.loads((out / "summary.json").read_text())["run"]["map"]["in_flight"]
    assert len(in_flight) >= 1 and len(msgs) == len(in_flight) + 1
    times = [m.log_time for _, _, m in msgs]
    assert times == sorted(times)
    covered = []
    for s, c, m in msgs:
        g = factory.decoder_for(c.message_encoding, s)(m.data)
        assert s.name == "foxglove.Grid" and g.frame_id == "ned"
        assert [f.name for f in g.fields] == ["red", "green", "blue", "alpha"]
        rows = len(g.data) // g.row_stride
        assert g.row_stride == 4 * g.column_count and max(rows, g.column_count) <= 1024 and rows * g.row_stride == len(g.data)
        alpha = np.frombuffer(g.data, dtype=np.uint8)[3::4]
        covered.append((alpha > 0).sum() * g.cell_size.x * g.cell_size.y)
    # The map grows: the final one covers more ground than the first line's (measured: 1.5 times;
    # the lines are 16 m apart).
    assert covered[-1] > 1.3 * covered[0], covered


def umeyama(src, dst):
    """The similarity (s, R, t) with dst ~ s R src + t (least squares)."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, d, vt = np.linalg.svd(b.T @ a / len(src))
    e = np.eye(3)
    if np.linalg.det(u @ vt) < 0:
        e[2, 2] = -1
    r = u @ e @ vt
    s = np.trace(np.diag(d) @ e) / (a ** 2).sum(1).mean()
    return s, r, md - s * r @ ms


def test_colmap_reconstructs_the_same_cameras(run, tmp_path):
    """COLMAP's incremental SfM (SIFT, sequential matching, its bundle adjustment; the
    calibration's K and lens held fixed) on the recorded images; its camera centres,
    aligned to ours by a similarity, agree to a few centimetres. Ours are also compared with
    the true centres (COLMAP has no scale or frame of its own to compare with the truth)."""
    out, (lat0, lon0, h0) = run
    images = tmp_path / "images"
    images.mkdir()
    factory = DecoderFactory()
    utc_ns = None
    truth = {}
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        for meta in reader.iter_metadata():
            if meta.name == "sartwin.copilot":
                utc_ns = int(meta.metadata["utc_start_s"]) * 1_000_000_000
        for s, c, m in reader.iter_messages(topics=["/mapping/image", "/mapping/truth"]):
            name = f"{m.log_time - utc_ns:015d}.png"
            if c.topic == "/mapping/truth":
                truth[name] = np.array(json.loads(m.data)["camera_position_ned_m"])
                continue
            (images / name).write_bytes(factory.decoder_for(c.message_encoding, s)(m.data).data)
    db = tmp_path / "db.db"
    reader_options = pycolmap.ImageReaderOptions()
    reader_options.camera_model = "OPENCV"
    reader_options.camera_params = "631.06,629.19,289.03,236.63,-0.12,0.09,0.0005,-0.0003"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.sift.max_num_features = 2048
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader_options,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    pairing = pycolmap.SequentialPairingOptions()
    pairing.overlap = 8
    pycolmap.match_sequential(db, pairing_options=pairing, device=pycolmap.Device.cpu)
    options = pycolmap.IncrementalPipelineOptions()
    options.ba_refine_focal_length = False
    options.ba_refine_principal_point = False
    options.ba_refine_extra_params = False
    recs = pycolmap.incremental_mapping(db, images, tmp_path / "sparse", options=options)
    assert recs, "COLMAP reconstructed nothing"
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    colmap = {im.name: np.asarray(im.projection_center()) for im in rec.images.values()}

    ours = {}
    for t, lat, lon, alt in json.loads((out / "map.json").read_text())["cameras"]:
        n, e, d = pymap3d.geodetic2ned(lat, lon, alt, lat0, lon0, h0)
        ours[f"{round(t * 1e9):015d}.png"] = np.array([n, e, d])
    common = sorted(set(colmap) & set(ours))
    assert len(common) >= 0.8 * len(ours), f"COLMAP registered {len(colmap)} of {len(ours)} images"
    a, b = np.array([colmap[k] for k in common]), np.array([ours[k] for k in common])
    s, r, t = umeyama(a, b)
    rms = np.sqrt(((b - (s * a @ r.T + t)) ** 2).sum(1).mean())
    true = np.array([truth[k] for k in common])
    ours_vs_truth = np.sqrt(((b - true) ** 2).sum(1).mean())
    print(f"COLMAP: {len(colmap)} images, {rec.num_points3D()} points, reprojection {rec.compute_mean_reprojection_error():.2f} px; "
          f"its centres against ours after a similarity (scale {s:.3f}): RMS {rms:.3f} m over {len(common)}; "
          f"ours against the truth: RMS {ours_vs_truth:.3f} m")
    assert rms < 0.25
