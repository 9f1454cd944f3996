"""linkvla-can-dump: read LinkVLA CAN frames from a bus or a log, check them, reassemble trajectories.

    linkvla-can-dump --log plans.log            # candump .log, .asc or .blf (python-can's LogReader)
    linkvla-can-dump --bus udp_multicast:239.74.163.2 --fd --seconds 10

Prints one JSON line per trajectory (and per INVALID_DEADLINE header), then a summary line with the
frame counts and every error found: CRC failures, counter jumps (frames lost or repeated), points of
an unknown trajectory, trajectories cut short. Exits 1 when there were errors.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import can
from linkvla.bridge.can_check import Checker
from linkvla.bridge.canbus import parse_bus


def _messages(args):
    if args.log:
        yield from can.LogReader(str(args.log))
        return
    bus = parse_bus(args.bus, fd=args.fd)
    end = time.monotonic() + args.seconds
    try:
        while time.monotonic() < end:
            msg = bus.recv(timeout=0.1)
            if msg is not None:
                yield msg
    finally:
        bus.shutdown()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="linkvla-can-dump", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--log", help="a candump .log, .asc or .blf file")
    src.add_argument("--bus", help="INTERFACE:CHANNEL to listen on")
    p.add_argument("--fd", action="store_true", help="open the bus as CAN FD")
    p.add_argument("--seconds", type=float, default=10.0, help="how long to listen on a bus (default 10)")
    args = p.parse_args(argv)
    checker = Checker()
    try:
        for msg in _messages(args):
            for traj in checker.feed(msg):
                print(json.dumps(traj), flush=True)
    except (OSError, ValueError, can.CanError) as e:
        print(f"linkvla-can-dump: {e}", file=sys.stderr)
        return 2
    checker.finish()
    print(json.dumps({"summary": {"frames": dict(checker.frames), "errors": len(checker.errors),
                                  "last_status": checker.last_status}}))
    for e in checker.errors:
        print(f"linkvla-can-dump: {e}", file=sys.stderr)
    return 1 if checker.errors else 0


if __name__ == "__main__":
    raise SystemExit(main())
