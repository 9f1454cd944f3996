"""`linkvla-run --zenoh`: the planner as a service. Frames and inputs in over zenoh, plans out over zenoh and CAN.

Keys under a prefix (default linkvla/<vehicle id>):
    in   camera (JPEG, PNG, raw LVRW or ROS CompressedImage CDR), ego/speed, nav/target, nav/command, instruction
    out  plan (JSON), plan/bin (binary layout), plan/ros (nav_msgs/Path CDR), alive (liveliness token),
         status (queryable: health and counters)

Newest-frame semantics: the subscriber only parks the newest sample in a one-slot mailbox; a frame that
arrives while a plan runs replaces the parked one, which is counted as dropped. The worker thread decodes,
plans and publishes. Nothing a sender does can stop the service: malformed payloads are counted and
dropped with the reason kept in the status.

Inputs are checked when they arrive, not when a frame is planned: an update is applied to a copy of the
state and taken only if the whole state still makes a prompt (Engine.check_inputs: speed in range, exactly
one navigation input, a target on the action grid, text without the tokenizer's special tokens); else it is
counted as malformed and the previous state stays. So no accepted input can make later frames fail.

One ordered input stream: zenoh-python runs each subscriber's callbacks on that subscriber's own thread, so
samples on different keys, one subscriber each, can be applied in another order than they were sent. One
subscriber on `<prefix>/**` takes every input key (and the camera, when it is under the prefix), so updates
are applied one at a time in the order they arrive: the later input always wins.
"""

from __future__ import annotations

import contextlib
import json
import sys
import threading
import time
from dataclasses import asdict, dataclass, field

from linkvla.core.can_layout import INVALID_PLAN, VALID
from linkvla.core.prompt import PromptError
from linkvla.core.schedule import SPEED_INTERVAL_S
from linkvla.runtime.emit import Emitted, plan_and_emit
from linkvla.runtime.engine import Engine

from . import payloads
from .canbus import CanSender, PlanFrameInput
from .config import NO_INPUTS_YET, InitialState, ServiceConfig


@dataclass
class Counters:
    frames_in: int = 0
    frames_dropped: int = 0  # replaced in the mailbox before a plan took them
    malformed: int = 0
    plans_out: int = 0
    plan_errors: int = 0
    deadline_misses: int = 0
    last_latency_ms: float | None = None
    last_error: str | None = None
    by_kind: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Keys:
    camera: str
    speed: str
    target: str
    command: str
    instruction: str
    plan: str
    plan_bin: str
    plan_ros: str
    alive: str
    status: str
    inputs: str  # the one subscription that takes every input key in order: <prefix>/**

    @classmethod
    def under(cls, prefix: str, camera: str | None = None) -> "Keys":
        p = prefix.rstrip("/")
        return cls(camera=camera or f"{p}/camera", speed=f"{p}/ego/speed", target=f"{p}/nav/target",
                   command=f"{p}/nav/command", instruction=f"{p}/instruction", plan=f"{p}/plan",
                   plan_bin=f"{p}/plan/bin", plan_ros=f"{p}/plan/ros", alive=f"{p}/alive", status=f"{p}/status",
                   inputs=f"{p}/**")


def apply_input(state: dict, name: str, value) -> dict:
    """The input state after one update (a new dict): a target replaces the command and a non-empty command
    the target; an empty command or instruction (value None) clears that input."""
    new = dict(state, **{name: value})
    if name == "target":
        new["command"] = None
    elif name == "command" and value is not None:
        new["target"] = None
    return new


class PlanService:
    def __init__(self, engine: Engine, session, keys: Keys, *, sender: CanSender | None = None, plan: str = "c2f",
                 cot: bool = False, initial: InitialState = NO_INPUTS_YET, recorder=None, ros2=None):
        self.engine, self.session, self.keys, self.sender, self.plan_kind = engine, session, keys, sender, plan
        self.cot = cot
        self.recorder = recorder  # bridge/recording.Recorder: each planned frame, its inputs and its plan; under
        # --ros2 also every ROS message as it arrived and as the node published it
        self.ros2_options = ros2  # bridge/config.Ros2Options: also a ROS 2 node under rmw_zenoh
        self.ros = None
        self.counters = Counters()
        if sender is not None:
            sender.counters = self.counters
        self._cond = threading.Condition()
        self._mailbox: tuple | None = None
        self._stop = threading.Event()
        self._inputs = {"speed": initial.speed, "target": initial.target, "command": initial.command,
                        "instruction": initial.instruction}
        engine.check_inputs(**self._inputs)  # PromptError: a service that could never plan does not start
        k = keys
        self._parsers = {k.speed: ("speed", payloads.decode_speed), k.target: ("target", payloads.decode_target),
                         k.command: ("command", lambda b: payloads.decode_text(b, "command") or None),
                         k.instruction: ("instruction", lambda b: payloads.decode_text(b, "instruction") or None)}
        self._outputs = {k.plan, k.plan_bin, k.plan_ros, k.status}
        self._seq = 0
        self._trajectory_id = 0
        self._entities: list = []
        self._worker = threading.Thread(target=self._run, name="linkvla-plan", daemon=True)
        self.started = time.time()

    # ---- lifecycle -----------------------------------------------------------------------------------
    def start(self) -> "PlanService":
        import zenoh

        s, k = self.session, self.keys
        # remote samples only: the plan keys under the same prefix are this service's own output
        self._entities = [s.declare_subscriber(k.inputs, self._on_sample, allowed_origin=zenoh.Locality.REMOTE),
                          s.declare_queryable(k.status, self._on_status)]
        self._camera_expr = zenoh.KeyExpr(k.camera)  # it may be a pattern (--camera-key)
        if not zenoh.KeyExpr(k.inputs).includes(self._camera_expr):
            self._entities.append(s.declare_subscriber(k.camera, self._on_frame))
        out = dict(congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.INTERACTIVE_HIGH,
                   express=True, reliability=zenoh.Reliability.RELIABLE)
        self._pub = {name: s.declare_publisher(key, **out) for name, key in
                     (("json", k.plan), ("bin", k.plan_bin), ("ros", k.plan_ros))}
        self._token = s.liveliness().declare_token(k.alive)
        if self.ros2_options is not None:
            self._start_ros2()
        self._worker.start()
        return self

    def _start_ros2(self) -> None:
        """The node, its publishers and its subscriptions (bridge/ros2.py); inputs from ROS go through the same
        checks, and frames into the same mailbox, as the plain keys'."""
        from . import ros2

        o = self.ros2_options
        node = self.ros = ros2.Ros2Node(self.session, domain=o.domain, namespace=o.namespace,
                                        tap=self.recorder.raw if self.recorder is not None else None)
        t = node.topics
        node.advertise("plan", t.plan, "nav_msgs/msg/Path")
        node.advertise("speed_profile", t.speed_profile, "nav_msgs/msg/Path")
        node.advertise("diagnostics", t.diagnostics, "diagnostic_msgs/msg/DiagnosticArray")

        def on_compressed(msg, payload, error):
            if error:
                self._malformed(error)
            else:
                self._deliver(payload, None, from_ros=True)  # decode_frame reads the CDR CompressedImage itself

        def on_image(msg, payload, error):
            try:
                if error:
                    raise payloads.MalformedPayload(error)
                stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
                self._deliver(payloads.encode_raw(ros2.image_to_bgr(msg), 0, stamp), None, from_ros=True)
            except payloads.MalformedPayload as e:
                self._malformed(f"{t.camera_raw}: {e}")

        def on_input(name, convert):
            def callback(msg, payload, error):
                if error:
                    self._malformed(error)
                    return
                try:
                    self._apply(name, convert(msg), f"ROS {getattr(t, name)}")
                except payloads.MalformedPayload as e:
                    self._malformed(f"ROS {getattr(t, name)}: {e}")
            return callback

        def text(msg):
            return payloads.decode_text(msg.data.encode(), "text") or None

        node.subscribe(t.camera, "sensor_msgs/msg/CompressedImage", on_compressed, ros2.SENSOR_QOS)
        node.subscribe(t.camera_raw, "sensor_msgs/msg/Image", on_image, ros2.SENSOR_QOS)
        node.subscribe(t.speed, "geometry_msgs/msg/TwistStamped", on_input("speed", lambda m: float(m.twist.linear.x)))
        node.subscribe(t.target, "nav_msgs/msg/Path", on_input(
            "target", lambda m: [[p.pose.position.x, -p.pose.position.y] for p in m.poses] or None))
        node.subscribe(t.command, "std_msgs/msg/String", on_input("command", text))
        node.subscribe(t.instruction, "std_msgs/msg/String", on_input("instruction", text))
        self._diag = threading.Thread(target=self._diagnostics, name="linkvla-ros-diag", daemon=True)
        self._diag.start()

    def _diagnostics(self) -> None:
        while not self._stop.wait(1.0):
            self.ros.publish("diagnostics", self.ros.diagnostics(self.status()))

    def stop(self) -> dict:
        """Undeclare everything, stop the worker and the CAN sender; returns the final counters."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._worker.join(timeout=5.0)
        self._token.undeclare()
        for e in self._entities + list(self._pub.values()):
            e.undeclare()
        if self.ros is not None:
            self.ros.publish("diagnostics", self.ros.diagnostics({**self.status(), "health": "stopping"}))
            self.ros.close()
        if self.sender is not None:
            self.sender.stop()
            self.counters.deadline_misses = self.sender.deadline_misses
        return self.status()

    # ---- zenoh callbacks (zenoh's threads: keep them short) ------------------------------------------
    def _on_frame(self, sample) -> None:
        self._deliver(sample.payload.to_bytes(), sample.attachment.to_bytes() if sample.attachment is not None else None)

    def _deliver(self, payload: bytes, attachment: bytes | None, from_ros: bool = False) -> None:
        """A frame into the one-slot mailbox: a frame still waiting there is replaced and counted as dropped.
        from_ros: it came as a ROS message, which the recorder (if any) already holds as it arrived."""
        with self._cond:
            self.counters.frames_in += 1
            if self._mailbox is not None:
                self.counters.frames_dropped += 1
            self._mailbox = (payload, attachment, time.monotonic(), time.time_ns(), from_ros)
            self._cond.notify()

    def _on_sample(self, sample) -> None:
        """Every sample under the prefix, in arrival order, on one thread: frames to the mailbox, inputs applied."""
        key = str(sample.key_expr)
        if key in self._parsers:
            self._on_input(key, sample.payload.to_bytes())
        elif self._camera_expr.intersects(sample.key_expr):
            self._on_frame(sample)
        elif key not in self._outputs:  # another service's plans under the same prefix are not inputs either
            self._malformed(f"{key}: no input is read on this key; inputs are {sorted(self._parsers)} and {self.keys.camera}")

    def _on_input(self, key: str, payload: bytes) -> None:
        name, parse = self._parsers[key]
        try:
            value = parse(payload)
        except payloads.MalformedPayload as e:
            self._malformed(f"{key}: {e}")
            return
        self._apply(name, value, key)

    def _apply(self, name: str, value, where: str) -> None:
        """One input update, taken only if the whole state still makes a prompt; else counted, the previous kept."""
        with self._cond:
            state = apply_input(self._inputs, name, value)
            try:
                self.engine.check_inputs(**state)
            except PromptError as e:
                self.counters.malformed += 1
                self.counters.last_error = f"{where}: {e}; the previous {name} is kept"
                return
            self._inputs = state

    def _on_status(self, query) -> None:
        query.reply(self.keys.status, json.dumps(self.status()))

    def _malformed(self, why: str) -> None:
        with self._cond:
            self.counters.malformed += 1
            self.counters.last_error = why

    def status(self) -> dict:
        with self._cond:
            c = asdict(self.counters)
            inputs = dict(self._inputs)
        if self.sender is not None:
            c["deadline_misses"] = self.sender.deadline_misses
            c["can_frames_sent"] = self.sender.frames_sent
            c["can_send_errors"] = self.sender.send_errors
            c["can_last_error"] = self.sender.last_send_error
            c["can_log_error"] = self.sender.log_error
        return {"health": "ok" if not self._stop.is_set() else "stopping", "uptime_s": round(time.time() - self.started, 1),
                "plan": self.plan_kind, "inputs": inputs, **c}

    # ---- the worker ----------------------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            with self._cond:
                while self._mailbox is None and not self._stop.is_set():
                    self._cond.wait(timeout=0.5)
                if self._stop.is_set():
                    return
                payload, attachment, arrived, arrived_ns, from_ros = self._mailbox
                self._mailbox = None
                inputs = dict(self._inputs)
            self._plan_one(payload, attachment, arrived, arrived_ns, inputs, from_ros)

    def _plan_one(self, payload, attachment, arrived, arrived_ns, inputs, from_ros=False) -> None:
        try:
            frame = payloads.decode_frame(payload, attachment)
        except payloads.MalformedPayload as e:
            self._malformed(f"{self.keys.camera}: {e}")
            return
        self._seq += 1
        seq = frame.seq if frame.seq is not None else self._seq
        stamp = frame.stamp_ns if frame.stamp_ns is not None else arrived_ns

        def fields(plan) -> dict:  # after planning: the latency is the frame's whole time in the service
            return {"seq": seq, "frame_stamp_ns": stamp, "plan_stamp_ns": time.time_ns(),
                    "latency_ms": round((time.monotonic() - arrived) * 1000, 2), "frame_kind": frame.kind}

        plan_and_emit(self.engine, frame.image, inputs, plan=self.plan_kind, cot=self.cot, fields=fields,
                      sinks=self._sinks(from_ros, arrived), refused=self._count_refused, stamp_ns=stamp,
                      encoded=payload if frame.kind in ("jpeg", "png") else None)

    # ---- the sinks of a planned frame, in the order they run ----------------------------------------------------
    def _sinks(self, from_ros: bool, arrived: float) -> list:
        """Counted first, so a status query after a plan arrives already counts it; then the zenoh keys and ROS
        topics; then the recording, which never delays a plan; CAN last."""
        sinks = [self._count, self._publish]
        if self.ros is not None:
            sinks.append(self._publish_ros)
        if self.recorder is not None:
            sinks.append(lambda out: self._record(out, from_ros))
        if self.sender is not None:
            sinks.append(lambda out: self._send_can(out, arrived))
        return sinks

    def _count_refused(self, out: Emitted) -> None:
        with self._cond:
            self.counters.plan_errors += 1
            self.counters.last_error = f"plan: {out.error}"

    def _count(self, out: Emitted) -> None:
        with self._cond:
            kind = out.record["frame_kind"]
            self.counters.plans_out += 1
            self.counters.last_latency_ms = out.record["latency_ms"]
            self.counters.by_kind[kind] = self.counters.by_kind.get(kind, 0) + 1

    def _publish(self, out: Emitted) -> None:
        self._pub["json"].put(payloads.plan_json(out.record))
        self._pub["bin"].put(payloads.plan_binary(out.record))
        self._pub["ros"].put(payloads.plan_ros_path(out.record))

    def _publish_ros(self, out: Emitted) -> None:
        self.ros.publish("plan", self.ros.path(out.stamp_ns, out.record["path"]))
        self.ros.publish("speed_profile", self.ros.path(out.stamp_ns, out.record["speed_waypoints"],
                                                        dt_ns=int(SPEED_INTERVAL_S * 1e9)))

    def _record(self, out: Emitted, from_ros: bool) -> None:
        if not from_ros:
            # under --ros2 the inputs' ROS topics hold them as they arrived; the plan's JSON, the ones used
            self.recorder.frame(out.stamp_ns, out.image, out.encoded, out.inputs if self.ros is None else None)
        self.recorder.plan(out.stamp_ns, out.record, out.inputs, path=self.ros is None)

    def _send_can(self, out: Emitted, arrived: float) -> None:
        plan = out.plan
        self._trajectory_id = (self._trajectory_id + 1) % 256
        self.sender.submit(PlanFrameInput(
            trajectory_id=self._trajectory_id, status=VALID if plan.valid else INVALID_PLAN,
            points=[tuple(p) for p in plan.path.tolist() + plan.speed.tolist()], n_path=len(plan.path),
            desired_speed=plan.controls.desired_speed, frame_time=arrived))


class CannotStart(RuntimeError):
    """The service cannot start as configured; the message says why and what to change."""


def serve(engine: Engine, config: ServiceConfig) -> int:
    """Run until SIGINT or SIGTERM; then undeclare, close the bus, print the final counters. Returns 0, or 2
    before planning anything when the initial inputs could never make a prompt, or the CAN log, the recording or
    the zenoh session cannot be opened; whatever was opened by then is closed again."""
    import signal

    keys = Keys.under(config.prefix, camera=config.camera_key)
    stop = threading.Event()
    with contextlib.ExitStack() as stack:
        try:
            engine.check_inputs(**asdict(config.initial))
        except PromptError as e:
            print(f"linkvla-run: the service's initial inputs (--speed, --target, --command, --instruction) cannot "
                  f"make a prompt: {e}", file=sys.stderr)
            return 2
        try:
            recorder, sender = _open_outputs(config, stack)
            session = _open_session(config, stack)
        except CannotStart as e:
            print(f"linkvla-run: {e}", file=sys.stderr)
            return 2
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        service = PlanService(engine, session, keys, sender=sender, plan=config.plan, cot=config.cot,
                              initial=config.initial, recorder=recorder, ros2=config.ros2).start()
        final: dict = {}
        stack.callback(lambda: final.update(service.stop()))  # first out: the worker and CAN stop before the rest
        if sender is not None:
            sender.start()
        print(json.dumps({"serving": config.prefix, "keys": asdict(keys), "can": config.can.bus,
                          "can_log": config.can.log, "deadline_ms": config.deadline_ms,
                          "initial": asdict(config.initial), "plan": config.plan, "cot": config.cot}), flush=True)
        while not stop.wait(0.2):
            pass
    if recorder is not None:
        final["recorded"] = recorder.counts
    print(json.dumps({"stopped": final}), flush=True)
    return 0


def _open_outputs(config: ServiceConfig, stack: contextlib.ExitStack) -> tuple:
    """(recorder, CAN sender): the bus, its log and the recording opened, each closed by `stack` when it unwinds.
    No bus named but a log: a private virtual bus, so the frames go to the log only."""
    import can

    from .canbus import LOG_ONLY_CHANNEL, bus_channel, parse_bus

    opts = config.can
    bus = parse_bus(opts.bus, fd=opts.fd) if opts.bus else None
    if bus is not None:
        stack.callback(bus.shutdown)
    logger = None
    if opts.log:
        try:
            logger = can.Logger(opts.log)
        except OSError as e:
            raise CannotStart(f"cannot open the CAN log {opts.log}: {e}") from None
        stack.callback(logger.stop)
        if bus is None:
            bus = can.Bus(interface="virtual", channel=f"{LOG_ONLY_CHANNEL}-{id(logger)}", fd=opts.fd)
            stack.callback(bus.shutdown)
    recorder = None
    if config.record is not None:
        from .recording import Recorder, RecordingError

        try:
            recorder = Recorder(config.record)
        except RecordingError as e:
            raise CannotStart(str(e)) from None
        stack.callback(recorder.close)
    sender = None
    if bus is not None:
        sender = CanSender(bus, fd=opts.fd, heartbeat_s=config.heartbeat_ms / 1000,
                           deadline_s=config.deadline_ms / 1000, logger=logger, recorder=recorder,
                           channel=bus_channel(opts.bus) if opts.bus else LOG_ONLY_CHANNEL)
    return recorder, sender


def _open_session(config: ServiceConfig, stack: contextlib.ExitStack):
    """The zenoh session, closed by `stack`."""
    import zenoh

    try:
        session = zenoh.open(config.zenoh.config())
    except zenoh.ZError as e:
        raise CannotStart(f"cannot open the zenoh session ({e}); check --connect, --listen and --zenoh-config") from None
    stack.callback(session.close)
    return session
