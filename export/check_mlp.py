"""`linkvla-export --check` for an MLP-head (SimLingo) bundle: its golden cases and its source.

float32: every graph's outputs within FLOAT_TOLERANCE of PyTorch, the same answer tokens, the waypoints
within WAYPOINT_TOLERANCE_M. Quantized: the recipe's bounds on the prompt's text logits and on the
waypoints after PyTorch's answer; the plans after the bundle's own answer are reported beside them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from linkvla.core.bundle_format import MANIFEST_FILE
from linkvla.core.prompt import SpecialIds
from linkvla.core.simlingo_prompt import SimLingoPrompt
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.mlp_phases import MlpPhases

from .check_report import FLOAT_TOLERANCE, CheckError, CheckReport, check_fresh_golden, torch_missing

WAYPOINT_TOLERANCE_M = 1e-3  # float32 against PyTorch: the heads' cumulative sums add up the rounding of 20 steps
# What a quantized MLP-head bundle keeps of float32 on the golden scenes: the prompt's text-logit correlation,
# and the mean path and speed-waypoint deviation in metres (docs/how-to/run-simlingo.md has the measurements).
MLP_QUANT_BOUNDS = {"int8": {"min_logit_r": 0.99, "mean_m": 0.5}, "int4": {"min_logit_r": 0.95, "mean_m": 1.0}}


def _case_prompt(case: dict) -> SimLingoPrompt:
    return SimLingoPrompt(ids=case["input_ids"], image_positions=case["image_positions"],
                          target_points=case["target_points"], target_positions=case["target_positions"])


def _deviation(rows: list[np.ndarray]) -> dict:
    a = np.concatenate(rows)
    return {"mean": round(float(a.mean()), 4), "max": round(float(a.max()), 4)}


def _golden_pass(bundle: Bundle, phases: MlpPhases, cases: list[dict], exact: bool) -> dict:
    """Each golden case twice: the waypoints after PyTorch's own answer (teacher-forced: what quantization does to
    the decoder and the heads), and the whole plan as the runtime runs it, answering for itself."""
    stop, max_answer = SpecialIds.from_tokenizer(bundle.tokenizer()).im_end, int(bundle.manifest["prompt"]["max_answer"])
    where = f"vision on {phases.backends['vision']}"
    forced, free, min_r, worst, same_answers = [], [], 1.0, 0.0, 0
    for i, case in enumerate(cases):
        prompt = _case_prompt(case)
        embeds = phases.encode_image(case["pixel_values"])
        last, prompt_cache = phases.prefill(prompt, embeds)
        # both continue this one prompt: PyTorch's answer as one chunk, then the bundle's own, as plan() runs it
        _, cache = phases.language(case["answer"], len(prompt.ids), prompt_cache)
        path, speed = phases.drive(len(prompt.ids) + len(case["answer"]), cache)
        forced.append(np.linalg.norm(np.concatenate([path - case["path"], speed - case["speed_waypoints"]]), axis=-1))
        answer, path, speed = phases.after_prompt(last, prompt_cache, len(prompt.ids), stop, max_answer)
        free.append(np.linalg.norm(np.concatenate([path - case["path"], speed - case["speed_waypoints"]]), axis=-1))
        min_r = min(min_r, float(np.corrcoef(last, case["last_logits"])[0, 1]))
        same_answers += int(np.array_equal(answer, case["answer"]))
        if not exact:
            continue
        for what, got, want in (("image_embeds", embeds, case["image_embeds"]), ("last_logits", last, case["last_logits"])):
            err = float(np.abs(got - want).max())
            worst = max(worst, err)
            if err > FLOAT_TOLERANCE:
                raise CheckError(f"golden case {i} ({where}): {what} differs from PyTorch by {err:.2e} (> {FLOAT_TOLERANCE})")
        if not np.array_equal(answer, case["answer"]):
            raise CheckError(f"golden case {i} ({where}): the answer's tokens differ from PyTorch's")
        err = float(max(forced[-1].max(), free[-1].max()))
        if err > WAYPOINT_TOLERANCE_M:
            raise CheckError(f"golden case {i} ({where}): waypoints differ from PyTorch by {err:.2e} m (> {WAYPOINT_TOLERANCE_M})")
    return {"after_golden_answer": _deviation(forced), "own_answer": _deviation(free), "min_logit_r": round(min_r, 5),
            "worst_float_error": worst, "same_answers": same_answers}


def check_mlp_golden(bundle: Bundle, report: CheckReport, threads: int = 2) -> dict:
    from .bundle import load_golden

    recipe = bundle.manifest["quantization"]["recipe"]
    cases = load_golden(bundle.path / bundle.manifest["golden"])
    result = _golden_pass(bundle, MlpPhases(bundle, threads=threads), cases, exact=recipe == "float32")
    forced, free = result["after_golden_answer"], result["own_answer"]
    dev = (f"waypoints after PyTorch's answer mean {forced['mean']:.3f} m (max {forced['max']:.3f}), after the bundle's own "
           f"answer mean {free['mean']:.3f} m")
    if recipe == "float32":
        report.add(f"golden: {len(cases)} cases, max error {result['worst_float_error']:.1e} (<= {FLOAT_TOLERANCE:g}), "
                   f"answers identical, waypoints within {WAYPOINT_TOLERANCE_M:g} m ({dev})")
        return result
    bounds = MLP_QUANT_BOUNDS[recipe]
    report.add(f"golden: {len(cases)} cases, {recipe} against PyTorch float32: logit correlation >= {result['min_logit_r']:.4f}, "
               f"{result['same_answers']} of {len(cases)} answers identical, {dev} (bounds r >= {bounds['min_logit_r']}, "
               f"mean after PyTorch's answer <= {bounds['mean_m']} m; a different answer changes the sequence the "
               "queries attend to, so the bundle's own plans are reported, not bounded)")
    if result["min_logit_r"] < bounds["min_logit_r"]:
        raise CheckError(f"{recipe} text logits correlate {result['min_logit_r']:.4f} with float32, bound {bounds['min_logit_r']}")
    if forced["mean"] > bounds["mean_m"]:
        raise CheckError(f"{recipe} waypoints after PyTorch's answer deviate {forced['mean']:.2f} m on average from "
                         f"float32, bound {bounds['mean_m']} m")
    return result


def check_mlp_golden_into_manifest(bundle: Bundle, threads: int = 2) -> str:
    report = CheckReport()
    result = check_mlp_golden(bundle, report, threads)
    manifest = dict(bundle.manifest)
    recipe = manifest["quantization"]["recipe"]
    manifest["quantization"] = {**manifest["quantization"], "golden_deviation_m": {k: result[k] for k in ("after_golden_answer", "own_answer")},
                                "golden_same_answers": result["same_answers"],
                                "golden_min_logit_r": result["min_logit_r"],
                                "bounds": None if recipe == "float32" else MLP_QUANT_BOUNDS[recipe]}
    (Path(bundle.path) / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    return "\n  ".join(report.lines)


def check_mlp_source(bundle: Bundle, report: CheckReport) -> None:
    if torch_missing(report):
        return
    from .bundle import load_golden
    from .simlingo_bundle import golden_outputs
    from .simlingo_checkpoint import import_simlingo

    source = bundle.manifest["source"]
    if not (source.get("kind") == "simlingo" and Path(source["path"]).is_dir() and Path(source["base"]).is_dir()):
        report.add(f"source: {source.get('path')} not reachable here, PyTorch re-run skipped")
        return
    model = import_simlingo(source["path"], source["base"]).model
    cases = load_golden(bundle.path / bundle.manifest["golden"])
    check_fresh_golden(cases, golden_outputs(model, cases, SpecialIds.from_tokenizer(bundle.tokenizer()).im_end))
    report.add("source: PyTorch re-run of the SimLingo checkpoint reproduces the golden outputs")
