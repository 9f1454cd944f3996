"""The service's configuration: a typed ServiceConfig, and the argument group `linkvla-run --zenoh` declares.

Everything the service does is decided here before it starts: keys, timing, the plan kind, the inputs it
plans with until zenoh brings others (the frame-mode flags --speed, --target, --command, --instruction,
--plan, --cot of linkvla-run), and the zenoh and CAN options.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass, field
from pathlib import Path

from linkvla.core.can_layout import DEADLINE_MS, HEARTBEAT_MS
from linkvla.profiling.profile_spec import Profile
from linkvla.runtime.engine import DEFAULT_TARGET, PLANS

from .link_options import CanOptions, ZenohOptions, add_can_args, add_zenoh_args, can_options, zenoh_options


@dataclass(frozen=True)
class InitialState:
    """The inputs before the first ego/speed, nav/* or instruction sample arrives."""

    speed: float = 0.0  # m/s
    # metres, ego frame: one point or the route points nearest first; None when a command is given
    target: tuple[float, float] | tuple[tuple[float, float], ...] | None = DEFAULT_TARGET
    command: str | None = None
    instruction: str | None = None

    def __post_init__(self) -> None:
        if (self.target is None) == (self.command is None):
            raise ValueError("the service's initial state needs exactly one navigation input: a target or a command")


NO_INPUTS_YET = InitialState()


@dataclass(frozen=True)
class Ros2Options:
    """--ros2: the service also appears as a ROS 2 node under rmw_zenoh (bridge/ros2.py)."""

    domain: int = 0  # ROS_DOMAIN_ID
    namespace: str = "/"

    def __post_init__(self) -> None:
        if not 0 <= self.domain <= 232:
            raise ValueError(f"--ros-domain must be a ROS domain id in 0..232, got {self.domain}")
        if not self.namespace.startswith("/") or "//" in self.namespace or " " in self.namespace:
            raise ValueError(f"--ros-namespace must be an absolute ROS namespace like /car0, got {self.namespace!r}")


@dataclass(frozen=True)
class ServiceConfig:
    prefix: str = "linkvla/car0"  # key prefix: linkvla/<vehicle id>
    camera_key: str | None = None  # default <prefix>/camera
    deadline_ms: float = DEADLINE_MS  # INVALID_DEADLINE on CAN when no fresh plan came within this time
    heartbeat_ms: float = HEARTBEAT_MS  # LINKVLA_STATUS period
    plan: str = "c2f"
    cot: bool = False  # commentary first, then the plan
    initial: InitialState = field(default_factory=InitialState)
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    can: CanOptions = field(default_factory=CanOptions)
    record: Path | None = None  # a rosbag2 MCAP recording of frames, inputs, plans and CAN frames (bridge/recording.py)
    ros2: Ros2Options | None = None  # also a ROS 2 node under rmw_zenoh

    def __post_init__(self) -> None:
        if not self.prefix.strip("/"):
            raise ValueError("the service's key prefix must not be empty")
        if not (self.deadline_ms > 0 and self.heartbeat_ms > 0):
            raise ValueError(f"deadline and heartbeat must be > 0 ms, got {self.deadline_ms} and {self.heartbeat_ms}")
        if self.plan not in PLANS:
            raise ValueError(f"plan must be one of {PLANS}, got {self.plan!r}")


def add_service_args(parser: argparse.ArgumentParser) -> None:
    """--zenoh and the service's own flags, then the shared zenoh and CAN groups."""
    svc = parser.add_argument_group("service (--zenoh)")
    svc.add_argument("--zenoh", action="store_true", help="run as a service: frames in and plans out over zenoh")
    svc.add_argument("--vehicle-id", default="car0", help="key prefix linkvla/<vehicle id> (default car0)")
    svc.add_argument("--prefix", help="the whole key prefix instead of linkvla/<vehicle id>")
    svc.add_argument("--camera-key", help="key of the camera frames (default <prefix>/camera), e.g. a ROS 2 topic's key")
    svc.add_argument("--deadline-ms", type=float,
                     help="send INVALID on CAN when no fresh plan came within this time (default: the --profile's, "
                          f"else {ServiceConfig.deadline_ms:g})")
    svc.add_argument("--profile", type=Path, metavar="PROFILE_TOML",
                     help="take the deadline from this deployment profile (profiles/*.toml): its [service] deadline_ms, "
                          "else its p99 end-to-end budget")
    svc.add_argument("--heartbeat-ms", type=float, default=ServiceConfig.heartbeat_ms,
                     help=f"CAN status message period (default {ServiceConfig.heartbeat_ms:g})")
    svc.add_argument("--ros2", action="store_true",
                     help="also be a ROS 2 node under rmw_zenoh: plan as nav_msgs/Path, diagnostics, camera and inputs "
                          "on ROS topics (docs/bridge.md, ROS 2)")
    svc.add_argument("--ros-domain", type=int,
                     help="ROS domain id with --ros2 (default $ROS_DOMAIN_ID, else 0)")
    svc.add_argument("--ros-namespace", default="/", help="the node's namespace with --ros2 (default /)")
    add_zenoh_args(parser)
    add_can_args(parser)


def service_config(args: argparse.Namespace, *, plan: str, cot: bool, initial: InitialState) -> ServiceConfig:
    """What add_service_args parsed, with the plan and initial state the caller's own flags give.

    The deadline: --deadline-ms if given, else the --profile's, else DEADLINE_MS. A profile's ProfileError
    (a ValueError) names the field it lacks."""
    if args.deadline_ms is not None:
        deadline = args.deadline_ms
    elif args.profile is not None:
        deadline = Profile.load(args.profile).deadline_ms
    else:
        deadline = DEADLINE_MS
    return ServiceConfig(prefix=args.prefix or f"linkvla/{args.vehicle_id}", camera_key=args.camera_key,
                         deadline_ms=deadline, heartbeat_ms=args.heartbeat_ms, plan=plan, cot=cot,
                         initial=initial, zenoh=zenoh_options(args), can=can_options(args),
                         record=getattr(args, "record", None),
                         ros2=Ros2Options(_ros_domain(args.ros_domain), args.ros_namespace) if args.ros2 else None)


def _ros_domain(flag: int | None) -> int:
    if flag is not None:
        return flag
    env = os.environ.get("ROS_DOMAIN_ID", "") or "0"
    try:
        return int(env)
    except ValueError:
        raise ValueError(f"ROS_DOMAIN_ID must be a number, got {env!r}; set it or pass --ros-domain") from None
