"""Measures frame-published -> last-CAN-frame-sent latency of the service and draws the CAN frame timing.

    .venv/bin/python docs/figures/bridge_latency.py [BUNDLE]     # default: the embedded default, int8

A zenoh client publishes 60 road frames (1024 x 512 JPEG) at 5 Hz to a PlanService on loopback; the CAN
sender writes to python-can's virtual bus and a second handle timestamps every frame as it arrives.
Prints the latency table for docs/bridge.md and writes docs/figures/can-timing.png.
"""

import json
import socket
import sys
import threading
import time
from pathlib import Path

import can
import cv2
import matplotlib
import numpy as np
import zenoh

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from linkvla.bridge import payloads as pl  # noqa: E402
from linkvla.bridge.canbus import HEADER, POINT, STATUS, CanSender  # noqa: E402
from linkvla.bridge.service import Keys, PlanService  # noqa: E402
from linkvla.runtime import Engine  # noqa: E402
from linkvla.runtime.bundle_cache import default_bundle  # noqa: E402
from linkvla.sim.render import road_frame  # noqa: E402

OUT = Path(__file__).with_name("can-timing.png")


def conf(**endpoints):
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    for k, v in endpoints.items():
        c.insert_json5(f"{k}/endpoints", json.dumps([v]))
    return c


def main() -> None:
    bundle = Path(sys.argv[1]) if len(sys.argv) > 1 else default_bundle()
    engine = Engine.load(bundle)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    tx, rx = can.Bus(interface="virtual", channel="lat"), can.Bus(interface="virtual", channel="lat")
    received: list[tuple[float, int, int]] = []  # (monotonic time, id, trajectory id)

    def listen():
        while (m := rx.recv(timeout=1.0)) is not None:
            received.append((time.monotonic(), m.arbitration_id, m.data[2]))

    threading.Thread(target=listen, daemon=True).start()
    sender = CanSender(tx, heartbeat_s=0.05, deadline_s=0.25)
    keys = Keys.under("linkvla/bench")
    svc_session = zenoh.open(conf(listen=f"tcp/127.0.0.1:{port}"))
    service = PlanService(engine, svc_session, keys, sender=sender).start()
    sender.start()
    client = zenoh.open(conf(connect=f"tcp/127.0.0.1:{port}"))
    pub = client.declare_publisher(keys.camera, congestion_control=zenoh.CongestionControl.DROP)
    time.sleep(0.5)
    jpeg = cv2.imencode(".jpg", road_frame(0.002))[1].tobytes()
    sent = []
    for i in range(60):
        sent.append(time.monotonic())
        pub.put(jpeg, attachment=pl.ATTACHMENT.pack(i, i))
        time.sleep(0.2)
    time.sleep(0.5)
    service.stop()
    client.close()
    svc_session.close()
    tx.shutdown()
    # trajectory k (1-based) belongs to frame k - 1: frames are 200 ms apart, far slower than a plan
    last_point = {}
    for t, fid, tid in received:
        if fid == POINT:
            last_point[tid] = t
    lat = np.array([(last_point[k + 1] - sent[k]) * 1000 for k in range(len(sent)) if k + 1 in last_point])
    print(f"{len(lat)} plans: frame published -> last CAN frame: median {np.median(lat):.1f} ms, "
          f"p90 {np.percentile(lat, 90):.1f} ms, max {lat.max():.1f} ms; plan alone (engine) "
          f"{service.counters.last_latency_ms} ms last")
    # picture: 400 ms around the 10th frame
    t0 = sent[10]
    fig, ax = plt.subplots(figsize=(11, 2.6))
    for t, fid, _ in received:
        x = (t - t0) * 1000
        if -20 <= x <= 380:
            y, color = {HEADER: (2, "C3"), POINT: (1, "C2"), STATUS: (0, "C0")}.get(fid, (None, None))
            if y is not None:
                ax.plot([x, x], [y - 0.35, y + 0.35], color=color, lw=1)
    for k in (10, 11):
        x = (sent[k] - t0) * 1000
        ax.axvline(x, color="0.3", ls="--", lw=1)
        ax.text(x + 2, 2.5, f"frame {k} published", fontsize=8)
    ax.set(yticks=[0, 1, 2], yticklabels=["STATUS 0x302\n(heartbeat 20 Hz)", "PLAN_POINT 0x301\n(30 per plan)",
                                         "PLAN_HEADER 0x300"], xlabel="ms after frame 10 was published", ylim=(-0.6, 2.9))
    ax.set_title(f"CAN frames of two plans (classic CAN, virtual bus), median frame-to-last-CAN-frame {np.median(lat):.1f} ms",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
