"""Instruction following and scene reaction on held-out synthetic scenes, through any planning engine.

Scenes come from the held-out evaluation block of linkvla.sim.seeds (training stays below it). For each Action
Dreaming mode the instruction is a paraphrase drawn per scene; success follows sim.metrics; ADE / FDE (metres)
compare the path and the speed waypoints with the ground truth, over the dream modes and over "none" (the expert).
Scene reaction is its own column, outside the mean: scenes without instruction whose stop line or slow lead car
constant speed would fail (seeds.reaction_scenes), scored by sim.metrics.reaction. explain_accuracy captions each
held-out dreamer trajectory through the understanding path and counts how often the caption names the
instruction's family (and, for lane changes, the side), and what each family's missed captions name instead.

The engine is a linkvla.runtime.Engine or anything with its plan() and explain(): the world does not import the
runtime, which sits beside it (`linkvla-eval`, apps/eval.py, wires the two).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .language import family_of, instruction, lane_side
from .metrics import ade, fde, reaction, reaction_needed, success
from .scene import DREAM_MODES, Scene, Trajectory
from .seeds import REACTIONS


@dataclass
class Cell:
    """Results of one (bundle, plan) over the held-out set."""

    wins: dict[str, list[bool]] = field(default_factory=dict)
    errors: dict[str, list[tuple[float, float, float, float]]] = field(default_factory=dict)  # path ADE, FDE, speed ADE, FDE
    reacts: dict[str, list[bool]] = field(default_factory=dict)  # scene reaction, per hazard
    ms: list[float] = field(default_factory=list)
    invalid: int = 0

    def summary(self) -> dict:
        rates = {m: 100.0 * float(np.mean(v)) for m, v in self.wins.items()}
        err = {m: np.mean(v, axis=0).round(3).tolist() for m, v in self.errors.items()}
        dream = np.concatenate([np.asarray(self.errors[m]) for m in self.errors if m != "none"])
        return {"success": rates, "mean_success": float(np.mean(list(rates.values()))),
                "reaction": {h: 100.0 * float(np.mean(v)) for h, v in self.reacts.items()},
                "ade_fde": err, "dream_ade_fde": dream.mean(axis=0).round(3).tolist(),
                "median_ms": float(np.median(self.ms)), "invalid": self.invalid}


def _errors(pred: Trajectory, truth: Trajectory) -> tuple[float, float, float, float]:
    return ade(pred.path, truth.path), fde(pred.path, truth.path), ade(pred.speed, truth.speed), fde(pred.speed, truth.speed)


def evaluate(engine, scenes: list[Scene], frames: list[np.ndarray], plan: str,
             hazards: tuple[list[Scene], list[np.ndarray]] = ([], [])) -> Cell:
    """Instruction following on `scenes`; scene reaction on `hazards` (scenes, frames), which are not counted
    in the families' errors."""
    cell = Cell()
    for scene, frame in zip(*hazards, strict=True):
        p = engine.plan(frame, speed=scene.speed, target=scene.targets, plan=plan)
        verdicts = reaction(scene, Trajectory(path=p.path, speed=p.speed))
        for h in reaction_needed(scene):
            cell.reacts.setdefault(h, []).append(verdicts[h])
    for scene, frame in zip(scenes, frames, strict=True):
        said = instruction(scene, np.random.default_rng(scene.seed))
        p = engine.plan(frame, speed=scene.speed, target=scene.targets, instruction=said, plan=plan)
        pred = Trajectory(path=p.path, speed=p.speed)
        cell.ms.append(p.timings_ms["total"])
        cell.invalid += not p.valid
        cell.errors.setdefault(scene.mode, []).append(_errors(pred, scene.truth))
        if scene.mode != "none":
            cell.wins.setdefault(scene.mode, []).append(success(scene, pred))
    return cell


def _read_as(text: str, scene: Scene) -> str:
    """What a miss's caption names: another family, "lane_change, wrong side", or "no family"."""
    family = family_of(text)
    if family == scene.mode == "lane_change":
        return "lane_change, wrong side"
    return family or "no family"


def explain_accuracy(engine, scenes: list[Scene], frames: list[np.ndarray]) -> dict:
    """Share of held-out dreamer trajectories whose caption names the right family (lane changes: and side),
    and, per family, what its missed captions name instead ("missed", most often first)."""
    hits: dict[str, list[bool]] = {}
    examples: dict[str, str] = {}
    missed: dict[str, dict[str, int]] = {}
    for scene, frame in zip(scenes, frames, strict=True):
        if scene.mode == "none":
            continue
        text = engine.explain(frame, speed=scene.speed, target=scene.targets, path=scene.truth.path,
                              speed_waypoints=scene.truth.speed).text
        ok = family_of(text) == scene.mode and (scene.mode != "lane_change" or lane_side(text) == scene.direction)
        hits.setdefault(scene.mode, []).append(ok)
        examples.setdefault(scene.mode, text)
        if not ok:
            called, what = missed.setdefault(scene.mode, {}), _read_as(text, scene)
            called[what] = called.get(what, 0) + 1
    rates = {m: 100.0 * float(np.mean(v)) for m, v in hits.items()}
    missed = {m: dict(sorted(c.items(), key=lambda kv: (-kv[1], kv[0]))) for m, c in missed.items()}
    return {"accuracy": rates, "mean_accuracy": float(np.mean(list(rates.values()))), "examples": examples,
            "missed": missed}


def table(results: dict) -> str:
    """Markdown: one row per (bundle, plan), success per mode, the mean, scene reaction per hazard (when
    measured), dream-mode ADE / FDE."""
    hazards = [h for h in REACTIONS if any(h in r.get("reaction", {}) for p in results.values() for r in p.values())]
    head = ("| bundle | plan | " + " | ".join(DREAM_MODES) + " | mean | "
            + "".join(f"{h.replace('_', ' ')} | " for h in hazards) + "path ADE / FDE (m) | speed ADE / FDE (m) |")
    rows = [head, "|" + "---|" * (len(DREAM_MODES) + 5 + len(hazards))]
    for name, plans in results.items():
        for plan, r in plans.items():
            if plan == "explain":
                continue
            s, e = r["success"], r["dream_ade_fde"]
            react = "".join(f"{r['reaction'][h]:.0f} | " if h in r["reaction"] else "- | " for h in hazards)
            rows.append(f"| {name} | {plan} | " + " | ".join(f"{s[m]:.0f}" for m in DREAM_MODES)
                        + f" | **{r['mean_success']:.1f}** | {react}{e[0]:.2f} / {e[1]:.2f} | {e[2]:.2f} / {e[3]:.2f} |")
    return "\n".join(rows)
