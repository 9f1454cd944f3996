"""The cached default bundle: exported once, even when several processes ask for it at the same time."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

from linkvla.export.default import GRAPH_CACHE
from linkvla.runtime.cache import bundle_problem, default_bundle_dir

ASK = ("from linkvla.export.default import ensure_default_bundle; "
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
