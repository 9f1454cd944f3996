"""The files the toolkit ships under core/assets/: the embedded default model, its int8 bundle and the tiny
preset's tokenizer.

They are data, found without importing torch. The int8 bundle (about 4 MB) is what `linkvla-run` plans with
when no bundle is given, so a vehicle that installs the runtime alone plans without torch and without an
export; linkvla.export.default_model loads the model itself from here, and `make default-bundle` exports the
bundle again after the default is retrained.
"""

from __future__ import annotations

from pathlib import Path

from .bundle_format import sha256

ASSETS = Path(__file__).parent / "assets"
DEFAULT_MODEL_DIR = ASSETS / "default"  # the toolkit's checkpoint format: linkvla.json, model.safetensors, tokenizer.json
DEFAULT_BUNDLE_DIR = ASSETS / "default-bundle"  # `linkvla-export --quantize` of DEFAULT_MODEL_DIR, as shipped
DEFAULT_BUNDLE_RECIPE = "int8"  # the one recipe shipped; the others are exported into the cache on first use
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
