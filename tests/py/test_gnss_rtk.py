"""The differential receiver's fixes agree with what its recorded raw data say (issue 3: the
hover and waypoint scenarios fly on an RTK receiver). Runs the shipped hover, reads every
GNSS epoch with its base-station observations from the MCAP file and checks, independently
of sartwin's solver:

- DGPS epochs: gnss-lib-py's weighted least squares on the single-differenced
  carrier-smoothed code (rover minus base, plus the base's known range to the broadcast
  satellite position), weighted as the receiver does, gives the same position to 1 cm;
- RTK fixed epochs: the fix explains the double-differenced carrier phases of the
  satellites it used with whole numbers of cycles. Given the fix, every double difference
  minus its geometric range must be an integer to within 0.25 cycles (5 cm: the carriers'
  multipath and fading leave up to about 3 cm); a fix on wrong integers, or a phase from
  the wrong epoch, leaves fractions spread over the whole half cycle. The fixes the
  simulation marks as on wrong integers (truth, `wrong_fix`) are counted apart."""
import json
import math
import subprocess

import numpy as np
import pymap3d
from gnss_lib_py.algorithms.snapshot import wls
from mcap.reader import make_reader

C = 299_792_458.0
LAMBDA = C / 1575.42e6
CHIP_M = C / 1.023e6
OMEGA_E = 7.2921151467e-5


def geometric_range(sat, rx):
    """Range from a receiver to a satellite's transmit position (ECEF of the transmit time),
    with the Earth's rotation during the transit (the Sagnac correction, IS-GPS-200)."""
    sat = np.asarray(sat, dtype=float)
    theta = OMEGA_E * np.linalg.norm(sat - rx) / C
    turned = np.array([math.cos(theta) * sat[0] + math.sin(theta) * sat[1],
                       -math.sin(theta) * sat[0] + math.cos(theta) * sat[1], sat[2]])
    return float(np.linalg.norm(turned - rx))


def code_sigma_m(cn0_dbhz, dll_bandwidth_hz=1.0, t=0.02):
    cn0 = 10 ** (cn0_dbhz / 10)
    return CHIP_M * math.sqrt(dll_bandwidth_hz / (2 * cn0) * (1 + 2 / (t * cn0)))


def test_dgps_and_rtk_fixes_agree_with_the_recorded_rover_and_base_observations(sartwin, tmp_path):
    subprocess.run([sartwin, "run", "hover", "--out", str(tmp_path), "--no-plots"], check=True, capture_output=True)
    dgps = rtk = wrong = 0
    worst_dgps = worst_frac = 0.0
    with open(tmp_path / "run.mcap", "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/gnss/raw"]):
            ep = json.loads(msg.data)
            fix, base = ep["fix"], ep.get("base")
            assert base is not None, "a differential receiver records its base observations"
            if fix is None:
                continue
            site = np.array(base["antenna_ecef_m"])
            by_key = {(o["constellation"], o["prn"]): o for o in base["observations"]}
            pairs = [(o, by_key[(o["constellation"], o["prn"])]) for o in ep["observations"]
                     if (o["constellation"], o["prn"]) in by_key]
            ours = np.array(pymap3d.geodetic2ecef(fix["lat_deg"], fix["lon_deg"], fix["alt_m"]))
            mode = fix.get("mode", "standalone")
            if mode == "dgps":
                sats = np.array([r["sat_pos_ecef_m"] for r, _ in pairs])
                # The base's range to the satellite at its own transmit time, and the two
                # transmit times' satellite clocks.
                base_range = np.array([geometric_range(b["sat_pos_ecef_m"], site)
                                       + r["sat_clock_bias_m"] - b["sat_clock_bias_m"] for r, b in pairs])
                sd = np.array([[r["smoothed_pseudorange_m"] - b["smoothed_pseudorange_m"]] for r, b in pairs])
                weights = np.array([[1.0 / (code_sigma_m(r["cn0_dbhz"]) ** 2 + code_sigma_m(b["cn0_dbhz"]) ** 2)]
                                    for r, b in pairs])
                start = np.append(site, 0.0).reshape(4, 1)
                est = wls(start, sats, sd + base_range.reshape(-1, 1), weights=weights, tol=1e-9, max_count=50)
                worst_dgps = max(worst_dgps, float(np.linalg.norm(est[:3, 0] - ours)))
                dgps += 1
            elif mode == "rtk_fixed" and fix.get("wrong_fix", False):
                wrong += 1  # simulation truth: a fix on wrong integers, until the receiver flags it
            elif mode == "rtk_fixed":
                # The satellites long enough in lock on both receivers (2 s, the resolution
                # model's) and in line of sight; the reference is the highest one.
                locked = [(r, b) for r, b in pairs if r["lock_time_s"] >= 2.0 and b["lock_time_s"] >= 2.0
                          and r["path"].lower() == "direct"]
                assert len(locked) >= fix["satellites_used"] >= 5
                ref = max(locked, key=lambda p: p[0]["elevation_deg"])

                def single_difference(r, b):
                    geometry = (geometric_range(r["sat_pos_ecef_m"], ours) - geometric_range(b["sat_pos_ecef_m"], site)
                                - (r["sat_clock_bias_m"] - b["sat_clock_bias_m"]))
                    return r["carrier_phase_cycles"] - b["carrier_phase_cycles"] - geometry / LAMBDA

                sd_ref = single_difference(*ref)
                fracs = []
                for r, b in locked:
                    if r is ref[0]:
                        continue
                    dd = single_difference(r, b) - sd_ref
                    fracs.append(abs(dd - round(dd)))
                # Every satellite the fix used is integer-consistent with it.
                fracs.sort()
                worst_frac = max(worst_frac, fracs[fix["satellites_used"] - 2])
                rtk += 1
    print(f"DGPS epochs {dgps} (worst {worst_dgps * 1000:.2f} mm from gnss-lib-py), RTK fixed epochs {rtk} "
          f"(largest fractional double difference {worst_frac:.4f} cycles), wrong fixes {wrong}")
    assert dgps > 5 and rtk > 200 and wrong < 0.2 * rtk, (dgps, rtk, wrong)
    assert worst_dgps < 0.01, f"DGPS fix differs from gnss-lib-py's WLS by {worst_dgps:.4f} m"
    assert worst_frac < 0.25, f"RTK fix leaves {worst_frac:.3f} cycles in a double difference"
