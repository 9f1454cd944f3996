"""Soak: `linkvla-run --zenoh` as a subprocess, fed frames at a fixed rate for a long time, sampled as it runs.

    linkvla-bench soak                          # the embedded default, 10 Hz, 30 minutes, 180 samples
    linkvla-bench soak BUNDLE --rate 0.3 --minutes 10 --runs 60 --vision-backend openvino   # real size

The service runs as a user would start it (loopback zenoh, plans also on a python-can virtual bus that
nobody reads, --threads intra-op threads); this process is its client: one JPEG frame every 1/rate s (sequence
number and stamp in the attachment), a new ego speed every second, a new instruction every 10 s. --runs times
over the run it samples the service process from /proc (RSS, open file descriptors, threads) and the plans that
came back (service-side latency_ms, and client-side put-to-plan time). Flat means RSS grows less than 5 % after
the first minute. With --plot it draws the samples (docs/figures/soak.png). Needs the bridge extra.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np
from linkvla.profiling.report import Table

from .common import progress_bar

NAME = "soak"
HELP = "the zenoh service fed frames for a long time: memory, fds, threads and latency as it runs"
RUNS = 180  # samples over the run

FLAT_GROWTH = 0.05
WARMUP_S = 60.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _proc_sample(pid: int) -> dict:
    status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    return {"rss_mb": int(status["VmRSS"].split()[0]) / 1024, "threads": int(status["Threads"]),
            "fds": len(os.listdir(f"/proc/{pid}/fd"))}


def _pct(values: list[float]) -> dict:
    if not values:
        return {}
    return {q: round(float(np.percentile(values, p)), 2) for q, p in (("p50", 50), ("p90", 90), ("p99", 99))} | {
        "max": round(max(values), 2)}


def soak(bundle: str | None, rate: float, minutes: float, sample_s: float, vision_backend: str, threads: int) -> dict:
    import zenoh
    from linkvla.bridge import payloads as pl
    from linkvla.sim.render import road_frame

    port = _free_port()
    cmd = [sys.executable, "-m", "linkvla.apps.run", *([bundle] if bundle else []), "--zenoh", "--vehicle-id", "soak",
           "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--can", f"virtual:soak-{os.getpid()}",
           "--vision-backend", vision_backend, "--threads", str(threads), "--deadline-ms", str(max(1000.0, 3000.0 / rate))]
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=open(Path(tmp) / "stderr", "w"), text=True, cwd=tmp)
        try:
            serving = json.loads(proc.stdout.readline())
            conf = zenoh.Config()
            conf.insert_json5("mode", '"peer"')
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
            client = zenoh.open(conf)
            prefix = serving["serving"]
            sent: dict[int, float] = {}
            lock = threading.Lock()
            window: list[tuple[float, float]] = []  # (service latency, client put-to-plan) since the last sample

            def on_plan(sample) -> None:
                plan = json.loads(sample.payload.to_bytes())
                now = time.monotonic()
                with lock:
                    t0 = sent.pop(plan["seq"], None)
                    if t0 is not None:
                        window.append((plan["latency_ms"], (now - t0) * 1e3))

            client.declare_subscriber(f"{prefix}/plan", on_plan)
            camera = client.declare_publisher(f"{prefix}/camera", congestion_control=zenoh.CongestionControl.DROP)
            frames = [cv2.imencode(".jpg", road_frame(c))[1].tobytes() for c in np.linspace(-0.004, 0.004, 9)]
            samples, start = [], time.monotonic()
            bar = progress_bar(round(minutes * 60), "soak", unit="s")
            next_frame = next_sample = start
            seq = 0
            while (now := time.monotonic()) < start + minutes * 60:
                if proc.poll() is not None:
                    raise RuntimeError(f"the service exited with {proc.returncode}: "
                                       f"{(Path(tmp) / 'stderr').read_text()[-2000:]}")
                if now >= next_frame:
                    seq += 1
                    with lock:
                        sent[seq] = now
                        for old in [s for s in sent if s < seq - 1000]:  # frames dropped by the service
                            del sent[old]
                    camera.put(frames[seq % len(frames)], attachment=pl.ATTACHMENT.pack(seq, time.time_ns()))
                    if seq % max(1, round(rate)) == 0:
                        client.put(f"{prefix}/ego/speed", f"{4 + seq % 5}".encode())
                    if seq % max(1, round(10 * rate)) == 0:
                        client.put(f"{prefix}/instruction", [b"go faster", b"slow down", b""][seq % 3])
                    next_frame += 1 / rate
                if now >= next_sample:
                    with lock:
                        lat, window[:] = list(window), []
                    status = json.loads(list(client.get(f"{prefix}/status", timeout=5.0))[0].ok.payload.to_bytes())
                    samples.append({"t_s": round(now - start, 1), **_proc_sample(proc.pid),
                                    "plans": len(lat), "service_latency_ms": _pct([a for a, _ in lat]),
                                    "put_to_plan_ms": _pct([b for _, b in lat]),
                                    "counters": {k: status[k] for k in ("frames_in", "frames_dropped", "malformed",
                                                                        "plans_out", "plan_errors", "can_send_errors")}})
                    next_sample += sample_s
                    bar.update(round(now - start) - bar.n)
                time.sleep(max(0.0, min(next_frame, next_sample) - time.monotonic()))
            bar.close()
            client.close()
        finally:
            if proc.poll() is None:
                proc.terminate()
            proc.wait(timeout=30)
    after = [s for s in samples if s["t_s"] >= WARMUP_S] or samples
    growth = (after[-1]["rss_mb"] - after[0]["rss_mb"]) / after[0]["rss_mb"]
    return {"command": cmd, "rate_hz": rate, "minutes": minutes, "samples": samples,
            "summary": {"rss_mb_first_minute_end": round(after[0]["rss_mb"], 1), "rss_mb_end": round(after[-1]["rss_mb"], 1),
                        "rss_growth_after_first_minute": round(growth, 4), "flat": growth < FLAT_GROWTH,
                        "fds": sorted({s["fds"] for s in samples}), "threads": sorted({s["threads"] for s in samples}),
                        "final_counters": samples[-1]["counters"]}}


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = report["samples"]
    t = [x["t_s"] / 60 for x in s]
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(12, 3.2))
    a.plot(t, [x["rss_mb"] for x in s], color="C0")
    a.set(xlabel="minutes", ylabel="RSS (MB)", title="service RSS")
    a.set_ylim(0, max(x["rss_mb"] for x in s) * 1.15)
    b.plot(t, [x["fds"] for x in s], label="open fds")
    b.plot(t, [x["threads"] for x in s], label="threads")
    b.set(xlabel="minutes", title="fds and threads")
    b.set_ylim(0, max(max(x["fds"], x["threads"]) for x in s) * 1.3)
    b.legend(frameon=False)
    for q, style in (("p50", "-"), ("p99", ":")):
        c.plot(t, [x["put_to_plan_ms"].get(q, np.nan) for x in s], style, color="C3", label=f"put to plan {q}")
    c.set(xlabel="minutes", ylabel="ms", title=f"latency per {s[1]['t_s'] - s[0]['t_s']:.0f} s window" if len(s) > 1 else "latency")
    c.legend(frameon=False)
    fig.suptitle(f"linkvla-run --zenoh, {report['rate_hz']:g} Hz for {report['minutes']:g} min", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bundle", nargs="?", help="bundle directory (default: the embedded default, as linkvla-run takes it)")
    p.add_argument("--rate", type=float, default=10.0, help="frames per second (default 10)")
    p.add_argument("--minutes", type=float, default=30.0, help="how long (default 30)")
    p.add_argument("--vision-backend", default="onnxruntime", choices=("onnxruntime", "openvino"))
    p.add_argument("--plot", type=Path, help="draw the samples here (e.g. docs/figures/soak.png)")


def run(args: argparse.Namespace) -> dict:
    report = soak(args.bundle, args.rate, args.minutes, args.minutes * 60 / args.runs, args.vision_backend, args.threads)
    if args.plot:
        plot(report, args.plot)
    return report


def table(results: dict) -> Table:
    s, last = results["summary"], results["samples"][-1]
    windows = [x["put_to_plan_ms"] for x in results["samples"] if x["put_to_plan_ms"]]
    p50s, p99s = [w["p50"] for w in windows], [w["p99"] for w in windows]
    c = s["final_counters"]
    return Table(("measure", "value"), (
        ("rate, minutes", f"{results['rate_hz']:g} Hz, {results['minutes']:g} min"),
        ("RSS after the first minute, at the end (MB)", f"{s['rss_mb_first_minute_end']:.0f}, {s['rss_mb_end']:.0f}"),
        ("RSS growth after the first minute", f"{100 * s['rss_growth_after_first_minute']:.1f} % ({'flat' if s['flat'] else 'growing'})"),
        ("open fds, threads (every sample)", f"{s['fds']}, {s['threads']}"),
        ("put to plan: the windows' median p50, the worst window's p99 (ms)",
         f"{statistics.median(p50s):.1f}, {max(p99s):.1f}" if p50s else "no plans"),
        ("put to plan, last window p50 / p99 (ms)", f"{last['put_to_plan_ms'].get('p50', '')} / {last['put_to_plan_ms'].get('p99', '')}"),
        ("frames in, dropped, malformed", f"{c['frames_in']:,}, {c['frames_dropped']:,}, {c['malformed']:,}"),
        ("plans out, plan errors, CAN send errors", f"{c['plans_out']:,}, {c['plan_errors']:,}, {c['can_send_errors']:,}"),
    ))
