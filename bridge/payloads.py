"""Payload formats on zenoh: what comes in (frames, speed, navigation, instruction) and what goes out (plans).

Camera frames on one key, the format told by the payload's first bytes:
    JPEG (FF D8) or PNG (89 50 4E 47)   decoded with OpenCV; sequence number and stamp from the attachment
    raw BGR                              RAW_HEADER then H * W * 3 bytes, rows top to bottom
    ROS 2 sensor_msgs/msg/CompressedImage in CDR (what rmw_zenoh and zenoh-bridge-ros2dds carry)
Attachment of a JPEG / PNG sample (optional): ATTACHMENT, sequence number and stamp.

Plans out: JSON (Plan.to_dict plus frame seq, stamps, latency), the binary PLAN layout, and ROS 2
nav_msgs/msg/Path in CDR, in REP-103 axes (x forward, y left: y is negated from the plan's y-right).
"""

from __future__ import annotations

import functools
import json
import math
import struct
from dataclasses import dataclass

import cv2
import numpy as np

RAW_MAGIC = b"LVRW"
RAW_HEADER = struct.Struct("<4sBxHHIQ")  # magic, version 1, pad, width, height, seq u32, stamp_ns u64 (22 bytes)
ATTACHMENT = struct.Struct("<IQ")  # seq u32, stamp_ns u64
PLAN_MAGIC = b"LVPL"
PLAN_HEADER = struct.Struct("<4sBBBBIQQIff")  # magic, version 1, valid, n_path, n_speed, seq, frame ns, plan ns, latency us, desired speed, heading
MAX_FRAME_BYTES = 20 * 1024 * 1024
MAX_TARGET_POINTS = 8  # a navigation input is a few route points; more is a sender's bug


class MalformedPayload(ValueError):
    """A payload that is not what its key carries; it is counted and dropped."""


@functools.lru_cache(maxsize=1)
def _typestore():
    """The ROS 2 Humble message definitions (rosbags ships them; no ROS installation needed)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


@dataclass(frozen=True)
class Frame:
    image: np.ndarray  # (H, W, 3) uint8 BGR
    seq: int | None  # None: the sender gave none; the service numbers frames itself
    stamp_ns: int | None
    kind: str  # jpeg, png, raw, ros


def decode_frame(payload: bytes, attachment: bytes | None = None) -> Frame:
    if len(payload) > MAX_FRAME_BYTES:
        raise MalformedPayload(f"frame of {len(payload)} bytes is over the {MAX_FRAME_BYTES} byte limit")
    if payload[:2] == b"\xff\xd8" or payload[:4] == b"\x89PNG":
        seq = stamp = None
        if attachment:
            if len(attachment) != ATTACHMENT.size:
                raise MalformedPayload(f"frame attachment must be {ATTACHMENT.size} bytes (seq u32, stamp_ns u64)")
            seq, stamp = ATTACHMENT.unpack(attachment)
        return Frame(_imdecode(payload), seq, stamp, "jpeg" if payload[0] == 0xFF else "png")
    if payload[:4] == RAW_MAGIC:
        if len(payload) < RAW_HEADER.size:
            raise MalformedPayload(f"raw frame shorter than its {RAW_HEADER.size}-byte header")
        _, version, w, h, seq, stamp = RAW_HEADER.unpack_from(payload)
        if version != 1:
            raise MalformedPayload(f"raw frame header version {version}, expected 1")
        want = RAW_HEADER.size + w * h * 3
        if len(payload) != want or w < 2 or h < 2:
            raise MalformedPayload(f"raw frame {w} x {h} needs {want} bytes, got {len(payload)}")
        img = np.frombuffer(payload, np.uint8, offset=RAW_HEADER.size).reshape(h, w, 3)
        return Frame(img, seq, stamp, "raw")
    return _decode_ros(payload)


def _imdecode(data: bytes | np.ndarray) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise MalformedPayload("image payload cannot be decoded (truncated or corrupt JPEG / PNG)")
    return img


def _decode_ros(payload: bytes) -> Frame:
    from rosbags.serde import SerdeError

    try:
        msg = _typestore().deserialize_cdr(payload, "sensor_msgs/msg/CompressedImage")
    except (SerdeError, ValueError, IndexError, struct.error, UnicodeDecodeError) as e:
        raise MalformedPayload(f"payload is neither JPEG, PNG, raw (LVRW) nor a CDR CompressedImage: {e}") from None
    stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    return Frame(_imdecode(np.asarray(msg.data, np.uint8)), None, stamp, "ros")


def encode_raw(image: np.ndarray, seq: int, stamp_ns: int) -> bytes:
    h, w = image.shape[:2]
    return RAW_HEADER.pack(RAW_MAGIC, 1, w, h, seq, stamp_ns) + np.ascontiguousarray(image, np.uint8).tobytes()


def encode_ros_image(jpeg: bytes, stamp_ns: int, frame_id: str = "camera_front") -> bytes:
    ts = _typestore()
    T, H, CI = (ts.types[n] for n in ("builtin_interfaces/msg/Time", "std_msgs/msg/Header", "sensor_msgs/msg/CompressedImage"))
    msg = CI(header=H(stamp=T(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000), frame_id=frame_id),
             format="jpeg", data=np.frombuffer(jpeg, np.uint8))
    return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage"))


# ---- scalar inputs ----------------------------------------------------------------------------------
def _text(payload: bytes, what: str) -> str:
    try:
        return payload.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise MalformedPayload(f"{what} must be UTF-8 text") from None


def _number(value) -> float:
    """A JSON number; JSON's true / false are not numbers here, though Python's float() would take them."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"not a number: {value!r}")
    return float(value)


def decode_speed(payload: bytes) -> float:
    """'6.5' or {"speed": 6.5}, m/s."""
    text = _text(payload, "speed")
    try:
        value = _number(json.loads(text)["speed"]) if text.startswith("{") else float(text)
    except (ValueError, KeyError, TypeError):
        raise MalformedPayload(f'speed must be a number of m/s or {{"speed": v}}, got {text[:40]!r}') from None
    if not (math.isfinite(value) and 0.0 <= value <= 100.0):
        raise MalformedPayload(f"speed {value} outside 0..100 m/s")
    return value


def decode_target(payload: bytes) -> tuple[tuple[float, float], ...]:
    """The navigation target points, metres, ego frame (x forward, y right), nearest first:
    'x,y', [x, y] or {"x": .., "y": ..} for one point; 'x1,y1;x2,y2' or [[x1, y1], [x2, y2]] for several (the model was
    trained with two: the route points about 20 and 36 m ahead)."""
    text = _text(payload, "target")
    expected = ('target must be "x,y", "x1,y1;x2,y2", {"x": .., "y": ..} or [[x1, y1], [x2, y2]] in metres, '
                f"got {text[:60]!r}")
    try:
        if text.startswith("{"):
            d = json.loads(text)
            points = [(_number(d["x"]), _number(d["y"]))]
        elif text.startswith("["):
            items = json.loads(text)
            if len(items) == 2 and not any(isinstance(v, list) for v in items):
                items = [items]  # [x, y]: one point
            points = [(_number(x), _number(y)) for x, y in items]
        else:
            points = [tuple(float(v) for v in pair.split(",")) for pair in text.split(";")]
    except (ValueError, KeyError, TypeError):
        raise MalformedPayload(expected) from None
    if not points or any(len(p) != 2 for p in points):
        raise MalformedPayload(expected)
    if len(points) > MAX_TARGET_POINTS:
        raise MalformedPayload(f"target has {len(points)} points; at most {MAX_TARGET_POINTS} are read")
    if not all(math.isfinite(v) for p in points for v in p):
        raise MalformedPayload("target must be finite")
    return tuple(points)


def decode_text(payload: bytes, what: str, limit: int = 500) -> str:
    text = _text(payload, what)
    if len(text) > limit:
        raise MalformedPayload(f"{what} longer than {limit} characters")
    return text


# ---- plans out ----------------------------------------------------------------------------------------
def plan_json(record: dict) -> bytes:
    return json.dumps(record, separators=(",", ":")).encode()


def plan_binary(record: dict) -> bytes:
    pts = np.asarray(record["path"] + record["speed_waypoints"], np.float32)
    head = PLAN_HEADER.pack(PLAN_MAGIC, 1, int(record["valid"]), len(record["path"]), len(record["speed_waypoints"]),
                            record["seq"] & 0xFFFFFFFF, record["frame_stamp_ns"], record["plan_stamp_ns"],
                            min(int(record["latency_ms"] * 1000), 0xFFFFFFFF), record["controls"]["desired_speed"],
                            record["controls"]["heading"])
    return head + pts.tobytes()


def decode_plan_binary(payload: bytes) -> dict:
    fields = PLAN_HEADER.unpack_from(payload)
    magic, version, valid, n_path, n_speed, seq, frame_ns, plan_ns, latency_us, desired, heading = fields
    if magic != PLAN_MAGIC or version != 1:
        raise MalformedPayload("not a version 1 LVPL plan")
    pts = np.frombuffer(payload, np.float32, offset=PLAN_HEADER.size).reshape(-1, 2)
    return {"valid": bool(valid), "seq": seq, "frame_stamp_ns": frame_ns, "plan_stamp_ns": plan_ns,
            "latency_ms": latency_us / 1000, "desired_speed": desired, "heading": heading,
            "path": pts[:n_path], "speed_waypoints": pts[n_path : n_path + n_speed]}


def plan_ros_path(record: dict, frame_id: str = "base_link") -> bytes:
    """nav_msgs/msg/Path of the 20 path points, REP-103 axes (y left), stamped with the camera frame's time."""
    ts = _typestore()
    t = ts.types
    ns = record["frame_stamp_ns"]
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                                      frame_id=frame_id)
    poses = []
    for x, y in record["path"]:
        pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=float(x), y=-float(y), z=0.0),
                                           orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
        poses.append(t["geometry_msgs/msg/PoseStamped"](header=header, pose=pose))
    return bytes(ts.serialize_cdr(t["nav_msgs/msg/Path"](header=header, poses=poses), "nav_msgs/msg/Path"))


def decode_ros_path(payload: bytes) -> np.ndarray:
    msg = _typestore().deserialize_cdr(payload, "nav_msgs/msg/Path")
    return np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses])
