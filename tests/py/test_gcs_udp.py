"""A stock pymavlink ground station flies the vehicle over UDP (issue 2), and lists and sets
the copilot's parameters through the autopilot.

Starts `sartwin run gcs_sandbox --realtime --speed 3 --gcs udp:127.0.0.1:PORT`, then, as a
GCS would: reads HEARTBEAT, lists parameters, uploads a 4-item mission, arms, starts it and
waits for MISSION_ITEM_REACHED of every item. The signed variant first checks that an
unsigned arm command is refused.
"""
import os
import subprocess
import time

import pytest

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from conftest import free_udp_port  # noqa: E402

KEY_HEX = "8f" * 32


def start(sartwin, port, tmp_path, key=None):
    cmd = [sartwin, "run", "gcs_sandbox", "--realtime", "--speed", "3", "--gcs", f"udp:127.0.0.1:{port}", "--out", str(tmp_path), "--no-plots"]
    if key:
        cmd += ["--sign-key", key]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def recv(mav, kind, timeout, cond=lambda m: True):
    end = time.time() + timeout
    while time.time() < end:
        m = mav.recv_match(type=kind, blocking=True, timeout=0.5)
        if m is not None and cond(m):
            return m
    return None


def fly_mission(mav):
    hb = recv(mav, "HEARTBEAT", 15, lambda m: m.get_srcComponent() == 1)
    assert hb is not None, "no HEARTBEAT from the autopilot"
    assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    mav.target_system, mav.target_component = hb.get_srcSystem(), 1

    # Parameters: the whole list.
    mav.mav.param_request_list_send(mav.target_system, mav.target_component)
    names, count = set(), None
    end = time.time() + 20
    while time.time() < end and (count is None or len(names) < count):
        m = mav.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if m:
            names.add(m.param_id)
            count = m.param_count
    assert count and len(names) == count, f"got {len(names)} of {count} parameters"
    assert {"WPNAV_SPEED", "RTL_ALT", "FS_GCS_ENABLE"} <= names

    # Mission: home placeholder + takeoff, two waypoints, land (4 items).
    lat0, lon0 = 41.4977, 2.1106
    dlat = 20.0 / 111_320.0
    items = [
        (mavutil.mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, 0),
        (mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 8),
        (mavutil.mavlink.MAV_CMD_NAV_WAYPOINT, lat0 + dlat, lon0, 8),
        (mavutil.mavlink.MAV_CMD_NAV_WAYPOINT, lat0 + dlat, lon0 + dlat / 0.75, 8),
        (mavutil.mavlink.MAV_CMD_NAV_LAND, 0, 0, 0),
    ]
    mav.mav.mission_count_send(mav.target_system, mav.target_component, len(items))
    sent = set()
    end = time.time() + 20
    while time.time() < end:
        m = mav.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=0.5)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            assert m.type == mavutil.mavlink.MAV_MISSION_ACCEPTED, m
            break
        cmd, lat, lon, alt = items[m.seq]
        mav.mav.mission_item_int_send(mav.target_system, mav.target_component, m.seq,
                                      mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1,
                                      0, 0, 0, 0, int(lat * 1e7), int(lon * 1e7), alt)
        sent.add(m.seq)
    else:
        raise AssertionError("mission upload not acknowledged")
    assert sent == set(range(len(items)))

    # GUIDED, arm, start.
    mav.mav.command_long_send(mav.target_system, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
    ack = recv(mav, "COMMAND_ACK", 5, lambda m: m.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE)
    assert ack is not None and ack.result == 0, ack
    mav.mav.command_long_send(mav.target_system, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = recv(mav, "COMMAND_ACK", 5, lambda m: m.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert ack is not None and ack.result == 0, ack
    mav.mav.command_long_send(mav.target_system, 1, mavutil.mavlink.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = recv(mav, "COMMAND_ACK", 5, lambda m: m.command == mavutil.mavlink.MAV_CMD_MISSION_START)
    assert ack is not None and ack.result == 0, ack

    reached = []
    end = time.time() + 90
    while time.time() < end and len(set(reached)) < 4:
        m = mav.recv_match(type="MISSION_ITEM_REACHED", blocking=True, timeout=0.5)
        if m:
            reached.append(m.seq)
    assert sorted(set(reached)) == [1, 2, 3, 4], f"reached {reached}"


def stop(proc):
    proc.terminate()
    try:
        out, _ = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


def test_pymavlink_flies_a_mission_over_udp(sartwin, tmp_path):
    port = free_udp_port()
    proc = start(sartwin, port, tmp_path)
    try:
        mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        fly_mission(mav)
        mav.close()
    finally:
        out = stop(proc)
    assert (tmp_path / "run.mcap").exists(), out
    assert (tmp_path / "summary.json").exists(), out


def test_signed_link_refuses_unsigned_commands(sartwin, tmp_path):
    port = free_udp_port()
    proc = start(sartwin, port, tmp_path, key=KEY_HEX)
    try:
        mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        hb = recv(mav, "HEARTBEAT", 15, lambda m: m.get_srcComponent() == 1)
        assert hb is not None
        # Unsigned: GUIDED and arm are ignored, no COMMAND_ACK comes back, still disarmed.
        mav.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
        mav.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert recv(mav, "COMMAND_ACK", 3) is None, "unsigned command was answered"
        hb = recv(mav, "HEARTBEAT", 5, lambda m: m.get_srcComponent() == 1)
        assert not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # Signed with the right key: the whole flight works.
        mav.setup_signing(bytes.fromhex(KEY_HEX), sign_outgoing=True)
        fly_mission(mav)
        mav.close()
    finally:
        stop(proc)


def test_pymavlink_lists_and_sets_the_copilots_parameters(sartwin, tmp_path):
    """The victim search's parameters, as a stock GCS sees them: component 191's heartbeat
    comes through the autopilot, PARAM_REQUEST_LIST to it gives every TH_* parameter, and a
    PARAM_SET is applied and answered (the thesis's live tuning)."""
    port = free_udp_port()
    cmd = [sartwin, "run", "shipwreck", "--realtime", "--gcs", f"udp:127.0.0.1:{port}", "--out", str(tmp_path),
           "--no-plots"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        hb = recv(mav, "HEARTBEAT", 30, lambda m: m.get_srcComponent() == 191)
        assert hb is not None, "no HEARTBEAT from the copilot's component"
        assert hb.type == mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        mav.mav.param_request_list_send(1, 191)
        values, count = {}, None
        end = time.time() + 20
        while time.time() < end and (count is None or len(values) < count):
            m = mav.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m and m.get_srcComponent() == 191:
                values[m.param_id] = m.param_value
                count = m.param_count
        assert count and len(values) == count, f"got {len(values)} of {count} parameters"
        assert values["TH_DET_THRESH"] == 200 and values["TH_WLD_SIGP"] == pytest.approx(0.02)
        mav.mav.param_set_send(1, 191, b"TH_DET_THRESH", 185, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        m = recv(mav, "PARAM_VALUE", 10, lambda m: m.get_srcComponent() == 191 and m.param_id == "TH_DET_THRESH")
        assert m is not None and m.param_value == 185
        mav.close()
    finally:
        stop(proc)
