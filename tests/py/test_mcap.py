"""The recording opens in the Python `mcap` reader, every channel decodes against its schema
(Foxglove's protobuf schemas with `mcap-protobuf-support`, the project's JSON messages against
their JSON Schemas with `jsonschema`), and it stays readable up to its last finished chunk when
the process is killed."""
import json
import pathlib
import re
import signal
import struct
import subprocess
import time

import jsonschema
from lxml import etree
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Message
from pykml.parser import Schema
from mcap_protobuf.decoder import DecoderFactory

ROOT = pathlib.Path(__file__).resolve().parents[2]


def run_scenario(sartwin, name, out, *extra):
    subprocess.run([sartwin, "run", name, "--out", str(out), "--no-plots", *extra], check=True, capture_output=True)


def schemas_by_topic(reader):
    summary = reader.get_summary()
    return {c.topic: summary.schemas.get(c.schema_id) for c in summary.channels.values()}


def decode_every_channel(path):
    """Every message of every channel, decoded by its own schema: protobuf with the
    descriptor set the file carries, JSON validated against the file's JSON Schema (each
    schema first checked to be a well-formed Draft 2020-12 schema), MAVLink 2 frames by their
    start byte. Returns {topic: (schema name, [decoded messages])}."""
    factory = DecoderFactory()
    decoders, validators, out = {}, {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            enc = channel.message_encoding
            if channel.id not in decoders:
                if enc == "protobuf":
                    assert schema.encoding == "protobuf", channel.topic
                    decoders[channel.id] = factory.decoder_for(enc, schema)
                    assert decoders[channel.id] is not None, channel.topic
                elif enc == "json":
                    assert schema.encoding == "jsonschema", channel.topic
                    doc = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(doc)
                    assert doc.get("title") == schema.name, channel.topic
                    validators[channel.id] = jsonschema.Draft202012Validator(doc)
                    decoders[channel.id] = json.loads
                else:
                    assert enc == "mavlink2" and schema is None, channel.topic
                    decoders[channel.id] = bytes
            value = decoders[channel.id](message.data)
            if channel.id in validators:
                validators[channel.id].validate(value)
            if enc == "mavlink2":
                assert value[0] == 0xFD, channel.topic
            out.setdefault(channel.topic, (schema.name if schema else None, []))[1].append(value)
    return out


def test_every_channel_decodes_with_its_schema(sartwin, tmp_path):
    """The hall (IMU, baro, mag, GNSS, both lasers, stereo), the hover (GNSS fixes) and the
    shipwreck (thermal and mapping cameras, the copilot's navigation and victim search)
    between them write every kind of channel; each decodes."""
    decoded = {}
    for name in ["hall", "hover", "shipwreck"]:
        run_scenario(sartwin, name, tmp_path / name)
        decoded[name] = decode_every_channel(tmp_path / name / "run.mcap")
    hall, hover, ship = decoded["hall"], decoded["hover"], decoded["shipwreck"]
    every = {**hall, **hover, **ship}
    expected = {
        "/truth/pose": "foxglove.PoseInFrame", "/autopilot/pose": "foxglove.PoseInFrame",
        "/tf": "foxglove.FrameTransforms", "/truth/fix": "foxglove.LocationFix",
        "/world": "foxglove.SceneUpdate", "/events": "foxglove.Log",
        "/autopilot/status": "sartwin.AutopilotStatus", "/imu": "sartwin.ImuSample",
        "/baro": "sartwin.BaroSample", "/mag": "sartwin.MagSample", "/gnss/raw": "sartwin.GnssEpoch",
        "/gnss/fix": "foxglove.LocationFix", "/laser/forward": "foxglove.LaserScan",
        "/laser/down": "foxglove.LaserScan", "/stereo": "sartwin.StereoFeatures",
        "/stereo/landmarks": "foxglove.PointCloud", "/thermal/image": "foxglove.CompressedImage",
        "/thermal/annotations": "foxglove.ImageAnnotations", "/thermal/truth": "sartwin.ThermalTruth",
        "/mapping/image": "foxglove.CompressedImage", "/mapping/geotag": "foxglove.LocationFix",
        "/mapping/calibration": "foxglove.CameraCalibration", "/mapping/truth": "sartwin.MappingTruth",
        "/mavlink/companion/raw": None, "/mavlink/companion/decoded": "sartwin.MavlinkMessage",
        "/copilot/nav": "sartwin.NavEstimate", "/copilot/sensors": "sartwin.SensorStatusTable",
        "/copilot/pose": "foxglove.PoseInFrame", "/copilot/fix": "foxglove.LocationFix",
        "/copilot/thermal/image": "foxglove.CompressedImage",
        "/copilot/thermal/detections": "foxglove.ImageAnnotations", "/copilot/victims": "sartwin.Victims",
        "/copilot/victims/fix": "foxglove.LocationFix", "/copilot/victims/scene": "foxglove.SceneUpdate",
    }
    assert {t: every[t][0] for t in every} == expected
    # A few values, decoded, say what they should.
    scan = hall["/laser/forward"][1][0]
    assert len(scan.ranges) == 1081 and scan.frame_id == "base_link" and abs(scan.end_angle + scan.start_angle) < 1e-9
    pose = hall["/truth/pose"][1][0]
    assert pose.frame_id == "ned" and pose.timestamp.seconds > 1_700_000_000
    world = ship["/world"][1][0]
    assert world.entities[0].id == "world" and len(world.entities[0].triangles) >= 1
    logs = hall["/events"][1]
    assert {l.name for l in logs} == {"autopilot", "copilot"} and any("Reached" in l.message for l in logs)
    png = ship["/thermal/image"][1][0]
    assert png.format == "png" and png.data[:8] == b"\x89PNG\r\n\x1a\n"
    # The operator's layout (assets/foxglove/victim_search.json, thesis Fig. 46) names only
    # topics the shipwreck records, and its panels are the ones its layout tree places.
    layout = json.loads((ROOT / "assets" / "foxglove" / "victim_search.json").read_text())
    named = set(re.findall(r'"(/[a-z_/]+)"', json.dumps(layout["configById"])))
    assert named and named <= set(every), named - set(every)
    placed = set(re.findall(r'"([A-Za-z0-9]+![a-z_]+)"', json.dumps(layout["layout"])))
    assert placed == set(layout["configById"]), placed
    victims = ship["/copilot/victims"][1][-1]["victims"]
    confirmed = [v for v in victims if v["confirmed"]]
    assert confirmed and all(abs(v["lat_deg"] - 42.047) < 0.001 for v in confirmed)
    assert {f.frame_id for f in ship["/copilot/victims/fix"][1]} == {f"victim/{v['id']}" for v in confirmed}
    # The victims' KML in the run folder validates against OGC KML 2.2's schema.
    Schema("ogckml22.xsd").assertValid(etree.parse(str(tmp_path / "shipwreck" / "victims.kml")))
    fix = hover["/gnss/fix"][1][-1]
    assert fix.position_covariance_type == 1 and len(fix.position_covariance) == 9


def test_recording_has_foxglove_schemas_and_every_mavlink_frame(sartwin, tmp_path):
    run_scenario(sartwin, "waypoints", tmp_path)
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f)
        topics = schemas_by_topic(reader)
        assert topics["/truth/pose"].name == "foxglove.PoseInFrame"
        assert topics["/tf"].name == "foxglove.FrameTransforms"
        assert topics["/truth/fix"].name == "foxglove.LocationFix"
        assert topics["/world"].name == "foxglove.SceneUpdate"
        decode_pose = DecoderFactory().decoder_for("protobuf", topics["/truth/pose"])
        counts = {}
        first_pose = None
        raw_to_ap = 0
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/truth/pose" and first_pose is None:
                first_pose = decode_pose(message.data)
            if channel.topic == "/mavlink/companion/raw":
                assert message.data[0] == 0xFD
                raw_to_ap += 1
    assert first_pose.frame_id == "ned" and first_pose.pose.HasField("orientation")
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


def test_killed_run_is_recovered_to_within_a_second(sartwin, tmp_path):
    """SIGKILL leaves run.mcap without a summary; `sartwin recover` rewrites what its whole
    chunks hold into a file the stock indexed reader opens, and that holds at least 95% of
    the simulated time the run had reached (chunks close every simulated second)."""
    speed = 20
    proc = subprocess.Popen([sartwin, "run", "gcs_sandbox", "--realtime", "--speed", str(speed), "--out", str(tmp_path),
                             "--no-plots"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    run_mcap = tmp_path / "run.mcap"
    while not run_mcap.exists():  # the loop starts right after the file is created
        assert proc.poll() is None
        time.sleep(0.005)
    t0 = time.monotonic()
    time.sleep(6)
    reached_s = (time.monotonic() - t0) * speed
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with open(run_mcap, "rb") as f:
        whole = 0
        try:
            for record in StreamReader(f, skip_magic=False).records:
                whole += isinstance(record, Message)
        except Exception:
            pass  # the unfinished tail
    out = subprocess.run([sartwin, "recover", str(run_mcap)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    with open(tmp_path / "run.recovered.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        times = [m.log_time for _, _, m in reader.iter_messages()]
    assert len(times) == whole > 1000
    recovered_s = (max(times) - min(times)) / 1e9
    print(f"reached {reached_s:.1f} s, recovered {recovered_s:.1f} s ({recovered_s / reached_s:.1%})")
    assert recovered_s >= 0.95 * reached_s, (recovered_s, reached_s)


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
    run_scenario(sartwin, "hall", tmp_path)
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f)
        schemas = schemas_by_topic(reader)
        assert schemas["/laser/forward"].name == "foxglove.LaserScan"
        cloud_schema = schemas["/stereo/landmarks"]
        assert cloud_schema.name == "foxglove.PointCloud" and cloud_schema.encoding == "protobuf"
        decode_cloud = DecoderFactory().decoder_for("protobuf", cloud_schema)
        frames, clouds = {}, {}
        for _, channel, message in reader.iter_messages(topics=["/stereo", "/stereo/landmarks"]):
            if channel.topic == "/stereo":
                frames[message.log_time] = json.loads(message.data)
            else:
                clouds[message.log_time] = decode_cloud(message.data)
    assert len(frames) > 500 and frames.keys() == clouds.keys()
    for t, cloud in clouds.items():
        fields = {f.name: (f.offset, f.type) for f in cloud.fields}
        assert fields == {"x": (0, 7), "y": (4, 7), "z": (8, 7), "track_id": (12, 5)}
        data = cloud.data
        assert len(data) == 16 * len(frames[t]["features"])
        ids = [struct.unpack_from("<fffI", data, 16 * i)[3] for i in range(len(data) // 16)]
        assert ids == [f["track_id"] for f in frames[t]["features"]]
