"""Recordings of drives: rosbag2 bags in MCAP storage, written and read with rosbags (docs/bridge.md, "Recording").

A recording is a rosbag2 bag as `ros2 bag record -s mcap -o DRIVE` lays it out: the directory DRIVE with
`metadata.yaml` and the MCAP file `DRIVE.mcap` (rosbag2 bag format 8: ROS 2 Iron and later read it). Foxglove opens the .mcap file; rosbag2
and rosbags open the directory. Messages are CDR with ROS 2 Humble's definitions embedded in the file, so a
reader needs no ROS installation.

What arrived as a ROS message (the service with --ros2) is recorded as it arrived: its topic, its type, its
bytes, at its receive time; so is every message the node publishes. What arrived otherwise (a JPEG on a
zenoh key, a file, a command-line input) is written as the ROS message that carries it (TOPICS). Replaying
reads this toolkit's recordings and any rosbag2 recording with one sensor_msgs CompressedImage or Image
topic (several: --camera-topic names one), and converts a raw Image when it replays it.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

# name -> (ROS topic, message type). REP-103 axes on the ROS side (x forward, y left, base_link); the plan
# JSON keeps the toolkit's ego frame (y right), as the zenoh JSON payload does.
TOPICS = {
    "camera": ("/linkvla/camera/image/compressed", "sensor_msgs/msg/CompressedImage"),
    "speed": ("/linkvla/ego/twist", "geometry_msgs/msg/TwistStamped"),  # linear.x: the ego speed, m/s
    "target": ("/linkvla/nav/target", "nav_msgs/msg/Path"),  # the navigation target points
    "command": ("/linkvla/nav/command", "std_msgs/msg/String"),
    "instruction": ("/linkvla/instruction", "std_msgs/msg/String"),
    "plan": ("/linkvla/plan", "nav_msgs/msg/Path"),  # the 20 path points
    "plan_json": ("/linkvla/plan/json", "std_msgs/msg/String"),  # the whole plan: tokens, speed waypoints, timings, validity
    "can": ("/linkvla/can/tx", "can_msgs/msg/Frame"),  # classic CAN frames as sent
    "can_fd": ("/linkvla/can/tx_fd", "ros2_socketcan_msgs/msg/FdFrame"),  # CAN FD frames as sent
}
# The CAN message types are not in rosbags' stores; their definitions as ros2_socketcan and can_msgs ship them.
CAN_TYPES = {
    "can_msgs/msg/Frame": "std_msgs/Header header\nuint32 id\nbool is_rtr\nbool is_extended\nbool is_error\nuint8 dlc\n"
                          "uint8[8] data\n",
    "ros2_socketcan_msgs/msg/FdFrame": "std_msgs/Header header\nuint32 id\nbool is_extended\nbool is_error\nuint8 len\n"
                                       "uint8[] data\n",
}
BAG_VERSION = 8
BASE_LINK, CAMERA_FRAME = "base_link", "camera_front"
CAMERA_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")


class RecordingError(ValueError):
    """A recording that cannot be written or read; the message says which file or topic and why."""


def typestore():
    """ROS 2 Humble's definitions with the CAN frame types added (a store of its own: registering changes it)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in CAN_TYPES.items():
        ts.register(get_types_from_msg(text, name))
    return ts


class Recorder:
    """Writes a drive as it happens: each frame with the inputs it was planned with, each plan, each CAN frame.

    Thread-safe: the service records frames and plans from its worker and CAN frames from its sender thread.
    Also a python-can listener (on_message_received), so it can sit beside the CAN log."""

    def __init__(self, path: str | Path):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.errors import WriterError

        self.path = Path(path)
        self._ts = typestore()
        self._lock = threading.Lock()
        try:
            self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
            self._writer.open()
        except WriterError as e:
            raise RecordingError(f"--record {self.path}: {e}; give a directory that does not exist yet") from None
        self._conn: dict[tuple[str, str], object] = {}  # (topic, type) -> connection, added on its first message
        self.counts: dict[str, int] = {}  # a TOPICS name, or the topic of a message recorded as it arrived

    def _write(self, topic: str, msgtype: str, stamp_ns: int, data: bytes, counted_as: str) -> None:
        with self._lock:
            if (conn := self._conn.get((topic, msgtype))) is None:
                conn = self._conn[topic, msgtype] = self._writer.add_connection(topic, msgtype, typestore=self._ts)
            self._writer.write(conn, stamp_ns, data)
            self.counts[counted_as] = self.counts.get(counted_as, 0) + 1

    def _put(self, name: str, stamp_ns: int, msg) -> None:
        topic, msgtype = TOPICS[name]
        self._write(topic, msgtype, stamp_ns, self._ts.serialize_cdr(msg, msgtype), name)

    def raw(self, topic: str, msgtype: str, stamp_ns: int, data: bytes) -> None:
        """A ROS message as it was on the wire: its CDR bytes unchanged, at its receive (or publish) time."""
        self._write(topic, msgtype, stamp_ns, data, topic)

    def _header(self, stamp_ns: int, frame_id: str):
        t = self._ts.types
        return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000,
                                                                               nanosec=stamp_ns % 1_000_000_000),
                                        frame_id=frame_id)

    def _path(self, stamp_ns: int, points) -> object:
        t, header = self._ts.types, self._header(stamp_ns, BASE_LINK)
        poses = [t["geometry_msgs/msg/PoseStamped"](header=header, pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(x), y=-float(y), z=0.0),  # y right -> REP-103 y left
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))) for x, y in points]
        return t["nav_msgs/msg/Path"](header=header, poses=poses)

    def frame(self, stamp_ns: int, image: np.ndarray, encoded: bytes | None, inputs: dict | None) -> None:
        """A camera frame (its JPEG / PNG bytes as received, else the image as lossless PNG) and the inputs
        it is planned with (speed, target or command, instruction), unless None: the service under --ros2
        records inputs as they arrived, and the plan's JSON holds the ones it used."""
        t = self._ts.types
        fmt = "jpeg" if encoded is not None and encoded[:2] == b"\xff\xd8" else "png"
        if encoded is None or (fmt == "png" and encoded[:4] != b"\x89PNG"):
            encoded = cv2.imencode(".png", image)[1].tobytes()
        self._put("camera", stamp_ns, t["sensor_msgs/msg/CompressedImage"](
            header=self._header(stamp_ns, CAMERA_FRAME), format=fmt, data=np.frombuffer(encoded, np.uint8)))
        if inputs is None:
            return
        v3 = t["geometry_msgs/msg/Vector3"]
        self._put("speed", stamp_ns, t["geometry_msgs/msg/TwistStamped"](
            header=self._header(stamp_ns, BASE_LINK),
            twist=t["geometry_msgs/msg/Twist"](linear=v3(x=float(inputs["speed"]), y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0))))
        if inputs.get("target") is not None:
            self._put("target", stamp_ns, self._path(stamp_ns, np.asarray(inputs["target"], np.float64).reshape(-1, 2)))
        for name in ("command", "instruction"):
            if inputs.get(name):
                self._put(name, stamp_ns, t["std_msgs/msg/String"](data=inputs[name]))

    def plan(self, stamp_ns: int, record: dict, inputs: dict | None = None, path: bool = True) -> None:
        """The plan of the frame stamped `stamp_ns`, as JSON with the inputs it was planned with, and its path as
        nav_msgs/Path unless `path` is False (a ROS node's own Path is recorded as it published it)."""
        if path:
            self._put("plan", stamp_ns, self._path(stamp_ns, record["path"]))
        body = {"stamp_ns": stamp_ns, **record, **({"inputs": inputs} if inputs is not None else {})}
        self._put("plan_json", stamp_ns, self._ts.types["std_msgs/msg/String"](data=json.dumps(body)))

    def on_message_received(self, msg) -> None:
        """A CAN frame as sent (python-can Message), at its own timestamp."""
        t, stamp_ns = self._ts.types, int(msg.timestamp * 1e9)
        data = np.frombuffer(bytes(msg.data), np.uint8)
        if msg.is_fd or len(data) > 8:
            self._put("can_fd", stamp_ns, t["ros2_socketcan_msgs/msg/FdFrame"](
                header=self._header(stamp_ns, str(msg.channel or "")), id=msg.arbitration_id,
                is_extended=msg.is_extended_id, is_error=msg.is_error_frame, len=len(data), data=data))
        else:
            self._put("can", stamp_ns, t["can_msgs/msg/Frame"](
                header=self._header(stamp_ns, str(msg.channel or "")), id=msg.arbitration_id, is_rtr=msg.is_remote_frame,
                is_extended=msg.is_extended_id, is_error=msg.is_error_frame, dlc=len(data),
                data=np.pad(data, (0, 8 - len(data)))))

    def close(self) -> None:
        with self._lock:
            self._writer.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class RecordedFrame:
    stamp_ns: int
    image: np.ndarray  # (H, W, 3) uint8 BGR
    inputs: dict  # speed, target, command, instruction as recorded (None where the recording has none)
    plan: dict | None = field(default=None)  # the plan recorded for this frame, if any
    log_ns: int = 0  # when the recording logged it


def read_recording(path: str | Path, camera_topic: str | None = None) -> Iterator[RecordedFrame]:
    """The frames of a rosbag2 recording's camera topic in time order, each with the plan recorded for it and
    the inputs that plan used (else the latest inputs recorded at or before the frame; None where the
    recording has none: the caller's defaults apply). No camera_topic: the recording's one CompressedImage or
    Image topic."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2.errors import ReaderError

    path = Path(path)
    try:
        reader = AnyReader([path], default_typestore=typestore())
        reader.open()
    except (ReaderError, OSError) as e:
        raise RecordingError(f"--replay {path}: not a readable rosbag2 recording ({e})") from None
    try:
        camera_topic = _camera_topic(path, reader.connections, camera_topic)
        plans = {}  # frame stamp -> plan: a plan's log time may come before its frame's (other clocks)
        plan_conns = [c for c in reader.connections if (c.topic, c.msgtype) == TOPICS["plan_json"]]
        for conn, _, raw in reader.messages(connections=plan_conns) if plan_conns else ():  # [] would be every topic
            record = json.loads(reader.deserialize(raw, conn.msgtype).data)
            plans[record.get("stamp_ns")] = record
        topics = {topic: name for name, (topic, _) in TOPICS.items() if name in ("speed", "target", "command", "instruction")}
        topics[camera_topic] = "camera"
        conns = [c for c in reader.connections if c.topic in topics]
        inputs: dict = {"speed": None, "target": None, "command": None, "instruction": None}
        pending: RecordedFrame | None = None  # held until the inputs of its log time have been read
        for conn, stamp, raw in reader.messages(connections=conns):
            if pending is not None and stamp > pending.log_ns:
                yield _with_plan(pending, plans)
                pending = None
            name, msg = topics[conn.topic], reader.deserialize(raw, conn.msgtype)
            if name == "camera":
                if (image := _camera_image(msg, conn.msgtype)) is not None:  # a corrupt frame is skipped, as the service drops it
                    pending = RecordedFrame(_stamp(msg.header, stamp), image, dict(inputs), log_ns=stamp)
            elif name == "speed":
                inputs["speed"] = float(msg.twist.linear.x)
            elif name == "target":
                inputs["target"] = [[p.pose.position.x, -p.pose.position.y] for p in msg.poses]
                inputs["command"] = None
            elif name in ("command", "instruction"):
                inputs[name] = msg.data or None
                if name == "command":
                    inputs["target"] = None
            if pending is not None and name != "camera":
                pending.inputs = dict(inputs)  # recorded with the frame, at its time
        if pending is not None:
            yield _with_plan(pending, plans)
    finally:
        reader.close()


def _camera_topic(path: Path, connections, wanted: str | None) -> str:
    cameras = sorted({(c.topic, c.msgtype) for c in connections if c.msgtype in CAMERA_TYPES})
    if wanted is not None:
        if wanted in (topic for topic, _ in cameras):
            return wanted
        have = sorted(f"{c.topic} ({c.msgtype})" for c in connections)
        raise RecordingError(f"--replay {path}: no {' or '.join(CAMERA_TYPES)} topic {wanted}; it has {have}")
    if len({topic for topic, _ in cameras}) == 1:
        return cameras[0][0]
    if not cameras:
        have = sorted(f"{c.topic} ({c.msgtype})" for c in connections)
        raise RecordingError(f"--replay {path}: no {' or '.join(CAMERA_TYPES)} topic to plan on; it has {have}")
    raise RecordingError(f"--replay {path}: it has {len(cameras)} camera topics, "
                         f"{', '.join(f'{t} ({m})' for t, m in cameras)}: choose one with --camera-topic")


def _camera_image(msg, msgtype: str) -> np.ndarray | None:
    """The BGR image of a recorded camera message, or None where it does not decode."""
    if msgtype == "sensor_msgs/msg/Image":
        from .payloads import MalformedPayload
        from .ros2 import image_to_bgr

        try:
            return image_to_bgr(msg)
        except MalformedPayload:
            return None
    return cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_COLOR)


def _with_plan(frame: RecordedFrame, plans: dict) -> RecordedFrame:
    frame.plan = plans.get(frame.stamp_ns)
    if frame.plan is not None and frame.plan.get("inputs") is not None:
        frame.inputs = dict(frame.plan["inputs"])  # what it was planned with, wherever those inputs came from
    return frame


def _stamp(header, fallback_ns: int) -> int:
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return ns or fallback_ns


def compare(plan: dict, recorded: dict) -> dict:
    """How a re-plan differs from the recorded one: token agreement and waypoint deviation in metres."""
    a, b = np.asarray(plan["tokens"]), np.asarray(recorded["tokens"])
    pts = lambda r: np.asarray(r["path"] + r["speed_waypoints"], np.float64)  # noqa: E731
    dev = np.linalg.norm(pts(plan) - pts(recorded), axis=1)
    return {"tokens_equal": bool(np.array_equal(a, b)), "token_agreement": round(float((a == b).mean()), 4),
            "deviation_m": {"mean": round(float(dev.mean()), 3), "max": round(float(dev.max()), 3)}}
