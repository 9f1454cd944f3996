"""Writing a bundle: export each graph, fuse and quantize it, share its weights, record the manifest.

The layout of a bundle and how the runtime reads it: linkvla/runtime/bundle.py.
"""

from __future__ import annotations

import datetime as _dt
import json
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
import torch
from linkvla.runtime.bundle import BUNDLE_FORMAT, BUNDLE_VERSION, sha256
from linkvla.runtime.prompt import SPECIAL_TOKENS, PromptTemplate, build_prompt, load_tokenizer

import linkvla

from .contract import GRAPH_NAMES, graph_table
from .generate import generate_ar, generate_c2f
from .graphs import PrefillGraph
from .model import LinkVLA
from .onnx_export import export_graph
from .quantize import RECIPES, apply
from .weights import ALIGN, WeightStore

WEIGHTS_FILE = "weights.bin"
GOLDEN_FILE = "golden.npz"
IMAGENET_MEAN = (0.485, 0.456, 0.406)  # FACTS.md section 3
IMAGENET_STD = (0.229, 0.224, 0.225)
# SimLingo's front camera (FACTS.md section 3): 1024 x 512, 110 deg horizontal FOV, bottom crop to 359 rows;
# mounted as in SimLingo / TransFuser++ (camera_pos [-1.5, 0, 2.0], level): 1.5 m behind the ego origin, 2 m up.
CAMERA = {"width": 1024, "height": 512, "fov_deg": 110.0, "crop_rows": 359, "mount_x_m": -1.5, "mount_z_m": 2.0}

RECIPE_TEXT = {
    "float32": "float32 weights; onnxruntime transformer-optimizer fusions",
    "int8": "dynamic int8 (onnxruntime.quantization.quantize_dynamic, QInt8 weights, per tensor) of every "
            "MatMul with a constant weight, the patch Conv and the embedding Gather; fusions first",
    "int4": "decoder graphs: MatMulNBits 4-bit weights (block 32, symmetric, accuracy level 4) except the text "
            "and action heads and the embedding, which are dynamic int8; vision graph as int8; fusions first",
}

# Golden cases: (speed m/s, target point m, instruction). Fixed so every bundle is checked on the same inputs.
GOLDEN_CASES = ((4.0, (22.0, -1.5), None), (9.5, (35.0, 6.0), "go faster"), (1.0, (8.0, -3.0), "change to the left lane"),
                (12.0, (45.0, 0.5), "slow down"), (0.0, (15.0, 2.0), "stop the car"))


class ExportError(RuntimeError):
    """The export cannot proceed (existing output, bad option); the message says what to do."""


def golden_inputs(model: LinkVLA, tokenizer_file: Path, template: PromptTemplate, seed: int = 1234,
                  n: int = len(GOLDEN_CASES)) -> list[dict]:
    cfg, tok = model.cfg, load_tokenizer(tokenizer_file)
    gen = torch.Generator().manual_seed(seed)
    side, n_img = cfg.vision.image_size, cfg.tiles_per_frame * cfg.tokens_per_tile
    cases = []
    for speed, target, instruction in GOLDEN_CASES[:n]:
        prompt = build_prompt(tok, model.layout, model.codebook, n_image_tokens=n_img, speed=speed,
                              target=np.array([target]), instruction=instruction, template=template)
        pixels = torch.randn(cfg.tiles_per_frame, 3, side, side, generator=gen)
        cases.append({"pixel_values": pixels.numpy(), "input_ids": prompt.ids, "image_positions": prompt.image_positions})
    return cases


@torch.no_grad()
def golden_outputs(model: LinkVLA, cases: list[dict]) -> list[dict]:
    """What the PyTorch reference says for each golden case: per-graph outputs and both plans' tokens."""
    from linkvla.runtime.prompt import Prompt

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


def _save_golden(path: Path, cases: list[dict], outputs: list[dict]) -> None:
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
    golden_cases: int = len(GOLDEN_CASES),
    progress: Callable[[str], None] = lambda s: None,
) -> Path:
    """Export `model` into the bundle directory `out`; returns `out`."""
    if recipe not in RECIPES:
        raise ExportError(f"unknown quantization {recipe!r}; choose one of {', '.join(RECIPES)}")
    out = Path(out)
    template = template or PromptTemplate()
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise ExportError(f"{out} exists and is not empty; pass --overwrite to replace it or choose another -o")
        if not (out / "bundle.json").is_file():
            raise ExportError(f"{out} is not a bundle directory (no bundle.json); refusing to overwrite it")
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cfg, lc = model.cfg, model.cfg.language
    table = graph_table(cfg)
    head_widths = {model.layout.text_vocab, model.layout.vocab_size - model.layout.text_vocab}
    staging = Path(tempfile.mkdtemp(prefix=".linkvla-export-", dir=out.parent))
    try:
        final = staging / "bundle"
        final.mkdir()
        reports = {}
        with WeightStore(final / WEIGHTS_FILE) as store:
            for name in GRAPH_NAMES:
                progress(f"{name}: export")
                raw = export_graph(model, name, staging / "raw" / f"{name}.onnx", opset=opset)
                progress(f"{name}: {recipe}")
                heads, width = (cfg.vision.heads, cfg.vision.hidden) if name == "vision" else (lc.heads, lc.hidden)
                done, report = apply(recipe, name, raw, staging / "work", heads=heads, hidden=width, head_widths=head_widths)
                reports[name] = report.to_dict()
                onnx.save(store.externalize(done), str(final / f"{name}.onnx"))
                shutil.rmtree(staging / "raw")  # GBs at real size: keep one graph's intermediates at a time
                shutil.rmtree(staging / "work", ignore_errors=True)
            weights = {"file": WEIGHTS_FILE, "unique_tensors": store.unique_tensors, "references": store.references,
                       "tensor_bytes": store.bytes_written, "alignment": ALIGN}
        shutil.copyfile(tokenizer_file, final / "tokenizer.json")
        progress("golden inputs and PyTorch outputs")
        cases = golden_inputs(model, tokenizer_file, template, n=golden_cases)
        _save_golden(final / GOLDEN_FILE, cases, golden_outputs(model, cases))
        manifest = {
            "format": BUNDLE_FORMAT,
            "bundle_version": BUNDLE_VERSION,
            "toolkit_version": linkvla.__version__,
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "model": cfg.to_dict(),
            "parameters": sum(p.numel() for p in model.parameters()),
            "codebook": model.codebook.to_dict(),
            "layout": model.layout.to_dict(),
            "prompt": {"template": template.to_dict(), "tokenizer": "tokenizer.json", "special_tokens": list(SPECIAL_TOKENS)},
            "image": {"tiles_per_frame": cfg.tiles_per_frame, "tile_size": cfg.vision.image_size,
                      "tokens_per_tile": cfg.tokens_per_tile, "mean": IMAGENET_MEAN, "std": IMAGENET_STD,
                      "camera": CAMERA},
            "plan": {"n_path": cfg.action.n_path, "n_speed": cfg.action.n_speed, "path_spacing_m": 1.0,
                     "speed_interval_s": 0.25},
            "graphs": {name: {"file": f"{name}.onnx", **table[name]} for name in GRAPH_NAMES},
            "opset": opset,
            "onnx_versions": {"onnx": onnx.__version__, "torch": torch.__version__},
            "weights": weights,
            "quantization": {"recipe": recipe, "description": RECIPE_TEXT[recipe], "graphs": reports},
            "source": source,
            "golden": GOLDEN_FILE,
        }
        files = sorted(p.name for p in final.iterdir())
        manifest["files"] = {f: {"bytes": (final / f).stat().st_size, "sha256": sha256(final / f)} for f in files}
        (final / "bundle.json").write_text(json.dumps(manifest, indent=2) + "\n")
        final.rename(out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out
