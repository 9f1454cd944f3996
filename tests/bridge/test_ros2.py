"""The service as a ROS 2 node under rmw_zenoh, against a test client that behaves as an rmw_zenoh node does:
tokens, typed keys and attachments as the ros2/rmw_zenoh sources write them (docs/bridge.md, "ROS 2").

The oracles are not bridge/ros2.py: attachments are written and read with zenoh-python's own serializer
(zenoh.ext), and keys, tokens and QoS strings are checked against rmw_zenoh's own examples, copied below as
data with their source (docs/facts.md, "rmw_zenoh on the wire")."""

import json
import signal
import struct
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from linkvla.bridge import ros2
from linkvla.sim.render import road_frame

zenoh = pytest.importorskip("zenoh")
from linkvla.bridge.payloads import MalformedPayload  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from zenoh.ext import Int64, z_deserialize, z_serialize  # noqa: E402

TS = get_typestore(Stores.ROS2_JAZZY)

# ros2/rmw_zenoh, docs/design.md: "Topic and Service name mapping to Zenoh key expressions" and "Graph Cache",
# the examples of demo_nodes_cpp's talker and listener, verbatim.
RMW_ZENOH_KEY = "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
RMW_ZENOH_KEY_NAMESPACED = \
    "0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
RMW_ZENOH_LISTENER_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
RMW_ZENOH_LISTENER_SUBSCRIPTION = (
    "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
    "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,")
RMW_ZENOH_TALKER_PUBLISHER = (
    "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
    "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,")
# rmw_zenoh_cpp/src/detail/attachment_helpers.cpp, AttachmentData::serialize_to_zbytes: zenoh::ext::Serializer on
# the int64 sequence number, the int64 source timestamp and the std::array<uint8_t, 16> gid, which zenoh-cpp
# writes as a sequence, its length in LEB128 first (include/zenoh/api/ext/serialization.hxx). For sequence
# number 7, timestamp 123 and gid 00..0f:
RMW_ZENOH_ATTACHMENT = bytes.fromhex("0700000000000000" "7b00000000000000" "10" "000102030405060708090a0b0c0d0e0f")


def test_names_qos_and_type_hashes_as_rmw_zenoh_writes_them():
    # QoS fields are empty where they equal rmw_zenoh's defaults (reliable, volatile, keep last 42)
    assert ros2.qos_string(ros2.DEFAULT_QOS) == "::,:,:,:,,"
    assert ros2.qos_string(ros2.PLAN_QOS) == "::,10:,:,:,,"  # what a default rclcpp publisher (depth 10) announces
    assert ros2.qos_string({"reliability": 1, "durability": 1, "history": 1, "depth": 1}) == ":1:,1:,:,:,,"  # latched map
    assert ros2.qos_string(ros2.SENSOR_QOS) == "2::,5:,:,:,,"
    assert ros2.dds_type("sensor_msgs/msg/CompressedImage") == "sensor_msgs::msg::dds_::CompressedImage_"
    assert ros2.full_name("/car0", "linkvla/plan") == "/car0/linkvla/plan" and ros2.full_name("/", "a/b") == "/a/b"
    assert ros2.full_name("/car0", "/diagnostics") == "/diagnostics"
    assert ros2.data_key(3, "/car0/linkvla/plan", "nav_msgs/msg/Path", "RIHS01_x") == \
        "3/car0/linkvla/plan/nav_msgs::msg::dds_::Path_/RIHS01_x"
    # RIHS01 computed by rosbags from Jazzy's definitions equals what rmw_zenoh Jazzy nodes announce for these types
    assert TS.hash_rihs01("std_msgs/msg/String") == "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    assert TS.hash_rihs01("geometry_msgs/msg/Vector3") == \
        "RIHS01_cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d"


def test_keys_and_tokens_are_the_ones_of_rmw_zenohs_own_examples():
    string = TS.hash_rihs01("std_msgs/msg/String")
    assert ros2.data_key(0, "/chatter", "std_msgs/msg/String", string) == RMW_ZENOH_KEY
    assert ros2.data_key(0, "/robot1/chatter", "std_msgs/msg/String", string) == RMW_ZENOH_KEY_NAMESPACED
    assert ros2.entity_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 0, "NN", "/", "listener") == RMW_ZENOH_LISTENER_NODE
    depth = lambda n: {**ros2.DEFAULT_QOS, "depth": n}  # noqa: E731 - rclcpp's reliable, volatile, keep-last default
    assert ros2.entity_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, "MS", "/", "listener", "/chatter",
                             "std_msgs/msg/String", string, depth(10)) == RMW_ZENOH_LISTENER_SUBSCRIPTION
    assert ros2.entity_token(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "MP", "/", "talker", "/chatter",
                             "std_msgs/msg/String", string, depth(7)) == RMW_ZENOH_TALKER_PUBLISHER


def test_the_attachment_is_rmw_zenohs_33_bytes_as_zenohs_own_serializer_writes_them():
    gid = bytes(range(16))
    assert z_serialize((Int64(7), Int64(123), gid)).to_bytes() == RMW_ZENOH_ATTACHMENT  # the oracle reads the layout so too
    assert ros2.write_attachment(7, 123, gid) == RMW_ZENOH_ATTACHMENT
    assert ros2.read_attachment(z_serialize((Int64(-5), Int64(2**62), gid)).to_bytes()) == (-5, 2**62, gid)


@pytest.mark.parametrize("data, message", [
    (struct.pack("<qq16s", 7, 123, bytes(16)), "32 bytes with a 0-byte gid"),  # the layout before, without the gid's length
    (RMW_ZENOH_ATTACHMENT[:12], "12 bytes does not deserialize"),
    (RMW_ZENOH_ATTACHMENT + b"\0", "34 bytes"),
    (RMW_ZENOH_ATTACHMENT[:16] + b"\x0f" + bytes(15), "15-byte gid"),
])
def test_an_attachment_that_is_not_rmw_zenohs_is_refused_saying_what_was_expected(data, message):
    with pytest.raises(MalformedPayload, match=f"{message}.*expected rmw_zenoh's 33-byte attachment"):
        ros2.read_attachment(data)


def test_image_messages_become_bgr_frames():
    T = TS.types
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red in RGB
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="cam")
    padded = np.concatenate([rgb.reshape(4, 15), np.zeros((4, 1), np.uint8)], axis=1)  # step 16 > 3 * width
    msg = T["sensor_msgs/msg/Image"](header=header, height=4, width=5, encoding="rgb8", is_bigendian=0, step=16,
                                    data=padded.reshape(-1))
    bgr = ros2.image_to_bgr(msg)
    assert bgr.shape == (4, 5, 3) and (bgr[..., 2] == 200).all() and (bgr[..., 0] == 0).all()
    from linkvla.bridge.payloads import MalformedPayload

    with pytest.raises(MalformedPayload, match="encoding 'mono8'; expected bgr8 or rgb8"):
        ros2.image_to_bgr(T["sensor_msgs/msg/Image"](header=header, height=4, width=5, encoding="mono8", is_bigendian=0,
                                                      step=5, data=np.zeros(20, np.uint8)))


def _tokens(session) -> list[str]:
    return sorted(str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok)


def _until(condition, timeout=20.0):
    end = time.monotonic() + timeout
    while not condition() and time.monotonic() < end:
        time.sleep(0.05)
    return condition()


def _header(stamp_ns):
    T = TS.types
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                                    frame_id="camera")


def _dds(msgtype):
    """nav_msgs/msg/Path -> nav_msgs::msg::dds_::Path_, as in rmw_zenoh's examples above."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


class RmwZenohClient:
    """What an rmw_zenoh node does on the wire, written from rmw_zenoh's design document and zenoh.ext alone: its
    node token, an MP token per publisher, an MS token per subscription, typed keys, and the 33-byte attachment
    on every sample."""

    def __init__(self, session):
        self.s, self.zid, self.tokens, self.seq = session, str(session.info.zid()), [], 0
        self.gid = bytes(range(16))
        self.tokens.append(session.liveliness().declare_token(f"@ros2_lv/0/{self.zid}/1/1/NN/%/%/camera_driver"))

    def _entity(self, kind, n, topic, msgtype):
        return (f"@ros2_lv/0/{self.zid}/1/{n}/{kind}/%/%/camera_driver/{topic.replace('/', '%')}/{_dds(msgtype)}/"
                f"{TS.hash_rihs01(msgtype)}/::,10:,:,:,,")

    def publish(self, topic, msgtype, msg, attachment=None):
        """Returns the CDR bytes sent. attachment: other bytes in place of rmw_zenoh's."""
        self.tokens.append(self.s.liveliness().declare_token(self._entity("MP", 10 + len(self.tokens), topic, msgtype)))
        self.seq += 1
        data = bytes(TS.serialize_cdr(msg, msgtype))
        if attachment is None:
            attachment = z_serialize((Int64(self.seq), Int64(time.time_ns()), self.gid)).to_bytes()
        self.s.put(f"0/{topic.strip('/')}/{_dds(msgtype)}/{TS.hash_rihs01(msgtype)}", data, attachment=attachment)
        return data

    def subscribe(self, topic, msgtype, out):
        """Each sample into out as (attachment bytes, message)."""
        self.tokens.append(self.s.liveliness().declare_token(self._entity("MS", 10 + len(self.tokens), topic, msgtype)))

        def on(sample):
            att = sample.attachment.to_bytes() if sample.attachment is not None else b""
            out.append((att, TS.deserialize_cdr(sample.payload.to_bytes(), msgtype)))
        return self.s.declare_subscriber(f"0/{topic.strip('/')}/{_dds(msgtype)}/*", on)


def _attachments(samples) -> list[tuple[int, int, bytes]]:
    """Each sample's attachment as zenoh.ext reads (int64, int64, bytes), after checking it is 33 bytes."""
    assert all(len(att) == 33 for att, _ in samples), sorted({len(att) for att, _ in samples})
    return [z_deserialize(tuple[Int64, Int64, bytes], zenoh.ZBytes(att)) for att, _ in samples]


def _bag(path) -> dict:
    """(topic, type) -> the raw CDR of each message, as rosbags' reader gives them."""
    from linkvla.bridge.recording import typestore
    from rosbags.highlevel import AnyReader

    out = {}
    with AnyReader([path], default_typestore=typestore()) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault((conn.topic, conn.msgtype), []).append(bytes(raw))
    return out


def test_the_service_is_a_ros2_node_that_plans_on_ros_frames_and_records_what_arrived(bundles, tmp_path, loopback,
                                                                                        capsys):
    from linkvla.apps.run import main as run_main

    free_port, peer_config = loopback
    port, bag = free_port(), tmp_path / "drive"
    proc = subprocess.Popen([sys.executable, "-m", "linkvla.apps.run", str(bundles["int8"]), "--zenoh", "--ros2",
                             "--vehicle-id", "ros", "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting",
                             "--record", str(bag)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        assert json.loads(proc.stdout.readline())["serving"] == "linkvla/ros"
        session = zenoh.open(peer_config(connect=port))
        client = RmwZenohClient(session)
        plans, profiles, diags, json_plans = [], [], [], []
        subs = [client.subscribe("/linkvla/plan", "nav_msgs/msg/Path", plans),
                client.subscribe("/linkvla/speed_profile", "nav_msgs/msg/Path", profiles),
                client.subscribe("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", diags),
                session.declare_subscriber("linkvla/ros/plan", lambda s: json_plans.append(json.loads(s.payload.to_bytes())))]
        # discovery: the node and its entities, in rmw_zenoh's token layout
        assert _until(lambda: any("/NN/%/%/linkvla" in t for t in _tokens(session)))
        mine = [t.split("/") for t in _tokens(session) if "/%/%/linkvla" in t]
        by_topic = {p[9]: p for p in mine if len(p) == 13}
        assert {k: v[5] for k, v in by_topic.items()} == {
            "%linkvla%plan": "MP", "%linkvla%speed_profile": "MP", "%diagnostics": "MP",
            "%linkvla%camera%image%compressed": "MS", "%linkvla%camera%image": "MS", "%linkvla%ego%twist": "MS",
            "%linkvla%nav%target": "MS", "%linkvla%nav%command": "MS", "%linkvla%instruction": "MS"}
        plan_token = by_topic["%linkvla%plan"]
        assert plan_token[:2] == ["@ros2_lv", "0"] and plan_token[6:9] == ["%", "%", "linkvla"]
        assert plan_token[10:] == ["nav_msgs::msg::dds_::Path_", TS.hash_rihs01("nav_msgs/msg/Path"), "::,10:,:,:,,"]
        assert by_topic["%linkvla%camera%image%compressed"][12] == "2::,5:,:,:,,"  # best effort, as sensor data
        # inputs and a CompressedImage frame, as a ROS camera driver and a navigation node would send them
        T = TS.types
        v3 = T["geometry_msgs/msg/Vector3"]

        def twist(speed):
            return T["geometry_msgs/msg/TwistStamped"](header=_header(1), twist=T["geometry_msgs/msg/Twist"](
                linear=v3(x=speed, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0)))

        sent = {"twist": client.publish("/linkvla/ego/twist", "geometry_msgs/msg/TwistStamped", twist(7.5))}
        time.sleep(0.3)
        stamp = 1_765_000_000_123_000_000
        jpeg = np.frombuffer(cv2.imencode(".jpg", road_frame(0.002))[1].tobytes(), np.uint8)
        sent["compressed"] = client.publish("/linkvla/camera/image/compressed", "sensor_msgs/msg/CompressedImage",
                                            T["sensor_msgs/msg/CompressedImage"](header=_header(stamp), format="jpeg", data=jpeg))
        assert _until(lambda: plans and profiles and json_plans)
        (seq, source_ts, gid), = _attachments(plans)
        assert seq == 1 and abs(source_ts - time.time_ns()) < 60e9 and len(gid) == 16
        path = plans[0][1]
        assert path.header.frame_id == "base_link" and len(path.poses) == 20
        assert path.header.stamp.sec * 10**9 + path.header.stamp.nanosec == stamp  # the camera frame's time
        np.testing.assert_allclose([[p.pose.position.x, -p.pose.position.y] for p in path.poses], json_plans[0]["path"],
                                   atol=1e-6)  # REP-103: y left
        profile = profiles[0][1]
        assert [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec - stamp for p in profile.poses] == \
            [250_000_000 * (k + 1) for k in range(10)]
        # a speed whose attachment is not rmw_zenoh's (the older 32 bytes) is counted as malformed and not applied
        client.publish("/linkvla/ego/twist", "geometry_msgs/msg/TwistStamped", twist(3.0),
                       attachment=struct.pack("<qq16s", 9, time.time_ns(), client.gid))

        def status():
            return json.loads(list(session.get("linkvla/ros/status", timeout=2.0))[0].ok.payload.to_bytes())

        assert _until(lambda: status()["malformed"] == 1)
        assert "attachment of 32 bytes" in status()["last_error"] and status()["inputs"]["speed"] == 7.5
        # a raw sensor_msgs/Image (rgb8) plans too
        rgb = cv2.cvtColor(road_frame(0.001), cv2.COLOR_BGR2RGB)
        sent["image"] = client.publish("/linkvla/camera/image", "sensor_msgs/msg/Image", T["sensor_msgs/msg/Image"](
            header=_header(stamp + 10**8), height=rgb.shape[0], width=rgb.shape[1], encoding="rgb8", is_bigendian=0,
            step=rgb.shape[1] * 3, data=rgb.reshape(-1)))
        assert _until(lambda: len(plans) >= 2 and len(profiles) >= 2)

        # /diagnostics is periodic (1 Hz) and on another key than the plans: the one received last may have been
        # sent before the second plan, so wait for one that counts it
        def diagnosed():
            return {kv.key: kv.value for kv in diags[-1][1].status[0].values} if diags else {}

        assert _until(lambda: int(diagnosed().get("plans_out", 0)) >= 2)
        assert diagnosed()["health"] == "ok"
        # every sample of every publisher carries rmw_zenoh's attachment; each publisher counts its own samples
        for samples in (plans, profiles, diags):
            seqs = [a[0] for a in _attachments(samples)]
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), seqs
        assert len({a[2] for samples in (plans, profiles, diags) for a in _attachments(samples)}) == 3  # three gids
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err[-2000:]
        # its tokens are gone: a ROS graph no longer lists the node
        assert _until(lambda: not [t for t in _tokens(session) if "/%/%/linkvla" in t], timeout=10)
        assert [t for t in _tokens(session) if "camera_driver" in t]  # the client's own are still there
        for s in subs:
            s.undeclare()
        session.close()
    finally:
        if proc.poll() is None:
            proc.kill()
    # the recording holds each message as it arrived (its topic, its type, its bytes) and all the node published
    recorded = _bag(bag)
    assert recorded[("/linkvla/camera/image/compressed", "sensor_msgs/msg/CompressedImage")] == [sent["compressed"]]
    assert recorded[("/linkvla/camera/image", "sensor_msgs/msg/Image")] == [sent["image"]]
    assert recorded[("/linkvla/ego/twist", "geometry_msgs/msg/TwistStamped")] == [sent["twist"]]  # not the malformed one
    assert len(recorded[("/linkvla/plan", "nav_msgs/msg/Path")]) == 2  # as published, not written again
    assert len(recorded[("/linkvla/speed_profile", "nav_msgs/msg/Path")]) == 2
    assert len(recorded[("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray")]) >= 2  # 1 Hz and the one at stop
    assert len(recorded[("/linkvla/plan/json", "std_msgs/msg/String")]) == 2
    # two camera topics: replay asks which, and each replays to the plans made from it
    assert run_main([str(bundles["int8"]), "--replay", str(bag), "--rate", "max"]) == 2
    err = capsys.readouterr().err
    assert "2 camera topics" in err and "/linkvla/camera/image (sensor_msgs/msg/Image)" in err and "--camera-topic" in err
    for topic, planned in (("/linkvla/camera/image/compressed", json_plans[0]), ("/linkvla/camera/image", json_plans[1])):
        assert run_main([str(bundles["int8"]), "--replay", str(bag), "--rate", "max", "--camera-topic", topic]) == 0
        (line,) = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
        assert line["replay"]["tokens_equal"] and line["tokens"] == planned["tokens"], topic


def test_bad_ros_options_are_refused(capsys):
    from linkvla.apps.run import main as run_main

    with pytest.raises(SystemExit):
        run_main(["--zenoh", "--ros2", "--ros-namespace", "car0"])
    assert "--ros-namespace must be an absolute ROS namespace" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_main(["--zenoh", "--ros2", "--ros-domain", "300"])
    assert "--ros-domain must be a ROS domain id in 0..232" in capsys.readouterr().err
