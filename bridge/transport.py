"""Flags shared by every command that talks zenoh or CAN, and what they open.

zenoh: --mode peer|client, --connect ENDPOINT..., --listen ENDPOINT..., --zenoh-config FILE,
       --no-multicast-scouting (tests and closed networks). CAN: --can INTERFACE:CHANNEL, --can-fd,
       --can-log FILE (candump .log / .asc / .blf by suffix: the cross-process path where no bus is shared).
"""

from __future__ import annotations

import argparse
import json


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
    g.add_argument("--can-fd", action="store_true", help="CAN FD frames (13 waypoints per frame) instead of classic CAN")
    g.add_argument("--can-log", metavar="FILE", help="also log every sent frame (.log candump, .asc or .blf)")


def zenoh_config(args: argparse.Namespace):
    import zenoh

    conf = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
    conf.insert_json5("mode", json.dumps(args.mode))
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    if args.no_multicast_scouting:
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf
