"""The cached bundles of the embedded default model (export/default_model.py), or of a preset, that commands
use without a bundle.

The default is the tiny preset trained by `linkvla-train` on the synthetic world (docs/model-card.md),
shipped in the toolkit's checkpoint format under core/assets/default/ (linkvla.core.shipped): a few MB
of weights, the config and the tokenizer. It follows instructions in that world; it is not a driving model.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from linkvla.core.shipped import TINY_TEXT_VOCAB, TINY_TOKENIZER
from linkvla.runtime.bundle_cache import bundle_problem, cached_bundle, default_bundle_dir, shipped_bundle

from .bundle import write_bundle
from .check import check_golden_into_manifest
from .config import LinkVLAConfig, preset
from .default_model import default_model, default_source
from .model import LinkVLA, init_weights
from .qwen2_tokenizer import qwen2_vocabulary, tokenizer_from_slow_files
from .simlingo import SimLingo, init_simlingo, simlingo_preset
from .simlingo_bundle import write_simlingo_bundle

SIMLINGO = "simlingo-"  # a model name "simlingo-PRESET": that preset's backbone with SimLingo's heads

GRAPH_CACHE = "graphs"  # beside the cached bundles: the default model's traced graphs (export/graph_cache.py)


def ensure_default_bundle(recipe: str = "int8", model: str = "default") -> Path:
    """The default's int8 bundle as the package ships it; any other, exported into the cache on first use,
    and exported again if the cached one fails its check (a file missing, truncated or changed since export).

    model "default": the embedded default model; a preset name ("internvl2-1b"): that preset with random
    weights from seed 0, for profiling real sizes without a checkpoint; "simlingo-" + a preset name: the same
    with SimLingo's MLP heads (export/simlingo.py). Processes that ask at once take
    turns on a lock file beside the bundle: one exports, the others then find its bundle.
    """
    if (shipped := shipped_bundle(recipe, model)) is not None:
        return shipped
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
        t0 = time.perf_counter()

        def progress(step: str) -> None:  # minutes at real size: say where it is
            print(f"linkvla:   [{time.perf_counter() - t0:5.0f} s] {step}", file=sys.stderr, flush=True)

        with tempfile.TemporaryDirectory(prefix="linkvla-vocab-") as workdir:
            _export(model, recipe, path, Path(workdir), progress)
        progress("golden check")
        check_golden_into_manifest(path)
    return path


def _export(model: str, recipe: str, path: Path, workdir: Path, progress) -> None:
    """One cached bundle: the embedded default, a preset with random weights, or a preset with SimLingo's heads."""
    if model.startswith(SIMLINGO):
        name = model.removeprefix(SIMLINGO)
        tokenizer = simlingo_tokenizer(preset(name), workdir)
        source = {"kind": "random", "preset": model, "seed": 0, "tokenizer": tokenizer.name}
        write_simlingo_bundle(init_simlingo(SimLingo(simlingo_preset(name)), seed=0).eval(), tokenizer, path,
                              recipe=recipe, source=source, golden=1, progress=progress)
        return
    if model == "default":
        net, tokenizer = default_model()
        source, cases = default_source(), 6
    else:
        tokenizer = preset_tokenizer(preset(model), workdir)
        net = init_weights(LinkVLA(preset(model)), seed=0).eval()
        source, cases = {"kind": "random", "preset": model, "seed": 0, "tokenizer": tokenizer.name}, 1
    # the default's float32 graphs (4 MB) are kept for its other recipes; a real-size preset's (GBs) are not
    graphs = path.parent / GRAPH_CACHE if model == "default" else None
    write_bundle(net, tokenizer, path, recipe=recipe, source=source, golden_cases=cases, graph_cache=graphs,
                 progress=progress)


def preset_tokenizer(cfg: LinkVLAConfig, workdir: Path) -> Path:
    """The tokenizer file a preset's random-weight bundle is exported with: the tiny tokenizer for the tiny
    vocabulary; otherwise Qwen2's with InternVL2's added tokens (export/qwen2_tokenizer.py), written into
    workdir, so real-size prompts have the lengths a real checkpoint gives them."""
    if cfg.language.text_vocab == TINY_TEXT_VOCAB:
        return TINY_TOKENIZER
    tok = tokenizer_from_slow_files(qwen2_vocabulary(workdir))
    if tok.get_vocab_size(with_added_tokens=True) != cfg.language.text_vocab:
        raise ValueError(f"preset {cfg.name!r}: Qwen2's tokenizer has {tok.get_vocab_size(with_added_tokens=True)} "
                         f"tokens, the preset's text vocabulary {cfg.language.text_vocab}")
    out = workdir / "qwen2-internvl2-tokenizer.json"
    tok.save(str(out))
    return out


def simlingo_tokenizer(cfg: LinkVLAConfig, workdir: Path) -> Path:
    """preset_tokenizer's file with the tokens SimLingo's data pipeline adds (core/simlingo_prompt.py)."""
    from linkvla.core.simlingo_prompt import SIMLINGO_ADDED
    from tokenizers import AddedToken, Tokenizer

    tok = Tokenizer.from_file(str(preset_tokenizer(cfg, workdir)))
    tok.add_special_tokens([AddedToken(t, special=True, normalized=False) for t in SIMLINGO_ADDED])
    out = workdir / "simlingo-tokenizer.json"
    tok.save(str(out))
    return out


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
