"""The default bundles: the shipped int8 one, and the cached others, exported once even when several processes
ask for one at the same time, and again when the cached one fails its check."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

from linkvla.export.cache_export import GRAPH_CACHE
from linkvla.runtime.bundle_cache import bundle_problem, default_bundle_dir

ASK = ("from linkvla.export.cache_export import ensure_default_bundle; "
       "print(ensure_default_bundle('float32'))")


def test_two_processes_asking_at_once_export_once_and_leave_one_good_bundle(tmp_path, bundles, graph_cache):
    shutil.copytree(graph_cache, tmp_path / GRAPH_CACHE)  # the traced graphs a first export leaves: no tracing here
    env = {**os.environ, "LINKVLA_CACHE": str(tmp_path)}
    procs = [subprocess.Popen([sys.executable, "-c", ASK], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    results = [p.communicate(timeout=600) + (p.returncode,) for p in procs]
    assert [rc for _, _, rc in results] == [0, 0], [err[-2000:] for _, err, _ in results]
    assert sum("exporting the default model" in err for _, err, _ in results) == 1  # the other waited, then found it
    (bundle,) = [p for p in tmp_path.iterdir() if not p.name.startswith(".") and p.name != GRAPH_CACHE]
    assert bundle.name == default_bundle_dir("float32").name
    assert [out.strip() for out, _, _ in results] == [str(bundle)] * 2
    assert bundle_problem(bundle) is None  # no staging left behind, every hash matches
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".linkvla-export-")]
    # a cached bundle that fails its check is exported again, not used
    weights = bundle / "weights.bin"
    weights.write_bytes(weights.read_bytes()[:-100])
    again = subprocess.run([sys.executable, "-c", ASK], env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"the cached bundle {bundle} fails its check" in again.stderr and "exporting it again" in again.stderr
    assert again.stdout.strip() == str(bundle) and bundle_problem(bundle) is None


def test_the_shipped_default_bundle_is_the_export_of_the_embedded_default():
    """Its files match its manifest, its graphs meet the contract and their golden bounds, and PyTorch on the
    embedded default's weights reproduces its golden outputs: a default retrained without `make
    default-bundle` fails here."""
    from linkvla.core.shipped import DEFAULT_BUNDLE_DIR, DEFAULT_BUNDLE_RECIPE
    from linkvla.export.cache_export import ensure_default_bundle
    from linkvla.export.check import check_bundle
    from linkvla.export.default_model import default_source
    from linkvla.runtime.bundle import Bundle

    manifest = Bundle.open(DEFAULT_BUNDLE_DIR).manifest
    assert manifest["source"] == default_source() and manifest["quantization"]["recipe"] == DEFAULT_BUNDLE_RECIPE
    report = check_bundle(DEFAULT_BUNDLE_DIR)
    assert any(line.startswith("source: PyTorch re-run of default model reproduces") for line in report.lines), report.lines
    assert ensure_default_bundle(DEFAULT_BUNDLE_RECIPE) == DEFAULT_BUNDLE_DIR  # commands that ask get it, unexported
