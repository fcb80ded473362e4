"""The copilot's victim detector against an OpenCV implementation of the same pipeline
(thesis 5.1.2-5.1.3, thesis_detector.py) on real aerial thermal frames no simulator made
(../shared/data/hit_uav_train_sample): same parameters, same detections within a pixel (on the frames decoded once, see as_png).
And `sartwin detect`'s COCO files load in pycocotools, its ground truth being the VOC
labels."""
import json
import pathlib
import subprocess

import cv2
import numpy as np
from pycocotools.coco import COCO

import thesis_detector

HERE = pathlib.Path(__file__).resolve().parent
REAL = HERE.parents[2] / "shared" / "data" / "hit_uav_train_sample"


def run_detect(sartwin, out, *args, source=REAL):
    return subprocess.run([sartwin, "detect", str(source), "--out", str(out), "--no-annotate", *args],
                          capture_output=True, text=True, timeout=300)


def as_png(tmp_path):
    """The sample decoded once by OpenCV and stored losslessly: JPEG decoders differ by a grey
    level here and there (the IDCT is not specified to the bit), which would move blob edges
    by a pixel for reasons that are not the pipeline's."""
    d = tmp_path / "png"
    d.mkdir()
    for jpg in sorted(REAL.glob("*.jpg")):
        cv2.imwrite(str(d / (jpg.stem + ".png")), cv2.imread(str(jpg), cv2.IMREAD_UNCHANGED))
        (d / (jpg.stem + ".xml")).write_text(jpg.with_suffix(".xml").read_text())
    return d


def match(ours, ref):
    """One-to-one pairs whose boxes' edges and centroids agree within a pixel."""
    left = list(ref)
    pairs = 0
    for d in ours:
        for i, r in enumerate(left):
            box_ok = all(abs(a - b) <= 1 for a, b in zip(d["bbox"], r["bbox"]))
            if box_ok and abs(d["area"] - r["area"]) <= max(2, 0.1 * r["area"]):
                pairs += 1
                del left[i]
                break
    return pairs


def per_image(detections):
    by = {}
    for d in detections:
        by.setdefault(d["image_id"], []).append(d)
    return by


def test_same_detections_as_opencv_on_real_frames(sartwin, tmp_path):
    assert REAL.is_dir(), f"{REAL} missing: the shared data folder should sit beside the repository"
    source = as_png(tmp_path)
    for params in ([], ["--set", "detector.intensity_threshold=230", "--set", "detector.dilating_factor=2",
                        "--set", "detector.smoothing_factor=5"]):
        out = tmp_path / f"run{len(params)}"
        r = run_detect(sartwin, out, *params, source=source)
        assert r.returncode == 0, r.stderr + r.stdout
        summary = json.loads((out / "detect.json").read_text())
        ours = per_image(json.loads((out / "detections.json").read_text()))
        p = summary["params"]
        overrides = dict(contrast_booster=p["normalization"]["contrast_booster"],
                         min_delta=p["normalization"]["min_delta"], **{
            k: p["detector"][k] for k in ("smoothing_factor", "intensity_threshold", "dilating_factor",
                                          "min_object_size", "max_object_size", "reject_border_blobs")})
        total = matched = ref_total = 0
        for img in summary["per_image"]:
            counts = cv2.imread(str(source / img["name"]), cv2.IMREAD_UNCHANGED).astype(np.uint16)
            ref = thesis_detector.detect(counts, **overrides)
            mine = ours.get(img["id"], [])
            assert len(mine) == img["detections"]
            total += len(mine)
            ref_total += len(ref)
            matched += match(mine, ref)
        print(f"{params or 'defaults'}: {total} detections, OpenCV {ref_total}, {matched} within a pixel")
        assert total > 20, "the comparison needs detections to compare"
        assert total == ref_total and matched == total, (total, ref_total, matched)


def test_the_coco_files_load_in_pycocotools(sartwin, tmp_path):
    r = run_detect(sartwin, tmp_path)
    assert r.returncode == 0, r.stderr + r.stdout
    gt = COCO(str(tmp_path / "ground_truth.json"))
    persons = gt.getAnnIds(catIds=[1])
    labelled = sum(len(re_persons(x)) for x in sorted(REAL.glob("*.xml")))
    assert len(persons) == labelled
    dt = gt.loadRes(str(tmp_path / "detections.json"))
    assert len(dt.getAnnIds()) == json.loads((tmp_path / "detect.json").read_text())["detections"]
    # The headline figure printed is the summary's.
    summary = json.loads((tmp_path / "detect.json").read_text())
    either = summary["scores"]["either"]
    assert either["true_positives"] + either["false_negatives"] == labelled
    assert f"{either['f1']:.3f}" in r.stdout


def re_persons(xml):
    text = xml.read_text()
    return [o for o in text.split("<object>")[1:] if "<name>Person</name>" in o]
