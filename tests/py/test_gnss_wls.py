"""The receiver's fix agrees with gnss-lib-py's weighted least squares on the same
observations, with gnss-lib-py's defaults (issue 3: same position to 1 cm; issue 14: the
recorded observables hold the signal transit time and the Earth's rotation, so a standard
tool needs no switch). Runs the urban canyon scenario, reads every GNSS epoch from the
MCAP file, corrects the pseudoranges as a receiver does (plus the broadcast satellite clock
offset, minus the broadcast ionosphere and troposphere models the epoch carries), weights
them as the receiver does (1 / sigma^2 of the 1-chip DLL noise at each satellite's C/N0)
and solves with gnss_lib_py.algorithms.snapshot.wls, which by default turns the satellite
positions (given at transmission) by the Earth's rotation during the transit. Solving the
same epochs without that rotation (sv_rx_time=True) lands tens of metres off: the Sagnac
term is in the data."""
import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
import pymap3d
from gnss_lib_py.algorithms.snapshot import wls
from mcap.reader import make_reader

CHIP_M = 299_792_458.0 / 1.023e6
REPO = Path(__file__).resolve().parents[2]


def code_sigma_m(cn0_dbhz, dll_bandwidth_hz=1.0, t=0.02):
    cn0 = 10 ** (cn0_dbhz / 10)
    return CHIP_M * math.sqrt(dll_bandwidth_hz / (2 * cn0) * (1 + 2 / (t * cn0)))


@pytest.mark.parametrize("galileo", [False, True])
def test_fix_matches_gnss_lib_py_wls_to_a_centimetre(sartwin, tmp_path, galileo):
    src = (REPO / "scenarios" / "urban_canyon.toml").read_text()
    assert "galileo = true" in src
    scenario = "urban_canyon"
    if not galileo:
        # The same flight with a GPS-only receiver.
        scenario = tmp_path / "urban_canyon_gps.toml"
        scenario.write_text(src.replace("galileo = true", "galileo = false"))
    out = tmp_path / "run"
    # Only the receiver's recorded observables are compared here. The scenario's own checks
    # (the copilot's filter among other things) were written for the GPS + Galileo flight;
    # the GPS-only one may fail them (exit 1: its roll/pitch RMSE is 1.3 deg against the
    # 1 deg check) and still record every epoch. Exit 2 (an error) fails this test.
    r = subprocess.run([sartwin, "run", str(scenario), "--out", str(out), "--no-plots"], capture_output=True)
    assert r.returncode in (0, 1), r.stderr.decode(errors="replace")
    assert galileo is False or r.returncode == 0, r.stdout.decode(errors="replace")
    lat0, lon0, h0 = 41.3870, 2.1700, 40.0
    start = np.array(pymap3d.geodetic2ecef(lat0, lon0, h0) + (0.0,)).reshape(4, 1)
    compared = worst = sagnac = clocks = 0
    systems = set()
    with open(out / "run.mcap", "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/gnss/raw"]):
            ep = json.loads(msg.data)
            obs = ep["observations"]
            systems.update(o["constellation"] for o in obs)
            if ep["fix"] is None:
                assert len(obs) < 4
                continue
            pos = np.array([o["sat_pos_ecef_m"] for o in obs])
            pr = np.array(
                [
                    [o["smoothed_pseudorange_m"] + o["sat_clock_bias_m"] - o["iono_model_m"] - o["tropo_model_m"]]
                    for o in obs
                ]
            )
            weights = np.array([[1.0 / code_sigma_m(o["cn0_dbhz"]) ** 2] for o in obs])
            est = wls(start.copy(), pos.copy(), pr, weights=weights, tol=1e-9, max_count=50)
            unrotated = wls(start.copy(), pos.copy(), pr, weights=weights, sv_rx_time=True, tol=1e-9, max_count=50)
            fix = ep["fix"]
            ours = np.array(pymap3d.geodetic2ecef(fix["lat_deg"], fix["lon_deg"], fix["alt_m"]))
            d = float(np.linalg.norm(est[:3, 0] - ours))
            worst = max(worst, d)
            sagnac = max(sagnac, float(np.linalg.norm(unrotated[:3, 0] - ours)))
            clocks = max(clocks, max(abs(o["sat_clock_bias_m"]) for o in obs))
            compared += 1
    print(
        f"compared {compared} epochs, largest difference {worst * 1000:.3f} mm; "
        f"without the Earth's rotation up to {sagnac:.1f} m off; satellite clocks up to {clocks / 1000:.1f} km"
    )
    assert sagnac > 10.0, f"the recorded positions need no Sagnac rotation? ({sagnac:.2} m)"
    assert compared > 100, f"only {compared} epochs with a fix"
    assert systems == ({"gps", "galileo"} if galileo else {"gps"}), systems
    assert worst < 0.01, f"largest disagreement with gnss-lib-py: {worst:.4f} m"
