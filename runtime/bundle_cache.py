"""Where the bundles of the embedded default (and of the presets) are: the default's int8 bundle ships with
the package (core/assets/default-bundle); every other one is exported once into ~/.cache/linkvla-edge (or
$LINKVLA_CACHE), one folder per model and recipe.

Torch-free: it only names and checks folders. Filling one (exporting the embedded default or a preset) needs
the export extra and lives in linkvla.export.cache_export.ensure_default_bundle.
"""

from __future__ import annotations

import os
from pathlib import Path

from linkvla.core.bundle_format import BUNDLE_VERSION, INT4_BLOCK
from linkvla.core.shipped import DEFAULT_BUNDLE_DIR, DEFAULT_BUNDLE_RECIPE, MissingAssetError, default_weights_id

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


def default_bundle() -> Path:
    """The embedded default's int8 bundle as the package ships it, checked. BundleError when it fails its
    check: a damaged install, or a default retrained without exporting its bundle again."""
    from .bundle import Bundle

    try:
        exported_from = Bundle.open(DEFAULT_BUNDLE_DIR, verify=True).manifest.get("source", {}).get("weights")
    except BundleError as e:
        problem = str(e)
    else:
        if exported_from == default_weights_id():
            return DEFAULT_BUNDLE_DIR
        problem = (f"it was exported from the weights {exported_from}, the embedded default's are "
                   f"{default_weights_id()}; `make default-bundle` exports it again")
    raise BundleError(f"the default bundle shipped with linkvla-edge ({DEFAULT_BUNDLE_DIR}) fails its check: {problem}. "
                      "Reinstall linkvla-edge, or pass a bundle directory")


def shipped_bundle(recipe: str = "int8", model: str = "default") -> Path | None:
    """The bundle the package ships for this recipe and model (default_bundle), or None when it ships none:
    then the cache holds it."""
    return default_bundle() if (recipe, model) == (DEFAULT_BUNDLE_RECIPE, "default") else None
