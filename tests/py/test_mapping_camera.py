"""The mapping camera against what a photogrammetry pipeline needs, checked with OpenCV.

Flown: the rubble field (scenarios/rubble_field.toml: grass, gravel, asphalt, concrete,
rubble, roofs) with its own world and camera, on a short mission of one strip at 30 m and
one at 60 m (the thesis's mapping profile is 30-60 m); and the shipwreck's open water on
one strip at 30 m. Each image's true camera pose is on /mapping/truth, its calibration
(K and the plumb_bob distortion) on /mapping/calibration.

"OpenCV's default ORB" is cv2.ORB_create() with its default detector (FAST threshold 20,
8 levels 1.2 apart, edge threshold 31) and its cap of 500 keypoints per image lifted:
with the cap no image could show 1,000.

The true shift of a keypoint: its pixel undistorted by OpenCV (cv2.undistortPoints with
the recorded K and D), its ray through the true pose intersected with the ground plane,
and the point projected into the next image by cv2.projectPoints with K and D. The lens
model is thereby OpenCV's own, not the renderer's: were the images' distortion another
than the recorded coefficients say, the true shifts would miss by up to ~16 px at the
corners."""
import json
import pathlib
import re
import subprocess
import tomllib

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

HERE = pathlib.Path(__file__).resolve().parent
SCENARIOS = HERE.parents[1] / "scenarios"

# Two strips over the rubble field: north at 30 m across the collapsed block and the roads,
# south at 60 m over the warehouse, the gravel yard and the sand.
RUBBLE_MISSION = """[mission]
takeoff_alt_m = 30.0
speed_mps = 8.0
end = "rtl"
waypoints = [
  { ne_m = [-110.0, -5.0], alt_m = 30.0, acceptance_m = 2.0 },
  { ne_m = [110.0, -5.0], alt_m = 30.0, acceptance_m = 2.0 },
  { ne_m = [110.0, 55.0], alt_m = 60.0, acceptance_m = 2.0 },
  { ne_m = [-110.0, 55.0], alt_m = 60.0, acceptance_m = 2.0 },
]

"""

# Away from the wreck over open water at 30 m (the thermal camera off: not what is checked).
WATER_MISSION = """[mission]
takeoff_alt_m = 30.0
speed_mps = 6.0
end = "rtl"
waypoints = [
  { ne_m = [40.0, 40.0], alt_m = 30.0, acceptance_m = 2.0 },
  { ne_m = [40.0, 160.0], alt_m = 30.0, acceptance_m = 2.0 },
]

"""

ORB_DEFAULT_UNCAPPED = dict(nfeatures=1_000_000)


def with_mission(src, mission, drop=()):
    """The scenario file's text with its [mission] table replaced (and tables in `drop`
    removed): its world, camera and environment stay as shipped."""
    text = src.read_text()
    text, n = re.subn(r"^\[mission\]\n.*?(?=^\[(?!\[))", mission, text, count=1, flags=re.S | re.M)
    assert n == 1, f"{src}: no [mission] table followed by another table"
    for table in drop:
        text, n = re.subn(rf"^\[{re.escape(table)}\]\n.*?(?=^\[|\Z)", "", text, count=1, flags=re.S | re.M)
        assert n == 1, f"{src}: no [{table}] table"
    return text


# The tables of the rubble field's victim search after its mapping pass.
RUBBLE_SEARCH = ["sensors.thermal", "copilot.thermal.normalization", "copilot.search_plan", "expect.search"]


def without_search(text):
    """A rubble-field text without its victim search (its thermal camera, detector, search
    lines and search checks): the mapping pass alone."""
    for table in RUBBLE_SEARCH:
        text, n = re.subn(rf"^\[{re.escape(table)}\]\n.*?(?=^\[|\Z)", "", text, count=1, flags=re.S | re.M)
        assert n == 1, f"no [{table}] table"
    text, n = re.subn(r', "thermal"\]', "]", text, count=1)
    assert n == 1, "thermal not among the copilot's sensors"
    return text.replace(", thermal = 30", "")


def fly(sartwin, tmp, name, text):
    path = tmp / f"{name}.toml"
    path.write_text(text)
    out = tmp / name
    r = subprocess.run([sartwin, "run", str(path), "--out", str(out), "--no-plots"], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return read_images(out / "run.mcap")


def read_images(mcap):
    """[(gray image, BGR image, truth dict)], calibration (K, D, size)."""
    factory = DecoderFactory()
    images, truths, calib = [], [], None
    with open(mcap, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(
                topics=["/mapping/image", "/mapping/truth", "/mapping/calibration"]):
            if channel.topic == "/mapping/truth":
                truths.append(json.loads(message.data))
                continue
            decoded = factory.decoder_for(channel.message_encoding, schema)(message.data)
            if channel.topic == "/mapping/image":
                assert decoded.format == "png"
                images.append(cv2.imdecode(np.frombuffer(decoded.data, np.uint8), cv2.IMREAD_COLOR))
            elif calib is None:
                assert decoded.distortion_model == "plumb_bob"
                calib = (np.array(decoded.K).reshape(3, 3), np.array(decoded.D), (decoded.width, decoded.height))
    assert images and len(images) == len(truths), (len(images), len(truths))
    return [(cv2.cvtColor(b, cv2.COLOR_BGR2GRAY), b, t) for b, t in zip(images, truths)], calib


def rotation(t):
    w, x, y, z = t["ned_from_camera_wxyz"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def true_shift(px, t1, t2, k, d, ground_z=0.0):
    """Where pixels `px` (N x 2) of image 1 land in image 2 if they lie on the ground plane."""
    rays = cv2.undistortPoints(px.reshape(-1, 1, 2).astype(np.float64), k, d).reshape(-1, 2)
    rays = np.hstack([rays, np.ones((len(rays), 1))]) @ rotation(t1).T
    c1 = np.array(t1["camera_position_ned_m"])
    s = (ground_z - c1[2]) / rays[:, 2]
    world = c1 + rays * s[:, None]
    r2 = rotation(t2).T
    c2 = np.array(t2["camera_position_ned_m"])
    rvec, _ = cv2.Rodrigues(r2)
    out, _ = cv2.projectPoints(world, rvec, -r2 @ c2, k, d)
    return out.reshape(-1, 2)


def height(t):
    return -t["camera_position_ned_m"][2]


def on_strip(shots, alt, tol=1.5):
    return [s for s in shots if abs(height(s[2]) - alt) < tol]


def tilt_deg(t):
    """The optical axis's angle from the vertical (the camera is fixed to the body)."""
    return np.degrees(np.arccos(np.clip(rotation(t)[2, 2], -1, 1)))


def legs(strip, max_turn_deg=3.0, max_tilt_deg=10.0):
    """Consecutive pairs along straight legs at survey speed: the image turned by less than
    `max_turn_deg` between them and neither tilts more than `max_tilt_deg` (the body-fixed
    camera leans ~5 deg at 8 m/s; braking into a turn leans it 25 deg or more)."""
    out = []
    for a, b in zip(strip, strip[1:]):
        xa, xb = rotation(a[2])[:, 0], rotation(b[2])[:, 0]
        turn = np.degrees(np.arccos(np.clip(xa @ xb, -1, 1)))
        if turn < max_turn_deg and max(tilt_deg(a[2]), tilt_deg(b[2])) < max_tilt_deg:
            out.append((a, b))
    return out


def match(g1, g2):
    orb = cv2.ORB_create(**ORB_DEFAULT_UNCAPPED)
    k1, d1 = orb.detectAndCompute(g1, None)
    k2, d2 = orb.detectAndCompute(g2, None)
    if d1 is None or d2 is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(d1, d2, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
    a = np.array([k1[m.queryIdx].pt for m in good]).reshape(-1, 2)
    b = np.array([k2[m.trainIdx].pt for m in good]).reshape(-1, 2)
    return a, b


def surface_heights(scenario):
    """The heights of the world's flat surfaces (ground, heap and roof tops, box tops), m."""
    w = tomllib.loads(scenario)["world"]
    tops = {0.0}
    tops |= {e["height_m"] for e in w.get("extrusions", [])}
    tops |= {b["height_m"] for b in w.get("buildings", [])}
    tops |= {b["center_neu_m"][2] + b["size_m"][2] / 2 for b in w.get("boxes", [])}
    return sorted(tops)


def ransac_with_true_shift(s1, s2, calib, heights=(0.0,)):
    """RANSAC inliers of a homography between the undistorted matches, and how many of them
    the true shift confirms (within 3 px) on the one of the world's flat surfaces (`heights`,
    m up) that confirms most: over the rubble the dominant plane is the heaps' tops."""
    k, d, _ = calib
    a, b = match(s1[0], s2[0])
    if len(a) < 8:
        return 0, 0, np.inf
    ua = cv2.undistortPoints(a.reshape(-1, 1, 2), k, d, P=k).reshape(-1, 2)
    ub = cv2.undistortPoints(b.reshape(-1, 1, 2), k, d, P=k).reshape(-1, 2)
    h, mask = cv2.findHomography(ua, ub, cv2.RANSAC, 3.0)
    if h is None:
        return 0, 0, np.inf
    inl = mask.ravel().astype(bool)
    best = (0, np.inf)
    for z_up in heights:
        err = np.linalg.norm(true_shift(a[inl], s1[2], s2[2], k, d, ground_z=-z_up) - b[inl], axis=1)
        if len(err) and (err < 3.0).sum() > best[0]:
            best = (int((err < 3.0).sum()), float(np.median(err)))
    return int(inl.sum()), best[0], best[1]


@pytest.fixture(scope="module")
def rubble(sartwin, tmp_path_factory):
    # The camera only: the copilot's map of these two strips is not what is checked here
    # (test_map.py checks the mapper).
    text = with_mission(SCENARIOS / "rubble_field.toml", RUBBLE_MISSION, drop=["copilot.mapping", "copilot.classify", "expect.map"])
    text = without_search(text)
    shots, calib = fly(sartwin, tmp_path_factory.mktemp("rubble"), "rubble_strips", text)
    return shots, calib, surface_heights(text)


@pytest.fixture(scope="module")
def water(sartwin, tmp_path_factory):
    # Without the thermal camera, and so without the copilot's victim search on it.
    drop = ["sensors.thermal", "copilot.thermal.georef", "copilot.thermal.world_tracker", "copilot.search_plan",
            "copilot.rescue", "expect.search"]
    text = with_mission(SCENARIOS / "shipwreck.toml", WATER_MISSION, drop=drop)
    # The rescue's keep-out zones go with it.
    text, n = re.subn(r"^\[\[copilot\.keep_out\]\]\n.*?(?=^\[|\Z)", "", text, flags=re.S | re.M)
    assert n >= 1, "no [[copilot.keep_out]] table"
    text = text.replace(', "thermal"]', "]").replace(", thermal = 30", "")
    tmp = tmp_path_factory.mktemp("water")
    shots, calib = fly(sartwin, tmp, "water_strip", text)
    return shots, calib, tmp / "water_strip" / "run.mcap"


def test_default_orb_finds_a_thousand_keypoints_in_every_land_image_at_30_and_60_m(rubble):
    shots, _, _ = rubble
    orb = cv2.ORB_create(**ORB_DEFAULT_UNCAPPED)
    for alt in (30.0, 60.0):
        strip = on_strip(shots, alt)
        assert len(strip) >= 10, f"{len(strip)} images at {alt} m"
        counts = np.array([len(orb.detect(s[0], None)) for s in strip])
        print(f"{alt:.0f} m: {len(strip)} images, keypoints min {counts.min()} median {np.median(counts):.0f} "
              f"max {counts.max()}")
        assert counts.min() >= 1000, f"{alt} m: keypoints per image {sorted(counts)[:5]}..."


def test_consecutive_land_images_give_two_hundred_ransac_inliers_at_the_true_shift(rubble):
    shots, calib, heights = rubble
    for alt in (30.0, 60.0):
        strip = on_strip(shots, alt)
        pairs = legs(strip)
        assert len(pairs) >= 0.8 * (len(strip) - 1), f"{alt} m: {len(pairs)} of {len(strip) - 1} pairs on legs"
        results = [ransac_with_true_shift(a, b, calib, heights) for a, b in pairs]
        inliers = np.array([r[0] for r in results])
        confirmed = np.array([r[1] for r in results])
        median_err = np.array([r[2] for r in results])
        print(f"{alt:.0f} m: {len(results)} pairs, RANSAC inliers min {inliers.min()} median "
              f"{np.median(inliers):.0f}; confirmed by the true shift min {confirmed.min()} median "
              f"{np.median(confirmed):.0f}; median |inlier - true shift| {np.median(median_err):.2f} px")
        assert confirmed.min() >= 200, f"{alt} m: true-shift inliers per pair {sorted(confirmed)[:5]}"
        assert np.median(median_err) < 1.5, "the inliers sit where the true pose and lens put them"


def test_the_lens_distortion_is_the_recorded_plumb_bob_one(rubble):
    """The true shift through the recorded D agrees with the matches better than through
    none: the images carry the distortion the calibration states."""
    shots, (k, d, size), _ = rubble
    assert np.abs(d).max() > 0.01, f"a mapping lens has some distortion: {d}"
    strip = on_strip(shots, 30.0)
    with_d, without_d = [], []
    for s1, s2 in legs(strip)[:6]:
        a, b = match(s1[0], s2[0])
        # Matches away from the centre, where the distortion is large.
        r = np.hypot(a[:, 0] - k[0, 2], a[:, 1] - k[1, 2])
        far = r > 0.8 * r.max()
        err = lambda dd: np.linalg.norm(true_shift(a[far], s1[2], s2[2], k, dd) - b[far], axis=1)
        with_d.append(np.median(err(d)))
        without_d.append(np.median(err(np.zeros(5))))
    print(f"median error at the image edge: with D {np.median(with_d):.2f} px, without {np.median(without_d):.2f} px")
    assert np.median(with_d) < 1.5 and np.median(without_d) > 3.0 * np.median(with_d)


def test_the_capture_plan_gives_the_forward_overlap_photogrammetry_wants(rubble):
    shots, (k, _, (w, h)), _ = rubble
    for alt in (30.0, 60.0):
        strip = on_strip(shots, alt)
        steps = [np.hypot(*(np.subtract(b[2]["camera_position_ned_m"], a[2]["camera_position_ned_m"])[:2]))
                 for a, b in legs(strip)]
        footprint = alt * h / k[1, 1]
        overlap = 1.0 - np.array(steps) / footprint
        print(f"{alt:.0f} m: forward overlap {overlap.min():.3f}-{overlap.max():.3f}")
        assert 0.70 <= overlap.min() and overlap.max() <= 0.80


def test_images_are_exposed_noisy_and_unsaturated_like_a_camera(rubble):
    shots, _, _ = rubble
    strip = on_strip(shots, 60.0)
    means = np.array([s[0].mean() for s in strip])
    saturated = np.array([(s[1] >= 255).mean() for s in strip])
    # Auto exposure puts the mean near mid-grey (18 % of the full well is 118 in sRGB).
    assert np.all((90 < means) & (means < 150)), means
    assert saturated.max() < 0.01
    # Temporal noise: the same ground in two consecutive images differs pixel to pixel by
    # shot noise (a noiseless render would differ only by resampling).
    g = strip[len(strip) // 2][0].astype(float)
    flat = cv2.GaussianBlur(g, (0, 0), 1.0)
    assert 0.3 < np.std(g - flat) < 8.0


def test_water_is_nearly_featureless_for_a_mapper(water):
    """Waves move, glints and foam change: consecutive images over open water share no
    world-fixed features (thesis 6.1: mapping on water is not feasible)."""
    shots, calib, _ = water
    # Past the wreck and the people around it: open water only.
    # (30 m over the deck the mission starts from: 33 m over the water.)
    strip = [s for s in on_strip(shots, 33.25) if s[2]["camera_position_ned_m"][1] > 38.0]
    assert len(strip) >= 8, f"{len(strip)} images over water"
    confirmed = np.array([ransac_with_true_shift(a, b, calib)[1] for a, b in legs(strip)])
    print(f"water: true-shift inliers per pair median {np.median(confirmed):.0f} max {confirmed.max()}")
    assert confirmed.max() < 30


def test_the_mapper_leaves_open_water_out_and_says_so(sartwin, water, tmp_path):
    """`sartwin map` on the water strip: the images over open water match nothing and are
    left out of the map (named in its report), rather than pasted in unverified; only the
    take-off over the wreck's deck (which has texture) can be mapped, if anything."""
    shots, _, mcap = water
    over_water = [s for s in on_strip(shots, 33.25) if s[2]["camera_position_ned_m"][1] > 38.0]
    r = subprocess.run([sartwin, "map", str(mcap), "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=600)
    print(r.stdout[-1500:], r.stderr[-1500:])
    if r.returncode != 0:
        assert "mapping is not feasible" in r.stderr, r.stderr
        return
    report = json.loads((tmp_path / "map.json").read_text())["report"]
    assert len(report["unmatched_times_s"]) >= len(over_water), report
    assert report["mapped"] < report["images"] - len(over_water) + 1, report
