"""Recordings (rosbag2 bags in MCAP storage): written by linkvla-run and by the service, opened with the mcap
library and with rosbags' rosbag2 reader, and replayed to the same plans."""

import json
import signal
import subprocess
import sys
import time

import can
import cv2
import numpy as np
import pytest
from linkvla.apps.run import main as run_main
from linkvla.bridge.recording import TOPICS, Recorder, RecordingError, read_recording, typestore
from linkvla.sim.render import render, road_frame
from linkvla.sim.seeds import golden_scenes

zenoh = pytest.importorskip("zenoh")


def _counts(bag) -> dict:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag], default_typestore=typestore()) as reader:
        return {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}


def _mcap_schemas(bag) -> dict:
    """topic -> (schema name, schema encoding, messages) as the mcap library reads the file; decodes one plan."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (mcap_file,) = bag.glob("*.mcap")
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        out = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding,
                         summary.statistics.channel_message_counts.get(cid, 0)) for cid, c in summary.channels.items()}
        _, _, _, path = next(reader.iter_decoded_messages(topics=[TOPICS["plan"][0]]))
    assert path.header.frame_id == "base_link" and len(path.poses) == 20
    return out


@pytest.fixture()
def frames(tmp_path):
    """Three held-out scenes, as PNG and JPEG files."""
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, scene in enumerate(golden_scenes(("none", "faster", "stop"))):
        cv2.imwrite(str(folder / (f"f{i}.jpg" if i % 2 else f"f{i}.png")), render(scene))
    return folder


def _lines(capsys):
    out = capsys.readouterr()
    return [json.loads(line) for line in out.out.splitlines() if line.startswith("{")], out.err


def test_a_recorded_run_opens_in_both_readers_and_replays_to_the_same_plans(bundles, frames, tmp_path, capsys):
    bag = tmp_path / "drive"
    assert run_main([str(bundles["int8"]), "--images", str(frames), "--speed", "5", "--target", "25,-3",
                     "--instruction", "stop now", "--record", str(bag)]) == 0
    planned, err = _lines(capsys)
    assert f"recorded {bag} (3 frames)" in err
    counts = _counts(bag)
    for name in ("camera", "speed", "target", "instruction", "plan", "plan_json"):
        assert counts[TOPICS[name][0]] == (TOPICS[name][1], 3), name
    schemas = _mcap_schemas(bag)
    assert schemas[TOPICS["camera"][0]] == ("sensor_msgs/msg/CompressedImage", "ros2msg", 3)
    assert schemas[TOPICS["plan"][0]] == ("nav_msgs/msg/Path", "ros2msg", 3)
    # replayed without the flags: the recording's speed, target and instruction are what it plans with
    assert run_main([str(bundles["int8"]), "--replay", str(bag), "--rate", "max"]) == 0
    replayed, err = _lines(capsys)
    assert [r["tokens"] for r in replayed] == [r["tokens"] for r in planned]
    assert all(r["replay"]["tokens_equal"] and r["replay"]["deviation_m"]["max"] == 0 for r in replayed)
    assert "replayed 3 frames" in err and "frames/s" in err and "3 of 3 with identical tokens" in err
    # and the recorded instruction mattered: the same frames without it plan otherwise
    assert run_main([str(bundles["int8"]), "--images", str(frames), "--speed", "5", "--target", "25,-3"]) == 0
    assert [r["tokens"] for r in _lines(capsys)[0]] != [r["tokens"] for r in planned]


def _foreign_bag(path, camera_topics):
    """A recording of another stack: JPEG frames on its own camera topics, a speed of a type not read here."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    t = ts.types
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        cams = [w.add_connection(topic, "sensor_msgs/msg/CompressedImage", typestore=ts) for topic in camera_topics]
        w.add_connection("/vehicle/status/velocity_status", "std_msgs/msg/Float32", typestore=ts)
        for k in range(2):
            stamp = 1_700_000_000_000_000_000 + k * 100_000_000
            header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9),
                                              frame_id="camera")
            data = np.frombuffer(cv2.imencode(".jpg", road_frame(0.002 * k))[1].tobytes(), np.uint8)
            msg = t["sensor_msgs/msg/CompressedImage"](header=header, format="jpeg", data=data)
            for cam in cams:
                w.write(cam, stamp, ts.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage"))
    return path


def test_a_foreign_recording_replays_from_its_one_camera_topic(bundles, tmp_path, capsys):
    bag = _foreign_bag(tmp_path / "autoware", ["/sensing/camera/front/image_raw/compressed"])
    assert run_main([str(bundles["int8"]), "--replay", str(bag), "--rate", "10", "--speed", "4"]) == 0
    lines, err = _lines(capsys)
    assert [r["stamp_ns"] for r in lines] == [1_700_000_000_000_000_000, 1_700_000_000_100_000_000]
    assert all(len(r["tokens"]) == 30 and "replay" not in r for r in lines)  # nothing recorded to compare with
    assert run_main([str(bundles["int8"]), "--replay", str(bag), "--camera-topic", "/front"]) == 2
    err = capsys.readouterr().err
    assert "no sensor_msgs/msg/CompressedImage or sensor_msgs/msg/Image topic /front" in err
    assert "/sensing/camera/front/image_raw/compressed (sensor_msgs/msg/CompressedImage)" in err


def test_a_recording_with_several_camera_topics_asks_which_to_replay(bundles, tmp_path, capsys):
    topics = ["/sensing/camera/front/image_raw/compressed", "/sensing/camera/rear/image_raw/compressed"]
    bag = _foreign_bag(tmp_path / "two", topics)
    assert run_main([str(bundles["int8"]), "--replay", str(bag), "--rate", "max"]) == 2
    err = capsys.readouterr().err
    assert "2 camera topics" in err and all(t in err for t in topics) and "choose one with --camera-topic" in err
    assert run_main([str(bundles["int8"]), "--replay", str(bag), "--rate", "max", "--camera-topic", topics[1]]) == 0
    assert len(_lines(capsys)[0]) == 2


def test_can_frames_classic_and_fd_are_recorded_as_sent(tmp_path):
    with Recorder(tmp_path / "can") as rec:
        rec.on_message_received(can.Message(arbitration_id=0x302, data=bytes(range(8)), timestamp=1.5, channel="can0"))
        rec.on_message_received(can.Message(arbitration_id=0x310, data=bytes(range(64)), is_fd=True, timestamp=2.0))
    frames = {}
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "can"], default_typestore=typestore()) as reader:
        for conn, stamp, raw in reader.messages():
            frames[conn.topic] = (stamp, reader.deserialize(raw, conn.msgtype))
    stamp, classic = frames[TOPICS["can"][0]]
    assert stamp == 1_500_000_000 and classic.id == 0x302 and classic.dlc == 8 and list(classic.data) == list(range(8))
    assert classic.header.frame_id == "can0"
    stamp, fd = frames[TOPICS["can_fd"][0]]
    assert fd.len == 64 and list(fd.data) == list(range(64))


def test_recording_into_an_existing_directory_or_replaying_a_non_bag_says_so(bundles, frames, tmp_path, capsys):
    (tmp_path / "taken").mkdir()
    assert run_main([str(bundles["int8"]), "--images", str(frames), "--record", str(tmp_path / "taken")]) == 2
    assert "give a directory that does not exist yet" in capsys.readouterr().err
    with pytest.raises(RecordingError, match="not a readable rosbag2 recording"):
        list(read_recording(frames))
    with pytest.raises(SystemExit):
        run_main([str(bundles["int8"]), "--replay", str(frames), "--rate", "0"])
    assert "expected a positive factor" in capsys.readouterr().err


def test_the_service_records_frames_plans_and_can_frames(bundles, tmp_path, loopback, capsys):
    free_port, peer_config = loopback
    port, bag = free_port(), tmp_path / "service-drive"
    proc = subprocess.Popen([sys.executable, "-m", "linkvla.apps.run", str(bundles["int8"]), "--zenoh",
                             "--vehicle-id", "r1", "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting",
                             "--can-log", str(tmp_path / "can.log"), "--record", str(bag), "--instruction", "go faster"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    plans = []
    try:
        assert json.loads(proc.stdout.readline())["serving"] == "linkvla/r1"
        client = zenoh.open(peer_config(connect=port))
        client.declare_subscriber("linkvla/r1/plan", lambda s: plans.append(json.loads(s.payload.to_bytes())))
        time.sleep(0.5)
        for k in range(2):
            client.put("linkvla/r1/camera", cv2.imencode(".jpg", road_frame(0.003 * k))[1].tobytes())
            end = time.monotonic() + 15
            while len(plans) <= k and time.monotonic() < end:
                time.sleep(0.02)
        client.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and len(plans) == 2, err[-2000:]
    final = json.loads(out.strip().splitlines()[-1])["stopped"]
    assert final["recorded"]["camera"] == 2 and final["recorded"]["can"] >= 2 * 31
    counts = _counts(bag)
    assert counts[TOPICS["plan_json"][0]][1] == 2 and counts[TOPICS["instruction"][0]][1] == 2
    assert counts[TOPICS["can"][0]][1] == final["recorded"]["can"]
    assert run_main([str(bundles["int8"]), "--replay", str(bag), "--rate", "max"]) == 0
    replayed, err = _lines(capsys)
    assert [r["tokens"] for r in replayed] == [p["tokens"] for p in plans]
    assert "2 of 2 with identical tokens" in err


def test_replay_and_ros_flags_outside_their_mode_are_refused(bundles, frames, capsys):
    for flags, named in ((["--rate", "max"], "--rate"), (["--camera-topic", "/c"], "--camera-topic"), (["--ros2"], "--ros2")):
        with pytest.raises(SystemExit):
            run_main([str(bundles["int8"]), "--images", str(frames), *flags])
        assert f"{named}: --rate and --camera-topic apply to --replay" in capsys.readouterr().err
