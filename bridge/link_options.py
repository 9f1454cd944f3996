"""Flags shared by every command that talks zenoh or CAN, the typed options they give, and what those open.

zenoh: --mode peer|client, --connect ENDPOINT..., --listen ENDPOINT..., --zenoh-config FILE,
       --no-multicast-scouting (tests and closed networks). CAN: --can INTERFACE:CHANNEL, --can-fd,
       --can-log FILE (candump .log / .asc / .blf by suffix: the cross-process path where no bus is shared).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass

from linkvla.core.can_layout import FD_POINTS


@dataclass(frozen=True)
class ZenohOptions:
    mode: str = "peer"  # or "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None  # a zenoh JSON5 file; the fields above override it
    multicast_scouting: bool = True

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client"):
            raise ValueError(f"zenoh mode must be 'peer' or 'client', got {self.mode!r}")

    def config(self):
        import zenoh

        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if not self.multicast_scouting:
            conf.insert_json5("scouting/multicast/enabled", "false")
        return conf


@dataclass(frozen=True)
class CanOptions:
    bus: str | None = None  # INTERFACE:CHANNEL for python-can, e.g. socketcan:can0
    fd: bool = False
    log: str | None = None  # also log every sent frame here


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=("peer", "client"), default="peer", help="zenoh session mode (default peer)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 configuration file; the flags above override it")
    g.add_argument("--no-multicast-scouting", action="store_true", help="disable multicast discovery")


def add_can_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("CAN")
    g.add_argument("--can", metavar="INTERFACE:CHANNEL", help="send plans on this python-can bus, e.g. socketcan:can0")
    g.add_argument("--can-fd", action="store_true",
                   help=f"CAN FD frames ({FD_POINTS} waypoints per frame) instead of classic CAN")
    g.add_argument("--can-log", metavar="FILE", help="also log every sent frame (.log candump, .asc or .blf)")


def zenoh_options(args: argparse.Namespace) -> ZenohOptions:
    """What add_zenoh_args parsed."""
    return ZenohOptions(mode=args.mode, connect=tuple(args.connect), listen=tuple(args.listen),
                        config_file=args.zenoh_config, multicast_scouting=not args.no_multicast_scouting)


def can_options(args: argparse.Namespace) -> CanOptions:
    """What add_can_args parsed."""
    return CanOptions(bus=args.can, fd=args.can_fd, log=args.can_log)
