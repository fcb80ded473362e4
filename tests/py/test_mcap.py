"""The recording opens in the Python `mcap` reader, carries Foxglove schemas, and stays
readable up to its last finished chunk when the process is killed (issue 2)."""
import json
import signal
import subprocess
import time

from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Message


def test_recording_has_foxglove_schemas_and_every_mavlink_frame(sartwin, tmp_path):
    subprocess.run([sartwin, "run", "waypoints", "--out", str(tmp_path), "--no-plots"], check=True, capture_output=True)
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas.get(c.schema_id) for c in summary.channels.values()}
        assert topics["/truth/pose"].name == "foxglove.PoseInFrame"
        assert topics["/tf"].name == "foxglove.FrameTransforms"
        assert topics["/truth/fix"].name == "foxglove.LocationFix"
        assert topics["/world"].name == "foxglove.SceneUpdate"
        counts = {}
        first_pose = None
        raw_to_ap = 0
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/truth/pose" and first_pose is None:
                first_pose = json.loads(message.data)
            if channel.topic == "/mavlink/companion/raw":
                assert message.data[0] == 0xFD
                raw_to_ap += 1
    assert first_pose["frame_id"] == "ned" and "orientation" in first_pose["pose"]
    assert counts["/mavlink/companion/raw"] == counts["/mavlink/companion/decoded"] == raw_to_ap
    assert counts["/truth/pose"] > 1000
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["passed"] is True
    assert summary["run"]["mcap_messages"] == sum(counts.values())


def test_killed_run_is_readable_up_to_the_last_chunk(sartwin, tmp_path):
    proc = subprocess.Popen([sartwin, "run", "gcs_sandbox", "--realtime", "--speed", "20", "--out", str(tmp_path), "--no-plots"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(6)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n = 0
    with open(tmp_path / "run.mcap", "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Message):
                    n += 1
        except Exception:
            pass  # the unfinished tail
    assert n > 1000, f"only {n} messages recovered"


def test_ctrl_c_finishes_the_file(sartwin, tmp_path):
    proc = subprocess.Popen([sartwin, "run", "gcs_sandbox", "--realtime", "--speed", "10", "--out", str(tmp_path), "--no-plots"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(3)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=20) in (0, 1)
    with open(tmp_path / "run.mcap", "rb") as f:
        assert make_reader(f).get_summary() is not None
    assert json.loads((tmp_path / "summary.json").read_text())["run"]["interrupted"] is True
