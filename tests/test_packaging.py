"""The wheel, and the runtime as a vehicle installs it: alone in a fresh venv (no torch, no extras), from the
runtime's lock, from its lowest allowed versions, and offline from a wheelhouse with the bridge extra; each plans
on the shipped default bundle what the development environment plans, and the wheelhouse's install runs the
service: a frame in over zenoh, its plan back over zenoh and in the CAN log.

LINKVLA_RUNTIME_LOCK and LINKVLA_BRIDGE_LOCK name other resolutions to test in place of requirements-runtime.lock
and requirements-bridge.lock: `make test-latest` passes the newest ones.
"""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import venv
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PROBE = Path(__file__).with_name("runtime_probe.py")
LOCKS = {"locked": Path(os.environ.get("LINKVLA_RUNTIME_LOCK", ROOT / "requirements-runtime.lock")).resolve(),
         "lowest": ROOT / "requirements-runtime-lowest.lock"}
BRIDGE_LOCK = Path(os.environ.get("LINKVLA_BRIDGE_LOCK", ROOT / "requirements-bridge.lock")).resolve()
GOLDEN_C2F_MEAN_M = 0.5  # the bundle's own bound on waypoint deviation from PyTorch (export/check.py)
# The bundle bounds no AR plan: a near-tied token takes the rest of an AR chain elsewhere, and its check records how
# far its AR waypoints lay from PyTorch's. Another onnxruntime's int8 kernels may flip such a token too, but no plan
# of theirs may lie further from ours than that; and where the chain has gone elsewhere, the runtime's plausibility
# check may judge the two chains apart (the default 29000ba5's lane change: valid at onnxruntime 1.18.1, its last
# two path points 4.5 m apart at 1.32), so only the C2F plan, the one the vehicle drives, must be judged alike.
GOLDEN_AR_MAX_M = json.loads((ROOT / "core" / "assets" / "default-bundle" / "bundle.json").read_text())[
    "quantization"]["golden_deviation_m"]["ar"]["max"]


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert out.returncode == 0, f"{cmd[:4]} failed ({out.returncode}):\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out


def _build_wheel(out: Path) -> subprocess.CompletedProcess:
    # PYTHONDONTWRITEBYTECODE, set on some machines, makes distutils say it skips byte-compiling: not ours to judge
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return _run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", out, ROOT], env=env)


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("dist")
    log = _build_wheel(out)
    (whl,) = out.glob("linkvla_edge-*.whl")
    return whl, log.stdout + log.stderr


@pytest.fixture(scope="module")
def here() -> dict:
    """The probe in this environment: the development lock's tokenizers 0.x, numpy and onnxruntime."""
    sys.path.insert(0, str(PROBE.parent))
    try:
        from runtime_probe import probe
    finally:
        sys.path.remove(str(PROBE.parent))
    return probe()


def test_wheel_maps_the_top_level_folders_onto_linkvla(built):
    wheel, _ = built
    names = set(zipfile.ZipFile(wheel).namelist())
    bundle = json.loads((ROOT / "core" / "assets" / "default-bundle" / "bundle.json").read_text())
    for module in ("linkvla/__init__.py", "linkvla/core/codebook.py", "linkvla/export/model.py",
                   "linkvla/bridge/__init__.py", "linkvla/core/assets/tiny-tokenizer.json", "linkvla/sim/scene.py",
                   "linkvla/train/loop.py", "linkvla/core/assets/default/model.safetensors",
                   "linkvla/core/assets/default/linkvla.json", "linkvla/core/assets/default/tokenizer.json",
                   "linkvla/bridge/assets/linkvla.dbc", "linkvla/bridge/assets/zenoh-secure.json5",
                   "linkvla/core/assets/default-bundle/bundle.json",
                   *(f"linkvla/core/assets/default-bundle/{f}" for f in bundle["files"])):
        assert module in names
    assert not any(n.startswith(("core/", "export/", "runtime/", "bridge/", "sim/", "train/", "tests/")) for n in names)
    metadata = next(n for n in names if n.endswith("METADATA"))
    text = zipfile.ZipFile(wheel).read(metadata).decode()
    core = [line for line in text.splitlines() if line.startswith("Requires-Dist:") and "extra ==" not in line]
    assert not any("torch" in line for line in core), core


def test_the_build_warns_of_nothing(built):
    _, log = built
    assert not re.findall(r".*[Ww]arning.*", log)


def _runtime_venv(path: Path, wheel: Path, *requirements: str) -> Path:
    """A fresh venv with the runtime's requirements and the wheel (without its dependencies), and its Python."""
    venv.create(path, with_pip=True)
    py = path / "bin" / "python"
    _run([py, "-m", "pip", "install", "-q", *requirements])
    _run([py, "-m", "pip", "install", "-q", "--no-deps", wheel])
    return py


def _same_plans(there: dict, here: dict) -> None:
    assert not there["torch_installed"] and not there["torch_imported"]
    assert [s["instruction"] for s in there["scenes"]] == [s["instruction"] for s in here["scenes"]]
    for a, b in zip(there["scenes"], here["scenes"], strict=True):
        assert a["prompt_ids"] == b["prompt_ids"], (there["tokenizers"], here["tokenizers"])  # the tokenizer's contract
        for kind, bound in (("c2f", GOLDEN_C2F_MEAN_M), ("ar", GOLDEN_AR_MAX_M)):
            deviation = np.linalg.norm(np.subtract(a[f"{kind}_path"], b[f"{kind}_path"]), axis=-1).mean()
            assert deviation <= bound, (kind, deviation, bound)
        assert a["c2f_valid"] == b["c2f_valid"], (a["instruction"], a["c2f_valid"], b["c2f_valid"])
        assert a["caption"], "no caption"


@pytest.mark.parametrize("lock", sorted(LOCKS))
def test_the_runtime_alone_plans_on_the_shipped_default_without_torch(built, here, tmp_path, lock):
    """The vehicle's install: the runtime's dependencies at a lock's versions (tokenizers 1.x in today's lock,
    0.x in the lowest), the wheel, no extras; it plans with no bundle given, so on the shipped default."""
    py = _runtime_venv(tmp_path / "venv", built[0], "--require-hashes", "--no-deps", "-r", LOCKS[lock])
    # run outside the source tree: there the repository's own linkvla/ folder would shadow the wheel
    there = json.loads(_run([py, PROBE], cwd=tmp_path).stdout)
    assert Path(there["bundle"]).is_relative_to(tmp_path / "venv")  # the wheel's own bundle, not the checkout's
    _same_plans(there, here)
    frame = tmp_path / "frame.png"
    _run([py, "-c", f"import cv2; from linkvla.sim.render import road_frame; cv2.imwrite({str(frame)!r}, road_frame(0.0))"], cwd=tmp_path)
    plan = json.loads(_run([tmp_path / "venv" / "bin" / "linkvla-run", "--image", frame], cwd=tmp_path).stdout)
    assert plan["valid"] and len(plan["path"]) == 20 and len(plan["speed_waypoints"]) == 10


@pytest.fixture(scope="module")
def offline(tmp_path_factory) -> tuple[Path, Path]:
    """(wheelhouse, the venv it installed into): the bridge lock's wheelhouse, installed with `pip --isolated
    install --no-index` (no pip.conf and no PIP_* variables, so no index or other folder than the wheelhouse is
    seen), as an offline vehicle installs it."""
    tmp = tmp_path_factory.mktemp("offline")
    house = tmp / "wheelhouse"
    _run([sys.executable, ROOT / "tools" / "wheelhouse.py", "--lock", BRIDGE_LOCK, "-o", house], cwd=tmp)
    assert (house / "bundle" / "bundle.json").is_file() and len(list(house.glob("linkvla_edge-*.whl"))) == 1
    assert "'linkvla-edge[bridge]'" in (house / "INSTALL.txt").read_text()
    py = tmp / "venv" / "bin" / "python"
    venv.create(py.parents[1], with_pip=True)
    _run([py, "-m", "pip", "--isolated", "install", "-q", "--no-index", "--find-links", house, "linkvla-edge[bridge]"])
    return house, py.parents[1]


def test_the_wheelhouse_installs_with_no_index_and_plans(here, offline, tmp_path):
    house, env = offline
    _same_plans(json.loads(_run([env / "bin" / "python", PROBE, house / "bundle"], cwd=tmp_path).stdout), here)


def test_the_wheelhouse_runs_the_service_offline(offline, tmp_path):
    """linkvla-run --zenoh from the offline venv: a JPEG in over loopback zenoh, its plan back, the plan's frames in
    the CAN log as the DBC lays them out (decoded by cantools and python-can, not by the toolkit), and SIGTERM
    exits 0."""
    import can
    import cantools
    import cv2
    import zenoh
    from linkvla.sim.render import road_frame

    house, env = offline
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = tmp_path / "plans.log"
    proc = subprocess.Popen([env / "bin" / "linkvla-run", house / "bundle", "--zenoh", "--listen",
                             f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--can-log", log],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        assert json.loads(proc.stdout.readline())["serving"] == "linkvla/car0"
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        plans: list[dict] = []
        with zenoh.open(conf) as client:
            client.declare_subscriber("linkvla/car0/plan", lambda s: plans.append(json.loads(s.payload.to_bytes())))
            deadline = time.monotonic() + 60
            while not plans and time.monotonic() < deadline:  # until the subscription has met the service
                client.put("linkvla/car0/camera", cv2.imencode(".jpg", road_frame(0.001))[1].tobytes())
                time.sleep(0.5)
        assert plans, "no plan came back"
        time.sleep(0.5)  # the CAN sender's thread writes the plan's frames
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert json.loads(out.strip().splitlines()[-1])["stopped"]["plans_out"] >= 1
    assert len(plans[0]["path"]) == 20 and len(plans[0]["speed_waypoints"]) == 10
    db = cantools.database.load_file(ROOT / "bridge" / "assets" / "linkvla.dbc")
    decoded = [(db.get_message_by_frame_id(m.arbitration_id).name, db.decode_message(m.arbitration_id, m.data))
               for m in can.LogReader(str(log))]
    assert {"LINKVLA_PLAN_HEADER", "LINKVLA_PLAN_POINT", "LINKVLA_STATUS"} <= {name for name, _ in decoded}
    first = {d["PointIndex"]: (d["X"], d["Y"]) for name, d in decoded
             if name == "LINKVLA_PLAN_POINT" and d["TrajectoryId"] == plans[0]["seq"] % 256}  # each frame planned, so
    # the n-th plan is the n-th frame and the n-th trajectory on CAN
    np.testing.assert_allclose([first[i] for i in sorted(first)], plans[0]["path"] + plans[0]["speed_waypoints"],
                               atol=0.005 + 1e-9)
