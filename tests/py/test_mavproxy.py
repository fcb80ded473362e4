"""MAVProxy, a stock ground station, flies the vehicle over UDP (issue 2): it sees an
ArduCopter-like vehicle, fetches the parameters, uploads and downloads a mission, changes
mode, arms, runs the mission in AUTO and sees it land and disarm; then flies GUIDED
take-off and LAND by hand."""
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from conftest import free_udp_port

MISSION = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t41.4977\t2.1106\t150.0\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t8\t1
2\t0\t3\t16\t0\t0\t0\t0\t41.49788\t2.1106\t8\t1
3\t0\t3\t16\t0\t0\t0\t0\t41.49788\t2.11084\t8\t1
4\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1
"""


def mavproxy():
    exe = Path(sys.executable).parent / "mavproxy.py"
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")


def drive(port, steps, tmp_path, timeout):
    """Feeds MAVProxy's prompt one command per (delay, command) step; returns its output."""
    proc = subprocess.Popen([sys.executable, mavproxy(), f"--master=udp:127.0.0.1:{port}", "--nowait", f"--state-basedir={tmp_path}"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for delay, cmd in steps:
            time.sleep(delay)
            proc.stdin.write(cmd + "\n")
            proc.stdin.flush()
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


def test_mavproxy_uploads_and_flies_a_mission_and_flies_guided(sartwin, tmp_path):
    assert mavproxy(), "mavproxy.py is not installed in the test environment"
    (tmp_path / "mission.txt").write_text(MISSION)
    port = free_udp_port()
    sim = subprocess.Popen([sartwin, "run", "gcs_sandbox", "--realtime", "--speed", "3", "--gcs", f"udp:127.0.0.1:{port}",
                            "--out", str(tmp_path / "run"), "--no-plots"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out = drive(port, [
            (6, f"wp load {tmp_path / 'mission.txt'}"),
            (3, "wp list"),
            (3, "mode guided"),
            (1, "arm throttle"),
            (2, "mode auto"),
            (22, "mode guided"),
            (1, "arm throttle"),
            (2, "takeoff 6"),
            (8, "mode land"),
            (10, "exit"),
        ], tmp_path, timeout=30)
    finally:
        sim.terminate()
        sim.communicate(timeout=20)
    assert "Detected vehicle 1:1" in out, out
    assert re.search(r"Received \d+ parameters", out), out
    assert "Got MISSION_ACK: TYPE_MISSION: ACCEPTED" in out, out
    assert "Saved 5 waypoints" in out, out          # the download after `wp list`
    assert "Mode AUTO" in out and "Mode GUIDED" in out and "Mode LAND" in out, out
    for n in (2, 3, 4):
        assert f"waypoint {n}" in out, out
    assert len(re.findall(r"^ARMED$", out, re.M)) >= 2, out
    assert len(re.findall(r"^DISARMED$", out, re.M)) >= 2, out
    assert "Takeoff complete" in out, out
