"""The embedded default model as a source: its PyTorch weights, and the name a bundle exported from it records.

Apart from export/cache_export.py, which exports and caches bundles of it and checks them (export/check.py), so that
the check can re-run the source model without importing the module that calls the check.
"""

from __future__ import annotations

import json
from pathlib import Path

from linkvla.core.shipped import DEFAULT_MODEL_DIR, default_weights_id

from .checkpoint import load_checkpoint
from .model import LinkVLA


def default_source() -> dict:
    """The `source` a bundle of the embedded default records in its bundle.json."""
    meta = json.loads((DEFAULT_MODEL_DIR / "linkvla.json").read_text())
    return {"kind": "default", "preset": meta["config"]["name"], "weights": default_weights_id(),
            "trained": meta.get("training", {}).get("summary", "")}


def default_model() -> tuple[LinkVLA, Path]:
    """(model, tokenizer file) of the embedded default."""
    return load_checkpoint(DEFAULT_MODEL_DIR), DEFAULT_MODEL_DIR / "tokenizer.json"
