"""The service as a ROS 2 node under rmw_zenoh, against a test client that behaves as an rmw_zenoh node does:
tokens, typed keys and attachments as the ros2/rmw_zenoh sources write them (docs/bridge.md, "ROS 2")."""

import json
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from linkvla.bridge import ros2
from linkvla.sim.render import road_frame

zenoh = pytest.importorskip("zenoh")
from rosbags.typesys import Stores, get_typestore  # noqa: E402

TS = get_typestore(Stores.ROS2_JAZZY)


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
    # the attachment is zenoh's serialization of (int64, int64, 16 bytes): no lengths, little-endian
    from zenoh.ext import Int64, UInt8, z_serialize

    gid = bytes(range(16))
    assert ros2.ATTACHMENT.pack(7, 123, gid) == z_serialize((Int64(7), Int64(123), tuple(UInt8(b) for b in gid))).to_bytes()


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


class RmwZenohClient:
    """What an rmw_zenoh node does on the wire: its node token, an MP token per publisher, an MS token per
    subscription, typed keys, and the 32-byte attachment on every sample."""

    def __init__(self, session):
        self.s, self.zid, self.tokens, self.seq = session, str(session.info.zid()), [], 0
        self.gid = bytes(range(16))
        self.tokens.append(session.liveliness().declare_token(f"@ros2_lv/0/{self.zid}/1/1/NN/%/%/camera_driver"))

    def _entity(self, kind, n, topic, msgtype):
        return (f"@ros2_lv/0/{self.zid}/1/{n}/{kind}/%/%/camera_driver/{ros2.mangle(topic)}/{ros2.dds_type(msgtype)}/"
                f"{TS.hash_rihs01(msgtype)}/::,10:,:,:,,")

    def publish(self, topic, msgtype, msg):
        self.tokens.append(self.s.liveliness().declare_token(self._entity("MP", 10 + len(self.tokens), topic, msgtype)))
        self.seq += 1
        self.s.put(ros2.data_key(0, topic, msgtype, TS.hash_rihs01(msgtype)), bytes(TS.serialize_cdr(msg, msgtype)),
                   attachment=ros2.ATTACHMENT.pack(self.seq, time.time_ns(), self.gid))

    def subscribe(self, topic, msgtype, out):
        self.tokens.append(self.s.liveliness().declare_token(self._entity("MS", 10 + len(self.tokens), topic, msgtype)))

        def on(sample):  # as rmw_zenoh's subscription: a sample without a valid attachment is not a ROS message
            att = sample.attachment.to_bytes() if sample.attachment is not None else b""
            if len(att) == ros2.ATTACHMENT.size:
                out.append((ros2.ATTACHMENT.unpack(att), TS.deserialize_cdr(sample.payload.to_bytes(), msgtype)))
        return self.s.declare_subscriber(f"0/{topic.strip('/')}/{ros2.dds_type(msgtype)}/*", on)


def test_the_service_is_a_ros2_node_that_plans_on_ros_frames(bundles, tmp_path, loopback):
    free_port, peer_config = loopback
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "linkvla.runtime.cli", str(bundles["int8"]), "--zenoh", "--ros2",
                             "--vehicle-id", "ros", "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"],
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
        client.publish("/linkvla/ego/twist", "geometry_msgs/msg/TwistStamped", T["geometry_msgs/msg/TwistStamped"](
            header=_header(1), twist=T["geometry_msgs/msg/Twist"](linear=v3(x=7.5, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0))))
        time.sleep(0.3)
        stamp = 1_765_000_000_123_000_000
        jpeg = np.frombuffer(cv2.imencode(".jpg", road_frame(0.002))[1].tobytes(), np.uint8)
        client.publish("/linkvla/camera/image/compressed", "sensor_msgs/msg/CompressedImage",
                       T["sensor_msgs/msg/CompressedImage"](header=_header(stamp), format="jpeg", data=jpeg))
        assert _until(lambda: plans and profiles and json_plans)
        (seq, source_ts, gid), path = plans[0]
        assert seq == 1 and abs(source_ts - time.time_ns()) < 60e9 and len(gid) == 16
        assert path.header.frame_id == "base_link" and len(path.poses) == 20
        assert path.header.stamp.sec * 10**9 + path.header.stamp.nanosec == stamp  # the camera frame's time
        np.testing.assert_allclose([[p.pose.position.x, -p.pose.position.y] for p in path.poses], json_plans[0]["path"],
                                   atol=1e-6)  # REP-103: y left
        _, profile = profiles[0]
        assert [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec - stamp for p in profile.poses] == \
            [250_000_000 * (k + 1) for k in range(10)]
        # a raw sensor_msgs/Image (rgb8) plans too
        rgb = cv2.cvtColor(road_frame(0.001), cv2.COLOR_BGR2RGB)
        client.publish("/linkvla/camera/image", "sensor_msgs/msg/Image", T["sensor_msgs/msg/Image"](
            header=_header(stamp + 10**8), height=rgb.shape[0], width=rgb.shape[1], encoding="rgb8", is_bigendian=0,
            step=rgb.shape[1] * 3, data=rgb.reshape(-1)))
        assert _until(lambda: len(plans) >= 2)
        assert plans[1][0][0] == 2 and plans[1][0][2] == gid  # the next sequence number, the same publisher
        # /diagnostics is periodic (1 Hz) and on another key than the plans: the one received last may have been
        # sent before the second plan, so wait for one that counts it
        def status():
            return {kv.key: kv.value for kv in diags[-1][1].status[0].values} if diags else {}

        assert _until(lambda: int(status().get("plans_out", 0)) >= 2)
        assert status()["health"] == "ok"
        query = list(session.get("linkvla/ros/status", timeout=2.0))
        assert json.loads(query[0].ok.payload.to_bytes())["inputs"]["speed"] == 7.5  # the ROS speed was applied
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


def test_bad_ros_options_are_refused(capsys):
    from linkvla.runtime.cli import main as run_main

    with pytest.raises(SystemExit):
        run_main(["--zenoh", "--ros2", "--ros-namespace", "car0"])
    assert "--ros-namespace must be an absolute ROS namespace" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_main(["--zenoh", "--ros2", "--ros-domain", "300"])
    assert "--ros-domain must be a ROS domain id in 0..232" in capsys.readouterr().err
