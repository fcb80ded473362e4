"""`sartwin dataset` output checked with independent readers: pycocotools loads the COCO
files and COCOeval scores the ground truth against itself as detections (AP 1.0 means
every box, image id and category is consistent); the YOLO labels round-trip to the COCO
boxes; OpenCV-free PNG checks use numpy on the raw bytes via the png signature and sizes
pycocotools does not need."""
import json
import pathlib
import struct
import subprocess
import zlib

import numpy as np
import pytest
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval


def read_png(path):
    """Minimal PNG reader for the grayscale 8/16-bit images we write (filter types 0-4)."""
    data = pathlib.Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, ihdr = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    width, height, depth, color = ihdr[0], ihdr[1], ihdr[2], ihdr[3]
    assert color in (0, 2)
    channels = 1 if color == 0 else 3
    bpp = channels * depth // 8
    raw = zlib.decompress(idat)
    stride = width * bpp
    out = np.zeros((height, stride), dtype=np.int32)
    prev = np.zeros(stride, dtype=np.int32)
    for y in range(height):
        f = raw[y * (stride + 1)]
        line = np.frombuffer(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)], dtype=np.uint8).astype(np.int32)
        cur = np.zeros(stride, dtype=np.int32)
        for x in range(stride):
            a = cur[x - bpp] if x >= bpp else 0
            b = prev[x]
            c = prev[x - bpp] if x >= bpp else 0
            if f == 0:
                p = 0
            elif f == 1:
                p = a
            elif f == 2:
                p = b
            elif f == 3:
                p = (a + b) // 2
            else:
                pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            cur[x] = (line[x] + p) & 0xFF
        out[y] = cur
        prev = cur
    if depth == 16:
        px = out.reshape(height, width * channels, 2)
        return (px[:, :, 0] << 8 | px[:, :, 1]).reshape(height, width, channels)
    return out.reshape(height, width, channels)


@pytest.fixture(scope="module")
def dataset(sartwin, tmp_path_factory):
    out = tmp_path_factory.mktemp("dataset")
    r = subprocess.run(
        [sartwin, "dataset", "shipwreck", "--out", str(out), "--frames", "10", "--seed", "5", "--split", "0.6",
         "--masks"],
        capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return out


def test_coco_loads_and_cocoeval_scores_ground_truth_perfectly(dataset):
    for split in ("train", "val"):
        gt = COCO(str(dataset / "annotations" / f"instances_{split}.json"))
        assert gt.loadCats(1)[0]["name"] == "person"
        imgs = gt.loadImgs(gt.getImgIds())
        assert imgs and all(i["width"] == 640 and i["height"] == 512 for i in imgs)
        for img in imgs:
            assert (dataset / "images" / split / img["file_name"]).exists()
        anns = gt.loadAnns(gt.getAnnIds())
        assert anns, f"no boxes in {split}"
        for a in anns:
            assert a["iscrowd"] == 0 and a["area"] > 0 and a["bbox"][2] > 0 and a["bbox"][3] > 0
        dets = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 1.0}
                for a in anns]
        ev = COCOeval(gt, gt.loadRes(dets), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
        assert ev.stats[1] > 0.99, f"AP50 of ground truth on itself: {ev.stats[1]}"


def test_splits_never_share_a_scenario_seed(dataset):
    seeds = {"train": set(), "val": set()}
    for line in (dataset / "metadata.jsonl").read_text().splitlines():
        m = json.loads(line)
        seeds[m["split"]].add(m["scenario_seed"])
        assert 0.0 <= m["ambient_c"] <= 35.0 and 10.0 <= m["altitude_above_target_m"] <= 60.0
    assert seeds["train"] and seeds["val"]
    assert not seeds["train"] & seeds["val"]


def test_yolo_labels_round_trip_to_the_coco_boxes(dataset):
    yaml = (dataset / "data.yaml").read_text()
    assert "train: images/train" in yaml and "0: person" in yaml
    gt = COCO(str(dataset / "annotations" / "instances_train.json"))
    for img in gt.loadImgs(gt.getImgIds()):
        stem = pathlib.Path(img["file_name"]).stem
        lines = (dataset / "labels" / "train" / f"{stem}.txt").read_text().splitlines()
        anns = gt.loadAnns(gt.getAnnIds(imgIds=[img["id"]]))
        assert len(lines) == len(anns)
        for line, a in zip(lines, anns):
            cls, xc, yc, w, h = line.split()
            assert int(cls) == a["category_id"] - 1
            x = (float(xc) - float(w) / 2) * 640
            y = (float(yc) - float(h) / 2) * 512
            for got, want in zip((x, y, float(w) * 640, float(h) * 512), a["bbox"]):
                assert abs(got - want) < 0.01


def test_raw_frames_are_14_bit_and_masks_match_the_boxes(dataset):
    gt = COCO(str(dataset / "annotations" / "instances_train.json"))
    img = gt.loadImgs(gt.getImgIds())[0]
    raw = read_png(dataset / "raw16" / "train" / img["file_name"])[:, :, 0]
    assert raw.shape == (512, 640) and raw.max() <= 16383 and raw.min() > 0
    assert raw.std() > 1.0
    mask = read_png(dataset / "masks" / "train" / img["file_name"])[:, :, 0]
    meta = [json.loads(l) for l in (dataset / "metadata.jsonl").read_text().splitlines()]
    objects = next(m for m in meta if m["image_id"] == img["id"])["objects"]
    for o in objects:
        ys, xs = np.nonzero(mask == o["instance"])
        assert len(xs) == o["visible_px"]
        if len(xs):
            assert o["bbox_px"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
