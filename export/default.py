"""The embedded default model: what `linkvla-export` exports when no checkpoint is given.

Until the trained default of the training issue is committed, it is the tiny preset initialised from a
fixed seed: the plan mechanics, the export and the runtime are real; the waypoints carry no meaning.
"""

from __future__ import annotations

from pathlib import Path

from .config import preset
from .model import LinkVLA, init_weights
from .tokenizer import TINY_TOKENIZER

DEFAULT_SEED = 0
DEFAULT_STD = 0.2  # wider than the usual 0.02 so that random logits have clear argmaxes to compare


def default_source() -> dict:
    return {"kind": "default", "preset": "tiny", "seed": DEFAULT_SEED, "std": DEFAULT_STD}


def default_model() -> tuple[LinkVLA, Path]:
    """(model, tokenizer file) of the embedded default."""
    return init_weights(LinkVLA(preset("tiny")), seed=DEFAULT_SEED, std=DEFAULT_STD).eval(), TINY_TOKENIZER
