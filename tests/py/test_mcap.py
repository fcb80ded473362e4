"""The recording opens in the Python `mcap` reader, carries Foxglove schemas, and stays
readable up to its last finished chunk when the process is killed (issue 2)."""
import json
import signal
import subprocess
import time

from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Message


def run_scenario(sartwin, name, out, *extra):
    subprocess.run([sartwin, "run", name, "--out", str(out), "--no-plots", *extra], check=True, capture_output=True)


def schemas_by_topic(reader):
    summary = reader.get_summary()
    return {c.topic: summary.schemas.get(c.schema_id) for c in summary.channels.values()}


def test_recording_has_foxglove_schemas_and_every_mavlink_frame(sartwin, tmp_path):
    run_scenario(sartwin, "waypoints", tmp_path)
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f)
        topics = schemas_by_topic(reader)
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


def test_every_chunk_compression_reads_back_the_same_messages(sartwin, tmp_path):
    """`--compression` lz4 and zstd write the chunks the Python reader decompresses (with
    its lz4 and zstandard dependencies) into the messages the default, uncompressed, file
    holds; a name it does not know is refused, naming the flag and the choices."""
    messages = {}
    for comp in ["default", "lz4", "zstd"]:
        out = tmp_path / comp
        run_scenario(sartwin, "hover", out, *([] if comp == "default" else ["--compression", comp]))
        with open(out / "run.mcap", "rb") as f:
            reader = make_reader(f)
            chunks = reader.get_summary().chunk_indexes
            assert chunks and {c.compression for c in chunks} == {"" if comp == "default" else comp}
            messages[comp] = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]
    assert len(messages["default"]) > 1000
    assert messages["lz4"] == messages["default"] and messages["zstd"] == messages["default"]
    bad = subprocess.run([sartwin, "run", "hover", "--out", str(tmp_path / "bad"), "--compression", "gzip"],
                         capture_output=True, text=True)
    assert bad.returncode == 2
    assert "--compression" in bad.stderr and "gzip" in bad.stderr and "zstd" in bad.stderr
    assert not (tmp_path / "bad" / "run.mcap").exists()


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


def test_hall_records_laser_scans_and_stereo_landmarks_as_foxglove_messages(sartwin, tmp_path):
    """The hall's lasers are foxglove.LaserScan and its stereo truth a foxglove.PointCloud
    whose packed points (x, y, z float32, track_id uint32) are the frame's features."""
    import base64
    import struct

    run_scenario(sartwin, "hall", tmp_path)
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f)
        schemas = schemas_by_topic(reader)
        assert schemas["/laser/forward"].name == "foxglove.LaserScan"
        cloud_schema = schemas["/stereo/landmarks"]
        assert cloud_schema.name == "foxglove.PointCloud" and cloud_schema.encoding == "jsonschema"
        props = json.loads(cloud_schema.data)["properties"]
        assert {"timestamp", "frame_id", "pose", "point_stride", "fields", "data"} <= set(props)
        frames, clouds = {}, {}
        for _, channel, message in reader.iter_messages(topics=["/stereo", "/stereo/landmarks"]):
            (frames if channel.topic == "/stereo" else clouds)[message.log_time] = json.loads(message.data)
    assert len(frames) > 500 and frames.keys() == clouds.keys()
    for t, cloud in clouds.items():
        fields = {f["name"]: (f["offset"], f["type"]) for f in cloud["fields"]}
        assert fields == {"x": (0, 7), "y": (4, 7), "z": (8, 7), "track_id": (12, 5)}
        data = base64.b64decode(cloud["data"])
        assert len(data) == 16 * len(frames[t]["features"])
        ids = [struct.unpack_from("<fffI", data, 16 * i)[3] for i in range(len(data) // 16)]
        assert ids == [f["track_id"] for f in frames[t]["features"]]
