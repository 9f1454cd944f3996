"""The files the toolkit ships under core/assets/: the embedded default model and the tiny preset's tokenizer.

They are data, found without importing torch, so the runtime can name the cached default bundle on a
vehicle image that has no export extra; linkvla.export.default loads the model from here.
"""

from __future__ import annotations

from pathlib import Path

from .bundle_format import sha256

ASSETS = Path(__file__).parent / "assets"
DEFAULT_MODEL_DIR = ASSETS / "default"  # the toolkit's checkpoint format: linkvla.json, model.safetensors, tokenizer.json
TINY_TOKENIZER = ASSETS / "tiny-tokenizer.json"  # rebuilt by `python -m linkvla.export.tokenizer`
TINY_TEXT_VOCAB = 512  # the tiny tokenizer's 506 learned tokens + 6 chat-template special tokens


class MissingAssetError(FileNotFoundError):
    """A shipped file is not where the package put it: the installation is incomplete."""


def default_weights_id() -> str:
    """First 12 hex digits of the default weights' SHA-256: names the cached default bundle."""
    weights = DEFAULT_MODEL_DIR / "model.safetensors"
    if not weights.is_file():
        raise MissingAssetError(f"the embedded default model is missing ({weights}); reinstall linkvla-edge")
    return sha256(weights)[:12]
