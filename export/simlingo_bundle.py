"""Writing a bundle with the MLP head (SimLingo): its three graphs, golden cases and manifest.

The bundle's layout, recipes and file hashes are LinkVLA's (linkvla.core.bundle_format); bundle.json's
"head" is "mlp" and its graphs are linkvla.core.contract.mlp_graph_table's. The runtime reads it with
linkvla.runtime.mlp_phases.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from linkvla.core.bundle_format import (
    GOLDEN_FILE,
    TOKENIZER_FILE,
)
from linkvla.core.contract import DRIVING, LANGUAGE, MLP, VISION, mlp_graph_table
from linkvla.core.prompt import SPECIAL_TOKENS, SpecialIds, load_tokenizer
from linkvla.core.schedule import PlanSchedule
from linkvla.core.simlingo_prompt import SimLingoPrompt, SimLingoTemplate, build_simlingo_prompt
from linkvla.sim.seeds import golden_scenes

from .bundle import (
    GOLDEN_MODES,
    calibration_set,
    check_recipe,
    clear_output,
    frame_tiles,
    image_section,
    manifest,
    save_golden,
    staging_folder,
    write_graphs,
    write_manifest,
)
from .onnx_export import export_module
from .simlingo import SimLingo
from .simlingo_graphs import MLP_GRAPH_MODULES, example_inputs
from .simlingo_plan import MAX_ANSWER, simlingo_plan

# Golden cases answer with at most this many tokens: SimLingo's own cap, so a model that never says
# <|im_end|> is checked as the runtime would run it.
GOLDEN_ANSWER = MAX_ANSWER


# The matrices int4 keeps at 8 bit, by their output width: the text head in the language graph, the last layer of
# the route and speed heads (metres, x and y) in the driving graph.
HEAD_WIDTHS = {DRIVING: {2}}


def golden_cases(model: SimLingo, tokenizer_file: Path, n: int = len(GOLDEN_MODES)) -> list[dict]:
    """The first n held-out golden scenes as SimLingo's prompt and tiles (the LinkVLA bundle's frames)."""
    tok, cfg = load_tokenizer(tokenizer_file), model.cfg
    cases = []
    for scene in golden_scenes(GOLDEN_MODES[:n]):
        prompt = build_simlingo_prompt(tok, SimLingoTemplate(), n_image_tokens=cfg.tiles_per_frame * cfg.tokens_per_tile,
                                       speed=scene.speed, target=scene.targets)
        cases.append({"pixel_values": frame_tiles(cfg, scene), "input_ids": prompt.ids,
                      "image_positions": prompt.image_positions, "target_points": prompt.target_points,
                      "target_positions": prompt.target_positions})
    return cases


def golden_outputs(model: SimLingo, cases: list[dict], stop_id: int) -> list[dict]:
    out = []
    for c in cases:
        prompt = SimLingoPrompt(ids=c["input_ids"], image_positions=c["image_positions"],
                                target_points=c["target_points"], target_positions=c["target_positions"])
        plan = simlingo_plan(model, torch.from_numpy(c["pixel_values"]), prompt, stop_id, GOLDEN_ANSWER)
        out.append({"image_embeds": plan.image_embeds, "last_logits": plan.last_logits, "answer": np.asarray(plan.answer, np.int64),
                    "path": plan.path, "speed_waypoints": plan.speed})
    return out


def write_simlingo_bundle(model: SimLingo, tokenizer_file: Path, out: Path, *, recipe: str = "float32", opset: int = 18,
                          source: dict, overwrite: bool = False, calibration_images: list[np.ndarray] | None = None,
                          golden: int = len(GOLDEN_MODES), progress: Callable[[str], None] = lambda s: None) -> Path:
    """`model` into the bundle directory `out`, as export/bundle.py's write_bundle does for LinkVLA; golden: how
    many golden scenes to store (the real-size benchmark's random weights keep one)."""
    check_recipe(recipe, calibration_images)
    out, cfg, lc = Path(out), model.cfg, model.cfg.language
    clear_output(out, overwrite)
    calibration, calibrated = calibration_set(cfg, calibration_images) if recipe != "float32" else (None, None)
    table = mlp_graph_table(cfg.graph_dims())

    def export(name: str, raw: Path) -> None:
        args, spec = example_inputs(model, name)
        export_module(MLP_GRAPH_MODULES[name](model).eval(), args, spec, table[name], raw, opset)

    with staging_folder(out) as (staging, final):
        graphs = write_graphs(
            (VISION, LANGUAGE, DRIVING), export, recipe, staging, final, calibration, progress,
            widths=lambda name: (cfg.vision.heads, cfg.vision.hidden) if name == VISION else (lc.heads, lc.hidden),
            head_widths=lambda name: HEAD_WIDTHS.get(name, {lc.text_vocab}))
        shutil.copyfile(tokenizer_file, final / TOKENIZER_FILE)
        progress("golden inputs and PyTorch outputs")
        stop = SpecialIds.from_tokenizer(load_tokenizer(tokenizer_file)).im_end
        cases = golden_cases(model, tokenizer_file, golden)
        save_golden(final / GOLDEN_FILE, cases, golden_outputs(model, cases, stop))
        holds = {
            "head": MLP, "model": {"family": "simlingo", **cfg.to_dict()},
            "parameters": sum(p.numel() for p in model.parameters()),
            "prompt": {"template": SimLingoTemplate().to_dict(), "tokenizer": TOKENIZER_FILE,
                       "special_tokens": list(SPECIAL_TOKENS), "stop": "<|im_end|>", "max_answer": MAX_ANSWER},
            "image": image_section(cfg),
            "plan": PlanSchedule(n_path=cfg.head.n_path, n_speed=cfg.head.n_speed).to_dict(),
        }
        write_manifest(final, manifest(holds, table, graphs, recipe, opset, calibrated, source))
    return out
