"""The service as a ROS 2 node under rmw_zenoh, without ROS installed (docs/bridge.md, "ROS 2").

rmw_zenoh (ROS 2 Jazzy and later) maps each ROS entity onto zenoh as written down in the ros2/rmw_zenoh
sources (rmw_zenoh_cpp/src/detail/liveliness_utils.cpp, attachment_helpers.cpp, qos.cpp):
- data on `<domain>/<topic without its outer slashes>/<pkg>::msg::dds_::<Type>_/<type hash>`, CDR with its
  encapsulation header; the type hash is RIHS01 of the message definition (rosbags computes it);
- every sample with an attachment, zenoh's own serializer (zenoh.ext) on (int64 sequence number, int64 source
  timestamp in ns, the 16-byte publisher gid as a byte sequence): 8 + 8 + 1 (the length, LEB128) + 16 = 33
  bytes, little-endian (attachment_helpers.cpp, AttachmentData::serialize_to_zbytes);
- liveliness tokens for discovery: `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/
  <namespace>/<node>[/<topic>/<type>/<hash>/<qos>]`, names with '/' mangled to '%', QoS as
  `reliability:durability:history,depth:deadline s,ns:lifespan s,ns:liveliness,lease s,ns`, each field
  empty where it equals rmw_zenoh's default (reliable, volatile, keep last 42, infinite durations, automatic).
"""

from __future__ import annotations

import hashlib
import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import payloads

ADMIN_SPACE = "@ros2_lv"
GID_SIZE = 16  # RMW_GID_STORAGE_SIZE (rmw/types.h) since ROS 2 Iron
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE  # what zenoh's serializer makes of (int64, int64, 16-byte sequence)
# rmw_zenoh's defaults (qos.cpp); a field equal to them is left empty in the token.
RELIABLE, BEST_EFFORT, VOLATILE, KEEP_LAST = 1, 2, 2, 1
DEFAULT_QOS = {"reliability": RELIABLE, "durability": VOLATILE, "history": KEEP_LAST, "depth": 42}
SENSOR_QOS = {"reliability": BEST_EFFORT, "durability": VOLATILE, "history": KEEP_LAST, "depth": 5}  # REP-2003 sensor data
PLAN_QOS = {"reliability": RELIABLE, "durability": VOLATILE, "history": KEEP_LAST, "depth": 10}


@dataclass(frozen=True)
class RosTopics:
    """The node's ROS names (`--ros-namespace` prefixes the relative ones)."""

    plan: str = "linkvla/plan"  # nav_msgs/msg/Path, the 20 path points
    speed_profile: str = "linkvla/speed_profile"  # nav_msgs/msg/Path, the 10 speed waypoints, each pose stamped at its time
    diagnostics: str = "/diagnostics"  # diagnostic_msgs/msg/DiagnosticArray, 1 Hz
    camera: str = "linkvla/camera/image/compressed"  # sensor_msgs/msg/CompressedImage in
    camera_raw: str = "linkvla/camera/image"  # sensor_msgs/msg/Image (bgr8, rgb8) in
    speed: str = "linkvla/ego/twist"  # geometry_msgs/msg/TwistStamped in: linear.x, m/s
    target: str = "linkvla/nav/target"  # nav_msgs/msg/Path in: target points, base_link, REP-103
    command: str = "linkvla/nav/command"  # std_msgs/msg/String in
    instruction: str = "linkvla/instruction"  # std_msgs/msg/String in


def mangle(name: str) -> str:
    return name.replace("/", "%")


def dds_type(msgtype: str) -> str:
    """nav_msgs/msg/Path -> nav_msgs::msg::dds_::Path_ (the name rmw_zenoh uses, after ROS 2's DDS mapping)."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def qos_string(qos: dict) -> str:
    """rmw_zenoh's QoS field of a liveliness token (liveliness_utils.cpp, qos_to_keyexpr)."""
    def field(key):
        return "" if qos[key] == DEFAULT_QOS[key] else str(qos[key])
    return f"{field('reliability')}:{field('durability')}:{field('history')},{field('depth')}:,:,:,,"


def full_name(namespace: str, topic: str) -> str:
    """A ROS name made absolute under the node's namespace (/linkvla/plan, /diagnostics)."""
    return topic if topic.startswith("/") else f"{namespace.rstrip('/')}/{topic}"


def data_key(domain: int, topic: str, msgtype: str, type_hash: str) -> str:
    return f"{domain}/{topic.strip('/')}/{dds_type(msgtype)}/{type_hash}"


def entity_token(domain: int, zid: str, node_id: int, entity_id: int, kind: str, namespace: str, node: str,
                 topic: str | None = None, msgtype: str | None = None, type_hash: str | None = None,
                 qos: dict | None = None, enclave: str = "/") -> str:
    """A liveliness token: a node's (kind NN, entity_id = node_id), or a publisher's (MP) or subscription's (MS)
    with its absolute topic, type, type hash and QoS (liveliness_utils.cpp, Entity::keyexpr)."""
    parts = [ADMIN_SPACE, str(domain), zid, str(node_id), str(entity_id), kind, mangle(enclave), mangle(namespace),
             mangle(node)]
    if topic is not None:
        parts += [mangle(topic), dds_type(msgtype), type_hash, qos_string(qos)]
    return "/".join(parts)


def write_attachment(seq: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The attachment rmw_zenoh puts on every sample, written by zenoh's own serializer."""
    from zenoh.ext import Int64, z_serialize

    return z_serialize((Int64(seq), Int64(source_timestamp_ns), bytes(gid))).to_bytes()


def read_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp ns, gid) of a ROS publisher's attachment, or MalformedPayload saying
    what was expected (an older 32-byte attachment without the gid's length is one)."""
    import zenoh
    from zenoh.ext import Int64, ZDeserializeError, z_deserialize

    expected = (f"expected rmw_zenoh's {ATTACHMENT_SIZE}-byte attachment (int64 sequence number, int64 source "
                f"timestamp, {GID_SIZE}-byte gid, in zenoh's serialization)")
    try:
        seq, stamp, gid = z_deserialize(tuple[Int64, Int64, bytes], zenoh.ZBytes(data))
    except ZDeserializeError:
        raise payloads.MalformedPayload(f"attachment of {len(data)} bytes does not deserialize: {expected}") from None
    if len(gid) != GID_SIZE or len(data) != ATTACHMENT_SIZE:  # zenoh's deserializer leaves trailing bytes unread
        raise payloads.MalformedPayload(f"attachment of {len(data)} bytes with a {len(gid)}-byte gid: {expected}")
    return int(seq), int(stamp), bytes(gid)


# tap(topic, message type, time ns, CDR bytes): each message the node receives (well-formed) or publishes
Tap = Callable[[str, str, int, bytes], None]


class Ros2Node:
    """Tokens, typed publishers with attachments, and typed subscriptions that feed the service's inputs."""

    def __init__(self, session, *, domain: int = 0, namespace: str = "/", name: str = "linkvla",
                 topics: RosTopics = RosTopics(), tap: Tap | None = None):
        from rosbags.typesys import Stores, get_typestore

        self.session, self.domain, self.namespace, self.name, self.topics = session, domain, namespace, name, topics
        self.tap = tap  # the recorder's: messages as they were on the wire
        self.ts = get_typestore(Stores.ROS2_JAZZY)
        self.zid = str(session.info.zid())
        self._ids = itertools.count(1)
        self.node_id = next(self._ids)
        self._tokens, self._pubs, self._subs = [], {}, []
        self._lock = threading.Lock()
        self._token(self._entity("NN", self.node_id))

    # ---- names ---------------------------------------------------------------------------------------
    def _entity(self, kind: str, entity_id: int, topic: str | None = None, msgtype: str | None = None,
                qos: dict | None = None) -> str:
        return entity_token(self.domain, self.zid, self.node_id, entity_id, kind, self.namespace, self.name, topic,
                            msgtype, None if msgtype is None else self.ts.hash_rihs01(msgtype), qos)

    def _token(self, key: str) -> None:
        self._tokens.append(self.session.liveliness().declare_token(key))

    # ---- publishing ----------------------------------------------------------------------------------
    def advertise(self, role: str, topic: str, msgtype: str, qos: dict = PLAN_QOS) -> None:
        topic = full_name(self.namespace, topic)
        token = self._entity("MP", next(self._ids), topic, msgtype, qos)
        gid = hashlib.blake2b(token.encode(), digest_size=16).digest()  # rmw_zenoh: XXH3-128 of the token; any stable id serves
        pub = self.session.declare_publisher(data_key(self.domain, topic, msgtype, self.ts.hash_rihs01(msgtype)))
        self._pubs[role] = {"pub": pub, "type": msgtype, "gid": gid, "seq": 0, "topic": topic}
        self._token(token)

    def publish(self, role: str, msg) -> None:
        p = self._pubs[role]
        with self._lock:
            p["seq"] += 1
            seq = p["seq"]
        data, now = bytes(self.ts.serialize_cdr(msg, p["type"])), time.time_ns()
        p["pub"].put(data, attachment=write_attachment(seq, now, p["gid"]))
        if self.tap is not None:
            self.tap(p["topic"], p["type"], now, data)

    # ---- subscribing ---------------------------------------------------------------------------------
    def subscribe(self, topic: str, msgtype: str, callback, qos: dict = DEFAULT_QOS) -> None:
        """callback(message, payload bytes, error); any type hash (Humble publishes TypeHashNotSupported). A
        sample whose attachment is not rmw_zenoh's, or whose CDR is not a `msgtype`, comes with message None
        and the error; one without an attachment (a plain zenoh put on the key) is taken."""
        topic = full_name(self.namespace, topic)
        key = f"{self.domain}/{topic.strip('/')}/{dds_type(msgtype)}/*"

        def on_sample(sample):
            payload, received = sample.payload.to_bytes(), time.time_ns()
            try:
                if sample.attachment is not None:
                    read_attachment(sample.attachment.to_bytes())
            except payloads.MalformedPayload as e:
                callback(None, payload, f"{topic}: {e}")
                return
            try:
                msg = self.ts.deserialize_cdr(payload, msgtype)
            except Exception as e:  # noqa: BLE001 - rosbags raises assorted errors on a malformed CDR
                callback(None, payload, f"{topic}: not a {msgtype} ({type(e).__name__}: {e})")
                return
            if self.tap is not None:
                self.tap(topic, msgtype, received, payload)
            callback(msg, payload, None)

        self._subs.append(self.session.declare_subscriber(key, on_sample))
        self._token(self._entity("MS", next(self._ids), topic, msgtype, qos))

    def close(self) -> None:
        for t in self._tokens:
            t.undeclare()
        for s in self._subs:
            s.undeclare()
        for p in self._pubs.values():
            p["pub"].undeclare()

    # ---- messages ------------------------------------------------------------------------------------
    def header(self, stamp_ns: int, frame_id: str = "base_link"):
        t = self.ts.types
        return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000,
                                                                               nanosec=stamp_ns % 1_000_000_000),
                                        frame_id=frame_id)

    def path(self, stamp_ns: int, points, dt_ns: int = 0):
        """nav_msgs/Path in base_link, REP-103 axes (y left); pose k stamped stamp + (k + 1) dt when dt is given."""
        t = self.ts.types
        poses = [t["geometry_msgs/msg/PoseStamped"](
            header=self.header(stamp_ns + (k + 1) * dt_ns) if dt_ns else self.header(stamp_ns),
            pose=t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=float(x), y=-float(y), z=0.0),
                                             orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
            for k, (x, y) in enumerate(points)]
        return t["nav_msgs/msg/Path"](header=self.header(stamp_ns), poses=poses)

    def diagnostics(self, status: dict):
        """One DiagnosticStatus of the service: OK, WARN after deadline misses or errors, ERROR when stopping."""
        t = self.ts.types
        DS = t["diagnostic_msgs/msg/DiagnosticStatus"]
        level = DS.OK
        if status.get("deadline_misses") or status.get("last_error"):
            level = DS.WARN
        if status.get("health") != "ok":
            level = DS.ERROR
        keys = ("health", "plans_out", "frames_in", "frames_dropped", "malformed", "plan_errors", "deadline_misses",
                "last_latency_ms", "last_error")
        values = [t["diagnostic_msgs/msg/KeyValue"](key=k, value=str(status.get(k, ""))) for k in keys]
        message = status.get("last_error") or ("planning" if level == DS.OK else "degraded")
        return t["diagnostic_msgs/msg/DiagnosticArray"](
            header=self.header(time.time_ns(), ""),
            status=[DS(level=np.uint8(level), name=f"{self.name}: planner", message=str(message),
                       hardware_id=self.zid, values=values)])


def image_to_bgr(msg) -> np.ndarray:
    """sensor_msgs/Image (bgr8 or rgb8) -> (H, W, 3) uint8 BGR, or MalformedPayload saying what was expected."""
    if msg.encoding not in ("bgr8", "rgb8"):
        raise payloads.MalformedPayload(f"sensor_msgs/Image encoding {msg.encoding!r}; expected bgr8 or rgb8")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, np.uint8)
    if h < 2 or w < 2 or step < 3 * w or data.size < h * step:
        raise payloads.MalformedPayload(f"sensor_msgs/Image {w} x {h}, step {step}: {data.size} bytes do not fit")
    img = data[: h * step].reshape(h, step)[:, : 3 * w].reshape(h, w, 3)
    return np.ascontiguousarray(img[:, :, ::-1] if msg.encoding == "rgb8" else img)
