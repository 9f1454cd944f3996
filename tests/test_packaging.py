"""The wheel installs into a fresh virtual environment without torch, and the runtime imports there."""

import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    out = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert out.returncode == 0, f"{cmd[:4]} failed ({out.returncode}):\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", out, ROOT])
    (whl,) = out.glob("linkvla_edge-*.whl")
    return whl


def test_wheel_maps_the_top_level_folders_onto_linkvla(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for module in ("linkvla/__init__.py", "linkvla/core/codebook.py", "linkvla/export/model.py",
                   "linkvla/bridge/__init__.py", "linkvla/core/assets/tiny-tokenizer.json", "linkvla/sim/scene.py",
                   "linkvla/train/loop.py", "linkvla/core/assets/default/model.safetensors",
                   "linkvla/core/assets/default/linkvla.json", "linkvla/core/assets/default/tokenizer.json",
                   "linkvla/bridge/assets/linkvla.dbc"):
        assert module in names
    assert not any(n.startswith(("core/", "export/", "runtime/", "bridge/", "sim/", "train/", "tests/")) for n in names)
    metadata = next(n for n in names if n.endswith("METADATA"))
    text = zipfile.ZipFile(wheel).read(metadata).decode()
    core = [line for line in text.splitlines() if line.startswith("Requires-Dist:") and "extra ==" not in line]
    assert not any("torch" in line for line in core), core


def test_runtime_imports_in_a_fresh_venv_without_torch(wheel, tmp_path):
    env = tmp_path / "venv"
    venv.create(env, with_pip=True)
    py = env / "bin" / "python"
    _run([py, "-m", "pip", "install", "-q", wheel])
    probe = (
        "import sys, numpy as np\n"
        "import linkvla.runtime as rt\n"
        "cb = rt.ActionCodebook()\n"
        "assert len(cb) == 5656 and cb.decode(cb.encode(np.zeros((1, 2)))).tolist() == [[0.0, 0.0]]\n"
        "import linkvla.sim as sim\n"
        "from linkvla.core.embedded import default_weights_id\n"
        "from linkvla.runtime.cache import default_bundle_dir\n"
        "s = sim.sample_scene(1, 'stop')\n"
        "assert sim.render(s).shape == (512, 1024, 3) and len(default_weights_id()) == 12\n"
        "assert default_bundle_dir().name.endswith(default_weights_id())\n"
        "assert 'torch' not in sys.modules\n"
        "try:\n"
        "    import torch\n"
        "except ImportError:\n"
        "    print('no torch')\n"
    )
    # run outside the source tree: there the repository's own linkvla/ folder would shadow the wheel
    out = _run([py, "-c", probe], cwd=tmp_path)
    assert out.stdout.strip() == "no torch"
