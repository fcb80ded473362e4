"""Synthetic thermal data of the kind detectors train on, against real frames of that kind.

`sartwin dataset campus` (scenarios/campus.toml: streets, parking with cars, trees, lamp
posts, buildings, people; a DJI Zenmuse XT2-like camera with the 25 mm lens at 60-130 m and
30-90 deg pitch) against the HIT-UAV sample in ../shared/data/hit_uav_train_sample (the same
camera, altitudes and pitches; its file names carry altitude and pitch). Every number is
computed the same way on both sets (helpers below), and printed.

Measured (seed 3, 40 frames; with sun shadows, sky reflections, people's structure and
groups, cyclists, cars as actors): person contrast 17.4 DN against 16.4 real; no saturated
person box in either; flat-background noise 2.22 DN against 1.68 real, lag-1
autocorrelation 0.68 against 0.76 real; edge sigma 0.77 px against 0.89; labelled person
boxes 15.8 / 12.0 px against 18.3 / 13.8 px at 55-90 / 95-135 m (15.5 / 12.0 with box
crowns on the trees, before they were round; 17.3 / 13.2 before the
cars were actors: a draw, not the cars; the cars draw no jitter, so every later draw of
the seed differs, and the same scenes without their cars gave the same as with them).

And the thesis's detector with one parameter set scores within 20 % F1 on both sets (see
its test for how differently it gets there)."""
import json
import pathlib
import re
import subprocess
import tomllib

import cv2
import numpy as np
import pytest

from test_thermal_realism import edge_sigmas

HERE = pathlib.Path(__file__).resolve().parent
REAL = HERE.parents[2] / "shared" / "data" / "hit_uav_train_sample"
BOX = re.compile(r"<name>(\w+)</name>.*?<xmin>(\d+)</xmin>\s*<ymin>(\d+)</ymin>\s*<xmax>(\d+)</xmax>\s*<ymax>(\d+)</ymax>",
                 re.S)


def real_frames():
    """[(image, person boxes x0 y0 x1 y1, altitude m)] of the real sample."""
    assert REAL.is_dir(), f"{REAL} missing: the shared data folder should sit beside the repository"
    out = []
    for xml in sorted(REAL.glob("*.xml")):
        boxes = [(int(a), int(c), int(b) + 1, int(d) + 1) for n, a, c, b, d in BOX.findall(xml.read_text())
                 if n == "Person"]
        out.append((cv2.imread(str(xml.with_suffix(".jpg")), cv2.IMREAD_GRAYSCALE), boxes,
                    float(xml.stem.split("_")[1])))
    return out


@pytest.fixture(scope="module")
def campus(sartwin, tmp_path_factory):
    out = tmp_path_factory.mktemp("campus")
    r = subprocess.run([sartwin, "dataset", "campus", "--out", str(out), "--frames", "40", "--seed", "3"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    coco = json.loads((out / "annotations" / "instances_train.json").read_text())
    meta = {m["file_name"]: m for m in map(json.loads, (out / "metadata.jsonl").read_text().splitlines())}
    files = {i["id"]: i["file_name"] for i in coco["images"]}
    boxes = {i: [] for i in files}
    for a in coco["annotations"]:
        if a["category_id"] == 1:
            x, y, w, h = a["bbox"]
            boxes[a["image_id"]].append((x, y, x + w, y + h))
    frames = [(cv2.imread(str(out / "images" / "train" / files[i]), cv2.IMREAD_GRAYSCALE), b,
               -meta[files[i]]["camera_position_ned_m"][2]) for i, b in boxes.items()]
    return frames, meta, out


def contrast(img, box, ring=6):
    """Box mean minus the mean of a ring around it (8-bit levels)."""
    x0, y0, x1, y1 = box
    h, w = img.shape
    inner = img[y0:y1, x0:x1].astype(float)
    outer = img[max(0, y0 - ring):min(h, y1 + ring), max(0, x0 - ring):min(w, x1 + ring)].astype(float)
    n = outer.size - inner.size
    return inner.mean() - (outer.sum() - inner.sum()) / n if inner.size and n > 0 else None


def flat_patches(img, boxes, p=16):
    """(sd, lag-1 autocorrelation) of the flattest fifth of the 16 x 16 patches away from
    people, each after removing its best plane."""
    h, w = img.shape
    near = np.zeros_like(img, bool)
    for x0, y0, x1, y1 in boxes:
        near[max(0, y0 - 8):y1 + 8, max(0, x0 - 8):x1 + 8] = True
    yy, xx = np.mgrid[0:p, 0:p]
    a = np.c_[xx.ravel(), yy.ravel(), np.ones(p * p)]
    out = []
    for y in range(0, h - p, p):
        for x in range(0, w - p, p):
            if near[y:y + p, x:x + p].any():
                continue
            q = img[y:y + p, x:x + p].astype(float).ravel()
            r = (q - a @ np.linalg.lstsq(a, q, rcond=None)[0]).reshape(p, p)
            if r.std() > 0:
                out.append((r.std(), (r[:, 1:] * r[:, :-1]).mean() / r.var()))
    out = np.array(out)
    return out[np.argsort(out[:, 0])][:max(1, len(out) // 5)]


def people(frames):
    contrasts, saturated = [], []
    for img, boxes, _ in frames:
        for b in boxes:
            c = contrast(img, b)
            if c is not None:
                contrasts.append(c)
            x0, y0, x1, y1 = b
            saturated.append((img[y0:y1, x0:x1] >= 255).mean() > 0.1)
    return np.array(contrasts), np.array(saturated)


def test_people_stand_out_of_the_background_as_much_as_real_ones(campus):
    real_c, real_sat = people(real_frames())
    syn_c, syn_sat = people(campus[0])
    assert len(real_c) > 50 and len(syn_c) > 50, (len(real_c), len(syn_c))
    print(f"person contrast: real {np.median(real_c):.1f} DN, synthetic {np.median(syn_c):.1f} DN; "
          f"saturated boxes: real {real_sat.mean():.1%}, synthetic {syn_sat.mean():.1%}")
    assert abs(np.median(syn_c) / np.median(real_c) - 1) < 0.3
    assert syn_sat.mean() <= 0.05


def test_the_background_is_smooth_and_quiet_like_a_real_agc_frame(campus):
    real = np.vstack([flat_patches(img, b) for img, b, _ in real_frames()])
    syn = np.vstack([flat_patches(img, b) for img, b, _ in campus[0]])
    (rs, ra), (ss, sa) = np.median(real, axis=0), np.median(syn, axis=0)
    print(f"flat background: real {rs:.2f} DN lag-1 {ra:.2f}; synthetic {ss:.2f} DN lag-1 {sa:.2f}")
    assert 0.5 < ss / rs < 2.0, "the AGC does not stretch the noise into grain"
    assert sa > 0.5, "the background's variation is the scene's (smooth), not white noise"


def test_edges_are_as_soft_as_real_ones(campus):
    real = [s for img, _, _ in real_frames() for s in edge_sigmas(img)]
    syn = [s for img, _, _ in campus[0] for s in edge_sigmas(img)]
    r, s = np.median(real), np.median(syn)
    print(f"edge sigma: real {r:.2f} px, synthetic {s:.2f} px")
    assert 0.8 < s / r < 1.25


def test_person_boxes_follow_the_camera_model_and_the_real_labels(campus):
    frames, meta, _ = campus
    # The tight boxes (the id pass, in metadata.jsonl): the pinhole's 1 / range.
    sizes, ranges = [], []
    for m in meta.values():
        for o in m["objects"]:
            if o["class"] == "person" and o["visible"] and o["bbox_px"] and o["visible_px"] >= 12:
                sizes.append(np.sqrt(o["bbox_px"][2] * o["bbox_px"][3]))
                ranges.append(o["range_m"])
    slope = np.polyfit(np.log(ranges), np.log(sizes), 1)[0]
    print(f"tight person boxes: size ~ range^{slope:.2f} over {len(sizes)} people")
    assert -1.35 < slope < -0.65
    # The labelled boxes per altitude band, against the real labels at the same altitudes.
    real = real_frames()
    for lo, hi in ((55, 90), (95, 135)):
        r = [np.sqrt((b[2] - b[0]) * (b[3] - b[1])) for _, bs, alt in real if lo <= alt <= hi for b in bs]
        s = [np.sqrt((b[2] - b[0]) * (b[3] - b[1])) for _, bs, alt in frames if lo <= alt <= hi for b in bs]
        assert len(r) > 10 and len(s) > 10, (lo, hi, len(r), len(s))
        ratio = np.median(s) / np.median(r)
        print(f"{lo}-{hi} m: labelled person boxes real {np.median(r):.1f} px, synthetic {np.median(s):.1f} px")
        assert 0.6 < ratio < 1.5


def test_cars_are_labelled_as_big_as_the_camera_model_makes_them(sartwin, tmp_path):
    """The campus's cars are labelled `car` (HIT-UAV's class; the real sample, a sports
    ground, has none, so this is against the camera model only): in near-nadir frames (the
    campus with its pitch drawn from 80-90 deg, 30 frames) a whole car's tight box is its
    4.4 m length through the XT2's focal length at its range, or a little more (its yaw,
    its height), unless something hides part of it. Measured when written: 81 cars boxed,
    41 of them whole, 1.04-1.13 times (median 1.08)."""
    toml = (HERE.parents[1] / "scenarios" / "campus.toml").read_text()
    assert "pitch_down_deg = [30.0, 90.0]" in toml
    nadir = tmp_path / "campus_nadir.toml"
    nadir.write_text(toml.replace("pitch_down_deg = [30.0, 90.0]", "pitch_down_deg = [80.0, 90.0]"))
    out = tmp_path / "data"
    r = subprocess.run([sartwin, "dataset", str(nadir), "--out", str(out), "--frames", "30", "--seed", "3"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    meta = [json.loads(line) for line in (out / "metadata.jsonl").read_text().splitlines()]
    k = tomllib.loads((HERE.parents[1] / "assets" / "calibration" / "zenmuse_xt2_25mm.toml").read_text())["k"]
    labelled = sum(o["class"] == "car" and o["bbox_px"] is not None for m in meta for o in m["objects"])
    ratios = []
    for m in meta:
        for o in m["objects"]:
            if o["class"] != "car" or not o["bbox_px"]:
                continue
            x, y, w, h = o["bbox_px"]
            if x <= 0 or y <= 0 or x + w >= 640 or y + h >= 512 or o["visible_px"] < 0.5 * w * h:
                continue
            ratios.append(max(w, h) / (k[0][0] * 4.4 / o["range_m"]))
    print(f"cars: {labelled} boxed; {len(ratios)} whole, long side / (f 4.4 m / range) "
          f"{min(ratios, default=0):.2f}-{max(ratios, default=0):.2f}, median {np.median(ratios):.2f}, "
          f"{np.mean([0.95 < r < 1.2 for r in ratios]):.0%} within 0.95-1.2")
    assert labelled > 50 and len(ratios) >= 20
    assert 0.95 < np.median(ratios) < 1.2, ratios
    assert np.mean([0.95 < r < 1.2 for r in ratios]) >= 0.75, ratios


def detector_counts(sartwin, out, *inputs_and_labels):
    """TP, FP, FN of persons ("either" rule: IoU >= 0.3 or the centroid in the box) of
    `sartwin detect` with the HIT-UAV parameter set, pooled over (images, labels) pairs
    (labels None: the VOC files beside the images)."""
    params = HERE.parents[1] / "assets" / "thermal" / "detector_hit_uav.toml"
    tp = fp = fn = 0
    for i, (images, labels) in enumerate(inputs_and_labels):
        args = [sartwin, "detect", str(images), "--params", str(params), "--no-annotate", "--out", str(out / str(i))]
        if labels is not None:
            args += ["--labels", str(labels)]
        r = subprocess.run(args, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        s = json.loads((out / str(i) / "detect.json").read_text())["scores"]["either"]
        tp, fp, fn = tp + s["true_positives"], fp + s["false_positives"], fn + s["false_negatives"]
    return tp, fp, fn


def scores(tp, fp, fn):
    p, r = tp / max(tp + fp, 1), tp / max(tp + fn, 1)
    return p, r, 2 * p * r / max(p + r, 1e-9)


def test_the_thesis_detector_scores_as_it_does_on_the_real_sample(sartwin, tmp_path):
    """Issue 14's target: the same classical detector (the thesis's pipeline with one
    parameter set, assets/thermal/detector_hit_uav.toml, which was chosen on the real
    sample) scores within 20 % F1 between the synthetic land dataset and the real frames.
    400 synthetic frames (seed 7, train and val pooled) against the 12 real ones.

    Measured when written: real F1 0.385 (precision 0.58, recall 0.29; 90 persons, no
    detection at all in its 6 day frames); synthetic 0.409 (precision 0.32, recall 0.57;
    2,153 persons): within 20 %, but not for the same reasons. Synthetic people are found
    more often (the real day frames' people sit among sun-warmed surfaces as hot as they
    are) and the synthetic frames hold more false hot spots: of their 2,626 false
    positives, 373 on warm car hoods (the real sample, a sports ground, has no car) and 193
    on cyclists (the real sample's riders draw 16 of its 19), most of the rest on sunlit or
    heat-holding asphalt. Before the cyclists: 0.456. With the cars as actors (labelled
    `car`, their hoods on them rather than engines placed beside the old boxes): 0.422
    (precision 0.33, recall 0.59; 2,153 persons); with round tree crowns 0.436 (0.34, 0.59;
    2,158 persons); the breakdown above is from before. Other seeds of 100 frames scatter
    from 0.18 to 0.51: the figure needs hundreds of frames."""
    data = tmp_path / "campus"
    r = subprocess.run([sartwin, "dataset", "campus", "--out", str(data), "--frames", "400", "--seed", "7"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    syn = detector_counts(sartwin, tmp_path / "syn",
                          *[(data / "images" / s, data / "annotations" / f"instances_{s}.json") for s in ("train", "val")])
    real = detector_counts(sartwin, tmp_path / "real", (REAL, None))
    (sp, sr, sf), (rp, rr, rf) = scores(*syn), scores(*real)
    print(f"thesis detector, HIT-UAV parameters: real F1 {rf:.3f} (P {rp:.2f} R {rr:.2f}, {real[0] + real[2]} persons); "
          f"synthetic F1 {sf:.3f} (P {sp:.2f} R {sr:.2f}, {syn[0] + syn[2]} persons)")
    assert real[0] + real[2] == 90 and syn[0] + syn[2] > 1000
    assert abs(sf / rf - 1) <= 0.2, f"F1 synthetic {sf:.3f} against real {rf:.3f}"
