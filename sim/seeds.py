"""Which seeds serve what. Training draws scenes from seeds below HELD_OUT_SEED; every held-out use has its
own block above it, so the evaluation set, the bundles' golden cases and the demo never share a scene.

    0 .. HELD_OUT_SEED - 1                                   training (linkvla-train asserts it stays below)
    0 .. n - 1 of those                                      the frames that calibrate a bundle's int8 vision
                                                             graph (training data: no held-out scene is seen)
    WORLD_TRAIN_SEED ..                                      world seeds (sim.world.sample_world) of the
                                                             routes that give training views of the world
                                                             (sim/world_views.py, linkvla-train --world-views)
    RECOVERY_TRAIN_SEED .. + n - 1                           training scenes seen from off the lane centre
                                                             (sim/recovery.py, linkvla-train --recovery)
    HAZARD_TRAIN_SEED .. HELD_OUT_SEED - 1                   scanned for training scenes without instruction
                                                             that need a reaction (linkvla-train --hazards)
    HELD_OUT_SEED + EVAL_BLOCK * mode index + i              linkvla-eval, i < REACTION_OFFSET per mode
    eval_seed("none", REACTION_OFFSET + j)                   linkvla-eval's scene reaction: the scenes among
                                                             these that hold a hazard constant speed fails
    HELD_OUT_SEED + GOLDEN_OFFSET + i                        golden cases of every exported bundle
    HELD_OUT_SEED + DEMO_OFFSET + i                          linkvla-demo
    route_seeds(S, n)                                        linkvla-drive --seed S --routes n: world seeds
                                                             ROUTE_SEED + S * ROUTE_BLOCK + i, apart from every
                                                             scene seed above
"""

from __future__ import annotations

import numpy as np

from .metrics import reaction_needed
from .recovery import P_CRAWL, sample_displaced
from .scene import MODES, Scene, sample_scene

HELD_OUT_SEED = 1_000_000
EVAL_BLOCK = 100_000  # seeds per mode of the evaluation set: 7 modes fill 0 .. 699,999 above HELD_OUT_SEED
WORLD_TRAIN_SEED = 300_000
RECOVERY_TRAIN_SEED = 400_000
HAZARD_TRAIN_SEED = 500_000
REACTION_OFFSET = 50_000  # the second half of the "none" block, scanned for scenes a hazard makes a test
GOLDEN_OFFSET = 900_000
DEMO_OFFSET = 950_000
ROUTE_SEED = 2_000_000  # the closed-loop routes' world seeds start here
ROUTE_BLOCK = 10_000  # routes per linkvla-drive --seed


def eval_seed(mode: str, i: int) -> int:
    if not 0 <= i < EVAL_BLOCK:
        raise ValueError(f"eval_seed: index {i} outside the mode's block of {EVAL_BLOCK} seeds")
    return HELD_OUT_SEED + EVAL_BLOCK * MODES.index(mode) + i


def held_out(per_mode: int, modes: tuple[str, ...] = MODES) -> list[Scene]:
    """per_mode evaluation scenes of each mode."""
    if not 0 < per_mode <= REACTION_OFFSET:
        raise ValueError(f"held_out: per_mode must be 1 .. {REACTION_OFFSET} (the reaction scenes start there), got {per_mode}")
    return [sample_scene(eval_seed(m, i), m) for m in modes for i in range(per_mode)]


REACTIONS = ("stop_line", "lead_car")


def _needing_reaction(seeds: range, per_hazard: int, where: str) -> list[Scene]:
    """per_hazard scenes without instruction for each of REACTIONS where driving on at constant speed fails
    the reaction criterion (sim.metrics), first come first taken along `seeds`; hazards in REACTIONS order."""
    found: dict[str, list[Scene]] = {h: [] for h in REACTIONS}
    for seed in seeds:
        if all(len(v) >= per_hazard for v in found.values()):
            break
        scene = sample_scene(seed, "none")
        for h in reaction_needed(scene):  # a scene holds a stop line or a lead car, never both
            if len(found[h]) < per_hazard:
                found[h].append(scene)
    if any(len(v) < per_hazard for v in found.values()):
        raise ValueError(f"{where}: seeds {seeds.start}..{seeds.stop - 1} hold fewer than {per_hazard} scenes per "
                         "hazard; ask for fewer")
    return [s for h in REACTIONS for s in found[h]]


def reaction_scenes(per_hazard: int) -> list[Scene]:
    """linkvla-eval's scene-reaction set: per_hazard held-out scenes of each of REACTIONS."""
    block = range(eval_seed("none", REACTION_OFFSET), eval_seed("none", EVAL_BLOCK - 1) + 1)
    return _needing_reaction(block, per_hazard, "reaction_scenes")


def hazard_training_scenes(per_hazard: int) -> list[Scene]:
    """Training scenes of the same kind, from training seeds above any ordinary pool."""
    return _needing_reaction(range(HAZARD_TRAIN_SEED, HELD_OUT_SEED), per_hazard, "hazard_training_scenes")


def recovery_training_scenes(n: int, crawl: float = P_CRAWL, free_speed: float | None = None) -> list[Scene]:
    """n training scenes, each displaced off its lane centre (and with probability `crawl` to a crawl) by draws
    of its own; free_speed as sample_scene takes it."""
    if not 0 <= n <= HAZARD_TRAIN_SEED - RECOVERY_TRAIN_SEED:
        raise ValueError(f"recovery_training_scenes: n must be 0 .. {HAZARD_TRAIN_SEED - RECOVERY_TRAIN_SEED} (the "
                         f"hazard scenes' seeds follow), got {n}")
    seeds = range(RECOVERY_TRAIN_SEED, RECOVERY_TRAIN_SEED + n)
    return [sample_displaced(sample_scene(s, free_speed=free_speed), np.random.default_rng([s, 0x5EC0]), crawl) for s in seeds]


def calibration_scenes(n: int) -> list[Scene]:
    """The first n training scenes, the instruction families in turn, so that objects and stop lines are among
    the frames whose activation ranges a quantized vision graph is calibrated on."""
    return [sample_scene(i, MODES[i % len(MODES)]) for i in range(n)]


def golden_scenes(modes: tuple[str, ...]) -> list[Scene]:
    """Scene i of a bundle's golden cases has modes[i] as its instruction family."""
    return [sample_scene(HELD_OUT_SEED + GOLDEN_OFFSET + i, m) for i, m in enumerate(modes)]


def demo_scenes(modes: tuple[str, ...]) -> list[Scene]:
    return [sample_scene(HELD_OUT_SEED + DEMO_OFFSET + i, m) for i, m in enumerate(modes)]


def route_seeds(seed: int, routes: int) -> list[int]:
    """The world seeds of `linkvla-drive --seed seed --routes routes`, in the order they are driven."""
    if not 0 <= routes <= ROUTE_BLOCK:
        raise ValueError(f"a route set holds 0 .. {ROUTE_BLOCK} routes, got {routes}")
    return [ROUTE_SEED + seed * ROUTE_BLOCK + i for i in range(routes)]
