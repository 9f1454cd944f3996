"""The embedded default model: what `linkvla-export` exports when no checkpoint is given.

It is the tiny preset trained by `linkvla-train` on the synthetic world (docs/model-card.md), committed
in the toolkit's checkpoint format under export/assets/default/: a few MB of weights, the config and the
tokenizer. It follows instructions in that world; it is not a driving model.
"""

from __future__ import annotations

import json
from pathlib import Path

from linkvla.runtime.cli import default_weights_id

from .checkpoint import load_checkpoint
from .model import LinkVLA

DEFAULT_DIR = Path(__file__).parent / "assets" / "default"


def default_source() -> dict:
    meta = json.loads((DEFAULT_DIR / "linkvla.json").read_text())
    return {"kind": "default", "preset": meta["config"]["name"], "weights": default_weights_id(),
            "trained": meta.get("training", {}).get("summary", "")}


def default_model() -> tuple[LinkVLA, Path]:
    """(model, tokenizer file) of the embedded default."""
    return load_checkpoint(DEFAULT_DIR), DEFAULT_DIR / "tokenizer.json"
