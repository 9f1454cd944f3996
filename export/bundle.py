"""Writing a bundle: export each graph, fuse and quantize it, share its weights, record the manifest.

The layout of a bundle and how the runtime reads it: linkvla/runtime/bundle.py.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import torch
from linkvla.core.bundle_format import (
    BUNDLE_FORMAT,
    BUNDLE_VERSION,
    GOLDEN_FILE,
    INT4_BLOCK,
    MANIFEST_FILE,
    RECIPES,
    TOKENIZER_FILE,
    WEIGHTS_FILE,
    sha256,
)
from linkvla.core.camera import IMAGENET_MEAN, IMAGENET_STD, SIMLINGO_CAMERA
from linkvla.core.contract import GRAPH_NAMES, VISION, graph_table
from linkvla.core.prompt import SPECIAL_TOKENS, Prompt, PromptTemplate, build_prompt, load_tokenizer
from linkvla.runtime.preprocess import ImageSpec, preprocess
from linkvla.sim.language import instruction
from linkvla.sim.render import render
from linkvla.sim.scene import MODES, Scene
from linkvla.sim.seeds import calibration_scenes, golden_scenes

import linkvla

from .config import LinkVLAConfig
from .generate import generate_ar, generate_c2f
from .graph_cache import GraphCache, model_key
from .graphs import PrefillGraph
from .model import LinkVLA
from .onnx_export import export_graph
from .quantize import apply
from .weights import ALIGN, WeightStore

RECIPE_TEXT = {
    "float32": "float32 weights; onnxruntime transformer-optimizer fusions",
    "int8": "decoder graphs: dynamic int8 (onnxruntime.quantization.quantize_dynamic, QInt8 weights, per tensor) "
            "of every MatMul with a constant weight and the embedding Gather, fusions first; vision graph: static "
            "int8 (nncf, QuantizeLinear/DequantizeLinear, per-channel weights) of the linear layers and the patch "
            "Conv, calibrated on camera frames (quantization.calibration says which), attention float",
    "int4": f"decoder graphs: MatMulNBits 4-bit weights (block {INT4_BLOCK}, symmetric, accuracy level 4) except "
            "the text and action heads and the embedding, which are dynamic int8, fusions first; vision graph as int8",
}
# Frames whose activation ranges calibrate a quantized vision graph (training scenes, linkvla.sim.seeds):
# one per instruction family, so that objects and stop lines are among them. 4 frames (no object, no stop)
# left the grounded default's int8 plans 0.76 m off float32 on the golden cases; 7 give 0.03 m.
CALIBRATION_FRAMES = len(MODES)

# Golden cases: held-out scenes of the synthetic world (their instruction families; seeds from
# linkvla.sim.seeds), so the check runs on frames and prompts like the ones the model plans on; fixed so
# every bundle is checked on the same inputs.
GOLDEN_MODES = ("none", "faster", "lane_change", "slower", "stop", "objects")


class ExportError(RuntimeError):
    """The export cannot proceed (existing output, bad option); the message says what to do."""


def image_section(cfg: LinkVLAConfig) -> dict:
    """bundle.json's "image": what the runtime's preprocessing reads (ImageSpec.from_bundle)."""
    return {"tiles_per_frame": cfg.tiles_per_frame, "tile_size": cfg.vision.image_size,
            "tokens_per_tile": cfg.tokens_per_tile, "mean": IMAGENET_MEAN, "std": IMAGENET_STD, "camera": SIMLINGO_CAMERA}


def frame_tiles(cfg: LinkVLAConfig, scene: Scene) -> np.ndarray:
    """A scene drawn as wide as the model's tile count needs (the SimLingo camera for 2 tiles), preprocessed
    as the runtime does: (tiles, 3, S, S)."""
    camera = dict(SIMLINGO_CAMERA, width=SIMLINGO_CAMERA["height"] * cfg.tiles_per_frame)
    return preprocess(render(scene, camera), ImageSpec.from_bundle(image_section(cfg)))


def golden_inputs(model: LinkVLA, tokenizer_file: Path, template: PromptTemplate, n: int = len(GOLDEN_MODES)) -> list[dict]:
    """Frames of the golden scenes, drawn as wide as the model's tile count needs (the SimLingo camera for 2 tiles),
    preprocessed as the runtime does, with their planning prompts."""
    cfg, tok = model.cfg, load_tokenizer(tokenizer_file)
    n_img = cfg.tiles_per_frame * cfg.tokens_per_tile
    cases = []
    for scene in golden_scenes(GOLDEN_MODES[:n]):
        prompt = build_prompt(tok, model.layout, model.codebook, n_image_tokens=n_img, speed=scene.speed,
                              target=scene.targets, instruction=instruction(scene), template=template)
        pixels = frame_tiles(cfg, scene)
        assert pixels.shape[0] == cfg.tiles_per_frame, f"golden frame gives {pixels.shape[0]} tiles"
        cases.append({"pixel_values": pixels, "input_ids": prompt.ids, "image_positions": prompt.image_positions})
    return cases


def calibration_tiles(cfg: LinkVLAConfig, frames: int = CALIBRATION_FRAMES) -> list[np.ndarray]:
    """The tiles of `frames` training scenes: what a quantized vision graph is calibrated on by default."""
    return [tile for scene in calibration_scenes(frames) for tile in frame_tiles(cfg, scene)]


def calibration_set(cfg: LinkVLAConfig, images: list[np.ndarray] | None = None) -> tuple[list[np.ndarray], dict]:
    """The tiles a quantized vision graph is calibrated on and what bundle.json records of them: the user's
    camera frames (BGR, as the runtime takes them) where given, since a model trained on real images is best
    calibrated on images like the ones it will see; else the synthetic world's training scenes."""
    if images is None:
        tiles = calibration_tiles(cfg)
        return tiles, {"frames": CALIBRATION_FRAMES, "tiles": len(tiles), "source": "linkvla.sim.seeds.calibration_scenes"}
    if not images:
        raise ExportError("no calibration frames given; pass camera frames, or none for the synthetic world's")
    spec = ImageSpec.from_bundle(image_section(cfg))
    tiles = [tile for image in images for tile in preprocess(image, spec)]
    return tiles, {"frames": len(images), "tiles": len(tiles), "source": "the exporter's frames (linkvla-export --calibration)"}


@torch.no_grad()
def golden_outputs(model: LinkVLA, cases: list[dict]) -> list[dict]:
    """What the PyTorch reference says for each golden case: per-graph outputs and both plans' tokens."""
    prefill = PrefillGraph(model)
    lc = model.cfg.language
    empty = tuple(torch.zeros(1, lc.kv_heads, 0, lc.head_dim) for _ in range(2 * lc.layers))
    out = []
    for c in cases:
        pixels = torch.from_numpy(c["pixel_values"])
        prompt = Prompt(ids=c["input_ids"], image_positions=c["image_positions"])
        image = model.vision(pixels)
        goal, last, *_ = prefill(torch.from_numpy(c["input_ids"])[None], image, torch.from_numpy(c["image_positions"]),
                                 torch.arange(len(c["input_ids"]))[None], *empty)
        c2f, ar = generate_c2f(model, pixels, prompt), generate_ar(model, pixels, prompt)
        out.append({"image_embeds": image.numpy(), "goal_logits": goal[0].numpy(), "last_logits": last[0].numpy(),
                    "c2f_tokens": c2f.tokens, "c2f_coarse": c2f.coarse, "ar_tokens": ar.tokens})
    return out


def save_golden(path: Path, cases: list[dict], outputs: list[dict]) -> None:
    arrays = {f"{i}/{k}": v for i, (c, o) in enumerate(zip(cases, outputs, strict=True)) for k, v in {**c, **o}.items()}
    np.savez(path, **arrays)


def load_golden(path: Path) -> list[dict]:
    with np.load(path) as z:
        cases: dict[int, dict] = {}
        for key in z.files:
            i, name = key.split("/", 1)
            cases.setdefault(int(i), {})[name] = z[key]
    return [cases[i] for i in sorted(cases)]


def write_bundle(
    model: LinkVLA,
    tokenizer_file: Path,
    out: Path,
    *,
    recipe: str = "float32",
    opset: int = 18,
    source: dict,
    overwrite: bool = False,
    template: PromptTemplate | None = None,
    golden_cases: int = len(GOLDEN_MODES),
    calibration_images: list[np.ndarray] | None = None,
    graph_cache: Path | None = None,
    progress: Callable[[str], None] = lambda s: None,
) -> Path:
    """Export `model` into the bundle directory `out`; returns `out`. calibration_images: camera frames that
    calibrate a quantized vision graph (calibration_set); default, the synthetic world's. graph_cache: a
    folder that keeps the float32 graphs torch.onnx wrote, for the next export of the same weights
    (export/graph_cache.py). The bundle is written in a staging folder beside `out` and renamed into place
    last, so `out` never holds half a bundle."""
    check_recipe(recipe, calibration_images)
    out, template = Path(out), template or PromptTemplate()
    clear_output(out, overwrite)
    calibration, calibrated = calibration_set(model.cfg, calibration_images) if recipe != "float32" else (None, None)
    with staging_folder(out) as (staging, final):
        graphs = _write_graphs(model, recipe, opset, staging, final, calibration,
                               GraphCache(graph_cache) if graph_cache is not None else None, progress)
        shutil.copyfile(tokenizer_file, final / TOKENIZER_FILE)
        progress("golden inputs and PyTorch outputs")
        cases = golden_inputs(model, tokenizer_file, template, n=golden_cases)
        save_golden(final / GOLDEN_FILE, cases, golden_outputs(model, cases))
        write_manifest(final, _manifest(model, recipe, opset, template, graphs, calibrated, source))
    return out


def check_recipe(recipe: str, calibration_images: list[np.ndarray] | None) -> None:
    if recipe not in RECIPES:
        raise ExportError(f"unknown quantization {recipe!r}; choose one of {', '.join(RECIPES)}")
    if recipe == "float32" and calibration_images is not None:
        raise ExportError("calibration frames apply to a quantized bundle (int8, int4); float32 has nothing to calibrate")


def clear_output(out: Path, overwrite: bool) -> None:
    """Make room for the bundle at `out`: refuse a folder that holds anything but a bundle, replace a bundle only
    when told to."""
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise ExportError(f"{out} exists and is not empty; pass --overwrite to replace it or choose another -o")
        if not (out / MANIFEST_FILE).is_file():
            raise ExportError(f"{out} is not a bundle directory (no {MANIFEST_FILE}); refusing to overwrite it")
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)


@contextlib.contextmanager
def staging_folder(out: Path):
    """(staging folder, the bundle folder inside it) beside `out` on its file system; the bundle folder is renamed
    to `out` when the block ends without an exception, and the staging folder is removed either way."""
    staging = Path(tempfile.mkdtemp(prefix=".linkvla-export-", dir=out.parent))
    try:
        final = staging / "bundle"
        final.mkdir()
        yield staging, final
        final.rename(out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


@dataclass(frozen=True)
class WrittenGraphs:
    """What _write_graphs leaves in the bundle folder, as bundle.json records it."""

    names: list[str]  # in the order they were written
    reports: dict[str, dict]  # graph -> its quantization report
    weights: dict  # the shared weights file: tensors, references, bytes, alignment


def _write_graphs(model: LinkVLA, recipe: str, opset: int, staging: Path, final: Path,
                  calibration: list[np.ndarray] | None, cache: GraphCache | None,
                  progress: Callable[[str], None]) -> WrittenGraphs:
    """LinkVLA's graphs (GRAPH_NAMES) through write_graphs, each traced or taken from the graph cache."""
    cfg, lc = model.cfg, model.cfg.language
    head_widths = {model.layout.text_vocab, model.layout.vocab_size - model.layout.text_vocab}
    return write_graphs(GRAPH_NAMES, lambda name, raw: export_graph(model, name, raw, opset=opset), recipe, staging,
                        final, calibration, progress,
                        widths=lambda name: (cfg.vision.heads, cfg.vision.hidden) if name == VISION else (lc.heads, lc.hidden),
                        head_widths=lambda name: head_widths, cache=cache, key=model_key(model, opset) if cache else "")


def write_graphs(names: tuple[str, ...], export: Callable[[str, Path], None], recipe: str, staging: Path, final: Path,
                 calibration: list[np.ndarray] | None, progress: Callable[[str], None], *,
                 widths: Callable[[str], tuple[int, int]], head_widths: Callable[[str], set[int]],
                 cache: GraphCache | None = None, key: str = "") -> WrittenGraphs:
    """Each graph exported (export(name, raw path), or taken from the graph cache under `key`), fused and quantized
    by `recipe`, its weights moved into the one shared weights file; one graph's intermediates on disk at a time
    (GBs at real size). widths: a graph's (attention heads, width) for the fusions; head_widths: the output widths
    of the matrices int4 keeps at 8 bit (export/quantize.py)."""
    reports, written = {}, []
    with WeightStore(final / WEIGHTS_FILE) as store:
        for name in names:
            raw = staging / "raw" / f"{name}.onnx"
            if cache and cache.fetch(key, name, raw):
                progress(f"{name}: from the graph cache")
            else:
                progress(f"{name}: export")
                export(name, raw)
                if cache:
                    cache.store(key, name, raw)
            progress(f"{name}: {recipe}")
            heads, width = widths(name)
            done, report = apply(recipe, name, raw, staging / "work", heads=heads, hidden=width,
                                 head_widths=head_widths(name), calibration=calibration if name == VISION else None)
            reports[name] = report.to_dict()
            onnx.save(store.externalize(done), str(final / f"{name}.onnx"))
            written.append(name)
            shutil.rmtree(staging / "raw")
            shutil.rmtree(staging / "work", ignore_errors=True)
        weights = {"file": WEIGHTS_FILE, "unique_tensors": store.unique_tensors, "references": store.references,
                   "tensor_bytes": store.bytes_written, "alignment": ALIGN}
    return WrittenGraphs(written, reports, weights)


def _manifest(model: LinkVLA, recipe: str, opset: int, template: PromptTemplate, graphs: WrittenGraphs,
              calibrated: dict | None, source: dict) -> dict:
    """bundle.json without its file table: what the bundle holds and how it was made."""
    cfg = model.cfg
    holds = {
        "model": cfg.to_dict(),
        "parameters": sum(p.numel() for p in model.parameters()),
        "codebook": model.codebook.to_dict(),
        "layout": model.layout.to_dict(),
        "prompt": {"template": template.to_dict(), "tokenizer": TOKENIZER_FILE, "special_tokens": list(SPECIAL_TOKENS)},
        "image": image_section(cfg),
        "plan": cfg.action.schedule().to_dict(),
    }
    return manifest(holds, graph_table(cfg.graph_dims()), graphs, recipe, opset, calibrated, source)


def manifest(holds: dict, table: dict, graphs: WrittenGraphs, recipe: str, opset: int, calibrated: dict | None,
             source: dict) -> dict:
    """bundle.json without its file table: the format, then what the model's bundle `holds` (its config, prompt,
    image and plan sections), then its graphs by the contract `table` and how they were made."""
    return {
        "format": BUNDLE_FORMAT,
        "bundle_version": BUNDLE_VERSION,
        "toolkit_version": linkvla.__version__,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        **holds,
        "graphs": {name: {"file": f"{name}.onnx", **table[name]} for name in graphs.names},
        "opset": opset,
        "onnx_versions": {"onnx": onnx.__version__, "torch": torch.__version__},
        "weights": graphs.weights,
        "quantization": {"recipe": recipe, "description": RECIPE_TEXT[recipe], "graphs": graphs.reports,
                         **({"calibration": {"graph": VISION, **calibrated}} if calibrated else {})},
        "source": source,
        "golden": GOLDEN_FILE,
    }


def write_manifest(final: Path, manifest: dict) -> None:
    """bundle.json with the table of every file beside it: bytes and SHA-256, what Bundle.verify checks."""
    manifest["files"] = {f.name: {"bytes": f.stat().st_size, "sha256": sha256(f)} for f in sorted(final.iterdir())}
    (final / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
