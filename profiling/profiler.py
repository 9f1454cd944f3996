"""What `linkvla-profile` holds its frames to and writes beside them: the bundle it profiles, this CPU's
roofline (measured in a child process, or read from a `linkvla-bench roofline` report) and the chart.

The frames themselves are planned by profile_run.py, and apps/profile.py wires it all into the command.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from linkvla.runtime.bundle import BundleError
from linkvla.runtime.bundle_cache import cached_bundle, default_bundle_dir, shipped_bundle

from .floors import Roofline
from .profile_spec import Profile, ProfileError


def profile_bundle(profile: Profile) -> Path:
    """The profile's model as shipped or from the cache, exported first if needed in a child process: an
    export peaks at several GB at real size, which must not count as this process's peak memory."""
    if (path := shipped_bundle(profile.quantization, profile.model)) is not None:
        return path
    if (path := cached_bundle(profile.quantization, profile.model)) is not None:
        return path
    code = ("from linkvla.export.cache_export import ensure_default_bundle; "
            f"ensure_default_bundle({profile.quantization!r}, {profile.model!r})")
    if subprocess.run([sys.executable, "-c", code]).returncode != 0:
        raise BundleError(f"exporting the {profile.model} model for {profile.name} failed (see above)")
    return default_bundle_dir(profile.quantization, profile.model)


def measured_roofline(threads: int, openvino: bool = False) -> Roofline | str:
    """This CPU's roofline, or why it cannot be measured here (said on stderr; the report then has no floors).
    Measured in a child process pinned to this process's cores, on the same threads: its probe arrays (half a
    GB) must not count in the profile's peak memory. openvino: OpenVINO's GEMM rates too (the profile runs its
    vision graph there)."""
    code = ("import json, os, sys; from linkvla.profiling.roofline import RooflineError, measure\n"
            f"os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))})\n"
            f"try:\n    print(json.dumps(vars(measure({threads}, openvino={openvino}))))\n"
            "except RooflineError as e:\n    print(json.dumps({'error': str(e)}))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if done.returncode != 0:
        reason = f"the roofline probe failed: {done.stderr.strip()[-500:]}"
    else:
        out = json.loads(done.stdout.strip().splitlines()[-1])
        if "error" not in out:
            return Roofline(**out)
        reason = out["error"]
    print(f"linkvla-profile: no floors: {reason}", file=sys.stderr)
    return reason


def roofline_from_report(path: Path, here: dict, openvino: bool = False) -> Roofline:
    """The roofline a `linkvla-bench roofline` report holds, if it was measured on this CPU (openvino: with
    OpenVINO's rates, which a profile with its vision graph on OpenVINO is held to)."""
    try:
        r = json.loads(path.read_text())
        res = r["results"]
        roof = Roofline(float32_tops=res["gemm_float32_tops"], int8_tops=res["gemm_int8_tops"],
                        memory_gb_s=res["memory_gb_s"], openvino_float_tops=res.get("gemm_openvino_float_tops"),
                        openvino_int8_tops=res.get("gemm_openvino_int8_tops"))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ProfileError(f"--roofline {path}: not a `linkvla-bench roofline` report ({type(e).__name__}: {e})") from None
    if r.get("bench") != "roofline":
        raise ProfileError(f"--roofline {path}: a {r.get('bench')!r} report; give one that `linkvla-bench roofline` wrote")
    if r.get("cpu") != here:
        raise ProfileError(f"--roofline {path} was measured on {r.get('cpu')}, this CPU is {here}: a floor from another "
                           "CPU says nothing here; run `linkvla-bench roofline` on this one")
    if openvino and roof.openvino_int8_tops is None:
        raise ProfileError(f"--roofline {path} has no OpenVINO rates, and this profile runs its vision graph on OpenVINO: "
                           "run `linkvla-bench roofline` again with openvino installed")
    return roof


def write_chart(report: dict, path: Path) -> Path | None:
    """The PNG beside the report, or None (said on stderr) where matplotlib is not installed."""
    try:
        from .profile_chart import chart
    except ImportError as e:
        print(f"linkvla-profile: no chart ({e}); pip install matplotlib for it", file=sys.stderr)
        return None
    chart(report, path)
    return path
