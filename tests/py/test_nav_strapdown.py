"""The copilot's strapdown mechanization against an independent one on the same increments.

A flight with an error-free IMU (tests/py/free_inertial.toml: a climb, turns and 8 m/s
legs) and the copilot's filter with nothing to aid it after alignment, so that its recorded
estimate (`/copilot/nav`) is the mechanization alone. This test integrates the recorded IMU
increments (`/imu`) from the first estimate's state with a plain numpy integrator written
here from the textbook's local-navigation-frame equations (Groves, Principles of GNSS,
Inertial, and Multisensor Integrated Navigation Systems, 2nd ed., 5.4-5.5: Earth rate,
transport rate, Coriolis, Somigliana normal gravity with height, two-sample coning and
sculling) and compares the two after 60 s of flight: position within 1 cm, attitude within
0.01 deg (the issue's bounds). It also checks that the two are not trivially equal to a
mechanization without the Earth terms (which drifts metres away), and that the result
follows the simulator's truth to within what the flight's 60 s allow.
"""
import json
import math
import pathlib
import subprocess

import numpy as np
from mcap.reader import make_reader
from scipy.spatial.transform import Rotation

HERE = pathlib.Path(__file__).resolve().parent
A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)
OMEGA = 7.2921151467e-5


def radii(lat):
    d = 1 - E2 * math.sin(lat) ** 2
    return A * (1 - E2) / d ** 1.5, A / math.sqrt(d)


def gravity(lat, h):
    s2 = math.sin(lat) ** 2
    g0 = 9.7803253359 * (1 + 0.00193185265241 * s2) / math.sqrt(1 - E2 * s2)
    m = 0.00344978650684
    return g0 * (1 - 2 / A * (1 + F + m - 2 * F * s2) * h + 3 * h * h / A ** 2)


def skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def rot(v):
    """The rotation matrix of a rotation vector (Rodrigues)."""
    return Rotation.from_rotvec(v).as_matrix()


def integrate(state, samples, prev, earth=True):
    """Groves' precision local-navigation-frame mechanization over `samples`."""
    lat, lon, h, v, C, bg, ba = state
    for s in samples:
        dt = s["dt_s"]
        dth = np.array(s["delta_theta_rad"]) - bg * dt
        dv = np.array(s["delta_v_mps"]) - ba * dt
        if prev is not None and abs(prev[2] - dt) < 0.01 * dt:
            alpha = dth + np.cross(prev[0], dth) / 12
            dvb = dv + np.cross(dth, dv) / 2 + (np.cross(prev[0], dv) + np.cross(prev[1], dth)) / 12
        else:
            alpha, dvb = dth, dv + np.cross(dth, dv) / 2
        prev = (dth, dv, dt)
        rn, re = radii(lat)
        w_ie = OMEGA * np.array([math.cos(lat), 0, -math.sin(lat)]) if earth else np.zeros(3)
        w_en = np.array([v[1] / (re + h), -v[0] / (rn + h), -v[1] * math.tan(lat) / (re + h)]) if earth else np.zeros(3)
        w_in = w_ie + w_en
        dvn = C @ dvb
        dvn = dvn - np.cross(w_in, dvn) * dt / 2
        v1 = v + dvn + (np.array([0, 0, gravity(lat, h)]) - np.cross(w_en + 2 * w_ie, v)) * dt
        h1 = h - dt / 2 * (v[2] + v1[2])
        lat1 = lat + dt / 2 * (v[0] / (rn + h) + v1[0] / (rn + h1))
        _, re1 = radii(lat1)
        lon1 = lon + dt / 2 * (v[1] / ((re + h) * math.cos(lat)) + v1[1] / ((re1 + h1) * math.cos(lat1)))
        C = rot(-w_in * dt) @ C @ rot(alpha)
        lat, lon, h, v = lat1, lon1, h1, v1
    return lat, lon, h, v, C


def enu_offset(lat0, lon0, h0, lat, lon, h):
    rn, re = radii(lat0)
    return np.array([(lat - lat0) * (rn + h0), (lon - lon0) * (re + h0) * math.cos(lat0), h0 - h])


def read(run):
    imu, nav = [], []
    with open(run / "run.mcap", "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(topics=["/imu", "/copilot/nav"]):
            (imu if ch.topic == "/imu" else nav).append(json.loads(msg.data))
    return imu, nav


def state_of(e):
    w, x, y, z = e["q_wxyz"]
    C = Rotation.from_quat([x, y, z, w]).as_matrix()
    return (math.radians(e["lat_deg"]), math.radians(e["lon_deg"]), e["alt_m"], np.array(e["v_ned_mps"]), C,
            np.array(e["gyro_bias_rad_s"]), np.array(e["accel_bias_mps2"]))


def test_the_mechanization_matches_a_textbook_integrator_on_the_same_increments(sartwin, tmp_path):
    run = tmp_path / "free"
    subprocess.run([sartwin, "run", str(HERE / "free_inertial.toml"), "--out", str(run), "--no-plots"], check=True,
                   capture_output=True)
    imu, nav = read(run)
    assert all(e["mode"] == "inertial" for e in nav), "nothing aids the filter"
    start = nav[0]
    t0 = start["time"]
    # The flight: take-off a second after alignment, then 60 s of climbing and turning.
    end = next(e for e in nav if e["time"] >= t0 + 62_000_000_000)
    by_time = {s["time"]: s for s in imu}
    last = by_time[t0]
    prev = (np.array(last["delta_theta_rad"]) - np.array(start["gyro_bias_rad_s"]) * last["dt_s"],
            np.array(last["delta_v_mps"]) - np.array(start["accel_bias_mps2"]) * last["dt_s"], last["dt_s"])
    samples = [s for s in imu if t0 < s["time"] <= end["time"]]
    speeds = [math.hypot(*e["v_ned_mps"][:2]) for e in nav if e["time"] <= end["time"]]
    assert max(speeds) > 7.0, "the flight manoeuvres"
    lat, lon, h, v, C = integrate(state_of(start), samples, prev)
    ref = state_of(end)
    dp = enu_offset(lat, lon, h, ref[0], ref[1], ref[2])
    att = np.degrees(np.linalg.norm(Rotation.from_matrix(C.T @ ref[4]).as_rotvec()))
    assert np.linalg.norm(dp) < 0.01, f"position differs by {dp} m"
    assert att < 0.01, f"attitude differs by {att} deg"
    assert np.linalg.norm(v - ref[3]) < 0.001
    # Without the Earth's rotation and the transport rate the same increments go metres
    # astray: the comparison above is sharp enough to see the terms.
    lat2, lon2, h2, _, _ = integrate(state_of(start), samples, prev, earth=False)
    assert np.linalg.norm(enu_offset(lat2, lon2, h2, ref[0], ref[1], ref[2])) > 0.5


def test_the_free_inertial_estimate_follows_the_truth_over_the_flight(sartwin, tmp_path):
    """End to end: the simulated IMU's increments integrated by the copilot follow the
    simulator's own trajectory. Besides the first fix's offset (removed here), what is
    left is the alignment's: the vehicle settles on its legs for the first half second,
    which the static window reads as a 4.6e-6 rad/s gyro bias, and that tilts the
    estimate by 0.004 deg a minute: 1.3 m after 60 s (cubic in time). A mechanization that
    mistreated the Earth's rotation would be tens of metres off."""
    run = tmp_path / "free"
    subprocess.run([sartwin, "run", str(HERE / "free_inertial.toml"), "--out", str(run), "--no-plots"], check=True,
                   capture_output=True)
    truth = np.loadtxt(run / "truth.tum")
    est = np.loadtxt(run / "estimate.tum")
    index = {round(t, 4): i for i, t in enumerate(truth[:, 0])}
    rows = [(e[0], e[1:4] - truth[index[round(e[0], 4)], 1:4]) for e in est if round(e[0], 4) in index]
    t0, e0 = rows[0]
    drift = [np.linalg.norm(e - e0) for t, e in rows if t <= t0 + 62.0]
    assert max(drift) < 2.0, f"the error grows by {max(drift):.2f} m over 60 s"
    att = [Rotation.from_quat(e[4:8]) * Rotation.from_quat(truth[index[round(e[0], 4)], 4:8]).inv()
           for e in est if round(e[0], 4) in index and e[0] <= t0 + 62.0]
    worst = max(np.degrees(np.linalg.norm(a.as_rotvec())) for a in att)
    assert worst < 0.05, f"attitude {worst} deg off the truth"
