"""Where exported bundles are cached: ~/.cache/linkvla-edge (or $LINKVLA_CACHE), one folder per model and recipe.

Torch-free: it only names folders. Filling one (exporting the embedded default or a preset) needs the
export extra and lives in linkvla.export.default.ensure_default_bundle.
"""

from __future__ import annotations

import os
from pathlib import Path

from linkvla.core.bundle_format import BUNDLE_VERSION, INT4_BLOCK
from linkvla.core.embedded import MissingAssetError, default_weights_id

import linkvla

from .bundle import BundleError


def cache_dir() -> Path:
    return Path(os.environ.get("LINKVLA_CACHE", Path.home() / ".cache" / "linkvla-edge"))


# How a preset's stand-in bundle is made (random weights from seed 0, the preset's tokenizer); a new value
# when that changes. 2: the real-size presets tokenize with Qwen2's vocabulary (before: the tiny tokenizer).
PRESET_BUNDLE_REVISION = 2


def default_bundle_dir(recipe: str = "int8", model: str = "default") -> Path:
    """The cache folder of an exported default (or preset) bundle. It is named by the bundle format version,
    an int4 bundle by its block size, and the default's also by its weights' hash (a preset's by
    PRESET_BUNDLE_REVISION), so neither a newer toolkit nor a retrained default ever meets a stale bundle."""
    tag = f"int4-block{INT4_BLOCK}" if recipe == "int4" else recipe
    name = f"{model}-{linkvla.__version__}-b{BUNDLE_VERSION}-{tag}"
    if model != "default":
        name += f"-r{PRESET_BUNDLE_REVISION}"
    else:
        try:
            name += f"-{default_weights_id()}"
        except MissingAssetError as e:
            raise BundleError(str(e)) from None
    return cache_dir() / name


def cached_bundle(recipe: str = "int8", model: str = "default") -> Path | None:
    """The cached bundle's folder if it has been exported, else None (whether it is intact: bundle_problem)."""
    path = default_bundle_dir(recipe, model)
    return path if (path / "bundle.json").is_file() else None


def bundle_problem(path: Path) -> str | None:
    """Why the bundle at `path` cannot be used (a file missing, truncated or changed since export, another
    bundle version), or None when it opens with every file's hash checked."""
    from .bundle import Bundle

    try:
        Bundle.open(path, verify=True)
    except BundleError as e:
        return str(e)
    return None
