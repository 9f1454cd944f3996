"""The embedded default model, and the cached bundles of it (or of a preset) that commands use without a bundle.

The default is the tiny preset trained by `linkvla-train` on the synthetic world (docs/model-card.md),
shipped in the toolkit's checkpoint format under core/assets/default/ (linkvla.core.embedded): a few MB
of weights, the config and the tokenizer. It follows instructions in that world; it is not a driving model.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from linkvla.core.embedded import DEFAULT_MODEL_DIR, TINY_TOKENIZER, default_weights_id
from linkvla.runtime.cache import cached_bundle, default_bundle_dir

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
    """A bundle exported into the cache on first use.

    model "default": the embedded default model; a preset name ("internvl2-1b"): that preset with random
    weights from seed 0, for profiling real sizes without a checkpoint.
    """
    if (path := cached_bundle(recipe, model)) is not None:
        return path
    path = default_bundle_dir(recipe, model)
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
