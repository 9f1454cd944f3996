"""The embedded default model, and the cached bundles of it (or of a preset) that commands use without a bundle.

The default is the tiny preset trained by `linkvla-train` on the synthetic world (docs/model-card.md),
shipped in the toolkit's checkpoint format under core/assets/default/ (linkvla.core.embedded): a few MB
of weights, the config and the tokenizer. It follows instructions in that world; it is not a driving model.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
from pathlib import Path

from linkvla.core.embedded import DEFAULT_MODEL_DIR, TINY_TOKENIZER, default_weights_id
from linkvla.runtime.cache import bundle_problem, cached_bundle, default_bundle_dir

from .bundle import write_bundle
from .check import check_golden_into_manifest
from .checkpoint import load_checkpoint
from .config import preset
from .model import LinkVLA, init_weights


def default_source() -> dict:
    meta = json.loads((DEFAULT_MODEL_DIR / "linkvla.json").read_text())
    return {"kind": "default", "preset": meta["config"]["name"], "weights": default_weights_id(),
            "trained": meta.get("training", {}).get("summary", "")}


def default_model() -> tuple[LinkVLA, Path]:
    """(model, tokenizer file) of the embedded default."""
    return load_checkpoint(DEFAULT_MODEL_DIR), DEFAULT_MODEL_DIR / "tokenizer.json"


def ensure_default_bundle(recipe: str = "int8", model: str = "default") -> Path:
    """A bundle exported into the cache on first use, and exported again if the cached one fails its check
    (a file missing, truncated or changed since export).

    model "default": the embedded default model; a preset name ("internvl2-1b"): that preset with random
    weights from seed 0, for profiling real sizes without a checkpoint. Processes that ask at once take
    turns on a lock file beside the bundle: one exports, the others then find its bundle.
    """
    path = default_bundle_dir(recipe, model)
    with _export_lock(path):
        if cached_bundle(recipe, model) is not None:
            if (problem := bundle_problem(path)) is None:
                return path
            print(f"linkvla: the cached bundle {path} fails its check ({problem}); exporting it again", file=sys.stderr)
            broken = path.with_name(f".{path.name}.broken-{os.getpid()}")
            path.rename(broken)  # aside first: a crash while deleting must not leave a half bundle under the name
            shutil.rmtree(broken)
        print(f"linkvla: exporting the {model} model ({recipe}) to {path} (once)", file=sys.stderr)
        if model == "default":
            net, tokenizer = default_model()
            source, cases = default_source(), 6
        else:
            net, tokenizer = init_weights(LinkVLA(preset(model)), seed=0).eval(), TINY_TOKENIZER
            source, cases = {"kind": "random", "preset": model, "seed": 0}, 1
        write_bundle(net, tokenizer, path, recipe=recipe, source=source, golden_cases=cases)
        check_golden_into_manifest(path)
    return path


@contextlib.contextmanager
def _export_lock(path: Path):
    """An exclusive advisory lock (POSIX flock, as on the Linux vehicle computers this targets) on
    `.<bundle>.lock` beside the bundle; released when the process ends, however it ends."""
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(f".{path.name}.lock"), "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
