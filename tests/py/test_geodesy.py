"""Geodesy against pymap3d (issue 2): 1 mm over 20 km horizontally, 0.1 mm in height."""
import math
import random
import subprocess

import pymap3d


def test_ned_and_back_agree_with_pymap3d(sartwin):
    rng = random.Random(2026)
    rows = []
    for _ in range(500):
        lat0 = rng.uniform(-80, 80)
        lon0 = rng.uniform(-180, 180)
        h0 = rng.uniform(-100, 3000)
        # A point up to 20 km away and 2 km above or below.
        d = rng.uniform(0, 20_000)
        az = rng.uniform(0, 2 * math.pi)
        lat, lon, h = pymap3d.ned2geodetic(d * math.cos(az), d * math.sin(az), rng.uniform(-2000, 2000), lat0, lon0, h0)
        rows.append((lat0, lon0, h0, lat, lon, h))
    text = "\n".join(" ".join(f"{v:.12f}" for v in r) for r in rows) + "\n"
    out = subprocess.run([sartwin, "geo"], input=text, capture_output=True, text=True, check=True).stdout.split("\n")
    worst_h = worst_v = worst_back = 0.0
    for r, line in zip(rows, out):
        n, e, dd, blat, blon, bh = map(float, line.split())
        rn, re, rd = pymap3d.geodetic2ned(r[3], r[4], r[5], r[0], r[1], r[2])
        worst_h = max(worst_h, math.hypot(n - rn, e - re))
        worst_v = max(worst_v, abs(dd - rd))
        back_n, back_e, back_d = pymap3d.geodetic2ned(blat, blon, bh, r[3], r[4], r[5])
        worst_back = max(worst_back, math.sqrt(back_n**2 + back_e**2 + back_d**2))
    assert worst_h < 1e-3, f"horizontal disagreement {worst_h} m"
    assert worst_v < 1e-4, f"vertical disagreement {worst_v} m"
    assert worst_back < 1e-4, f"round trip error {worst_back} m"
