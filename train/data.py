"""The training set: scenes of the synthetic world, rendered and preprocessed once, kept in memory.

Rendering costs 7-20 ms a frame and a training step reads dozens, so frames are made once, with the
runtime's own preprocessing (so training sees exactly the tiles the exported model will), stored as
float16, and re-read every epoch; the token sequences are drawn afresh each time (instruction paraphrase,
commentary or not, understanding or generation, coarse jitter).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import numpy as np
from linkvla.export.bundle import image_section
from linkvla.export.config import LinkVLAConfig
from linkvla.runtime.preprocess import ImageSpec, preprocess
from linkvla.sim.render import render
from linkvla.sim.scene import Scene, sample_scene
from linkvla.sim.seeds import HELD_OUT_SEED

from .grounding import token_labels


def image_spec(cfg: LinkVLAConfig) -> ImageSpec:
    """The ImageSpec an exported bundle of this config carries, read as the runtime reads it."""
    return ImageSpec.from_bundle(image_section(cfg))


@dataclass(frozen=True)
class ScenePool:
    scenes: list[Scene]
    tiles: np.ndarray  # (N, tiles, 3, S, S) float16
    labels: np.ndarray  # (N, M) int8: what each image token shows (train.grounding.token_labels)


def _frame(scene: Scene, spec: ImageSpec, patch: int) -> tuple[np.ndarray, np.ndarray]:
    """A scene's tiles (tiles, 3, S, S) float32 and its image tokens' grounding labels (M,)."""
    px = preprocess(render(scene), spec)
    if px.shape[0] != spec.tiles:
        raise ValueError(f"scene {scene.seed}: {px.shape[0]} tiles, the config expects {spec.tiles}")
    return px, token_labels(scene, spec, patch)


def build_pool(cfg: LinkVLAConfig, seeds: range, progress: Callable[[int], None] | None = None,
               extra: Sequence[Scene] = (), workers: int = 1) -> ScenePool:
    """The scenes of `seeds` (each its drawn family), then the `extra` scenes, rendered and preprocessed,
    with their image tokens' grounding labels; `workers` threads give the same pool as one."""
    if seeds.stop > HELD_OUT_SEED or any(s.seed >= HELD_OUT_SEED for s in extra):
        raise ValueError(f"training seeds must stay below {HELD_OUT_SEED} (the held-out evaluation seeds), got {seeds}")
    if workers < 1:
        raise ValueError(f"build_pool: workers must be >= 1, got {workers}")
    scenes = [*(sample_scene(seed) for seed in seeds), *extra]
    spec = image_spec(cfg)
    tiles = np.empty((len(scenes), spec.tiles, 3, spec.tile_size, spec.tile_size), np.float16)
    labels = np.empty((len(scenes), cfg.tiles_per_frame * cfg.tokens_per_tile), np.int8)
    # Threads, not processes: OpenCV's drawing and numpy leave the GIL for most of a frame, and a scene's frame
    # depends on its seed alone, so the pool is the same whatever the threads' order
    with ThreadPoolExecutor(workers) as executor:
        for i, (px, lb) in enumerate(executor.map(partial(_frame, spec=spec, patch=cfg.vision.patch_size), scenes)):
            tiles[i], labels[i] = px, lb
            if progress:
                progress(1)
    return ScenePool(scenes=scenes, tiles=tiles, labels=labels)
