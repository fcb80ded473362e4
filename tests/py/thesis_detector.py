"""The thesis's victim detector (5.1.2-5.1.3) written with OpenCV and numpy: the reference the
Rust pipeline (copilot/src/thermal) is compared with, and the OpenCV side of
`sartwin bench --detect`.

Same steps and parameters as the Rust code's docs give them:
- adaptive normalization (Eq. 5.4-5.5, delta floored at min_delta) in float32, rounded half to even and saturated, as
  OpenCV's convertTo does (numpy here: OpenCV has no adaptive mode);
- cv2.blur with a SmoothingFactor-sided box (BORDER_REFLECT_101);
- cv2.threshold(..., IntensityThreshold, 255, THRESH_BINARY);
- cv2.dilate with a (2 DilatingFactor + 1)-sided square;
- cv2.connectedComponentsWithStats, 8-connectivity; areas MinObjectSize..=MaxObjectSize;
  components touching the image's edge dropped (reject_border_blobs).

Run as a script: `python thesis_detector.py --bench IMAGE...` prints the time per stage (ms,
the best of the repetitions' means) as JSON on stdout.
"""
import json
import sys
import time

import cv2
import numpy as np

DEFAULTS = dict(contrast_booster=1.0, min_delta=100.0, smoothing_factor=3, intensity_threshold=200, dilating_factor=2,
                min_object_size=6, max_object_size=1500, reject_border_blobs=True)


def normalize(counts, contrast_booster=1.0, min_delta=0.0):
    lo, hi, mean = int(counts.min()), int(counts.max()), float(counts.mean())
    delta = max(min(abs(hi - mean), abs(lo - mean)) * contrast_booster, min_delta)
    if delta <= 0:
        return np.full(counts.shape, 128, np.uint8)
    alpha = 255.0 / (2.0 * delta)
    beta = -(mean - delta) * alpha
    v = counts.astype(np.float32) * np.float32(alpha) + np.float32(beta)
    return np.clip(np.rint(v), 0, 255).astype(np.uint8)


def stages(mono8, p):
    k, r = p["smoothing_factor"], p["dilating_factor"]
    smoothed = cv2.blur(mono8, (k, k)) if k > 1 else mono8
    _, binary = cv2.threshold(smoothed, p["intensity_threshold"], 255, cv2.THRESH_BINARY)
    dilated = cv2.dilate(binary, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) if r > 0 else binary
    return smoothed, binary, dilated


def detect(counts, **overrides):
    """Blobs as dicts: bbox [x, y, w, h], area, centroid [x, y]."""
    p = dict(DEFAULTS, **overrides)
    mono8 = normalize(counts, p["contrast_booster"], p["min_delta"])
    _, _, dilated = stages(mono8, p)
    n, _, st, cen = cv2.connectedComponentsWithStats(dilated, connectivity=8)
    out = []
    h, w = dilated.shape
    for i in range(1, n):
        area = int(st[i, cv2.CC_STAT_AREA])
        x, y, bw, bh = (int(v) for v in st[i, :4])
        if p["reject_border_blobs"] and (x == 0 or y == 0 or x + bw == w or y + bh == h):
            continue
        if p["min_object_size"] <= area <= p["max_object_size"]:
            out.append(dict(bbox=[int(v) for v in st[i, :4]], area=area, centroid=[float(c) for c in cen[i]]))
    return out


def bench(paths, repetitions=5):
    frames = [cv2.imread(str(f), cv2.IMREAD_UNCHANGED) for f in paths]
    frames = [f.astype(np.uint16) for f in frames if f is not None]
    p = DEFAULTS
    best = {}
    cv2.setNumThreads(1)
    for _ in range(repetitions):
        t = dict(normalize=0.0, smooth=0.0, threshold=0.0, dilate=0.0, label=0.0)
        for c in frames:
            t0 = time.perf_counter()
            m = normalize(c, p["contrast_booster"], p["min_delta"])
            t1 = time.perf_counter()
            s = cv2.blur(m, (p["smoothing_factor"],) * 2)
            t2 = time.perf_counter()
            _, b = cv2.threshold(s, p["intensity_threshold"], 255, cv2.THRESH_BINARY)
            t3 = time.perf_counter()
            r = p["dilating_factor"]
            d = cv2.dilate(b, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
            t4 = time.perf_counter()
            cv2.connectedComponentsWithStats(d, connectivity=8)
            t5 = time.perf_counter()
            for k, dt in zip(t, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
                t[k] += dt
        for k, v in t.items():
            ms = v * 1e3 / len(frames)
            best[k] = min(best.get(k, ms), ms)
    best["total"] = sum(best.values())
    best["frames"] = len(frames)
    best["opencv"] = cv2.__version__
    return best


if __name__ == "__main__":
    if len(sys.argv) < 3 or sys.argv[1] != "--bench":
        sys.exit("usage: thesis_detector.py --bench IMAGE...")
    print(json.dumps(bench(sys.argv[2:])))
