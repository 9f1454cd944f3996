"""The training set: scenes of the synthetic world, rendered and preprocessed once, kept in memory.

Rendering costs 7-20 ms a frame and a training step reads dozens, so frames are made once, with the
runtime's own preprocessing (so training sees exactly the tiles the exported model will), stored as
float16, and re-read every epoch; the token sequences are drawn afresh each time (instruction paraphrase,
commentary or not, understanding or generation, coarse jitter).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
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


@dataclass(frozen=True)
class Pending:
    """Extra scenes still being drawn elsewhere (a Future of the list) and how many there will be, so that
    build_pool renders the seeds' scenes meanwhile and these after them."""

    count: int
    future: Future

    def result(self) -> list[Scene]:
        scenes = list(self.future.result())
        if len(scenes) != self.count:
            raise ValueError(f"build_pool: {self.count} extra scenes were promised, {len(scenes)} came")
        return scenes


def build_pool(cfg: LinkVLAConfig, seeds: range, progress: Callable[[int], None] | None = None,
               extra: Sequence[Scene] | Pending = (), workers: int = 1) -> ScenePool:
    """The scenes of `seeds` (each its drawn family), then the `extra` scenes, rendered and preprocessed,
    with their image tokens' grounding labels; `workers` threads give the same pool as one. Pending extra
    scenes are waited for once the seeds' are rendered."""
    if seeds.stop > HELD_OUT_SEED:
        raise ValueError(f"training seeds must stay below {HELD_OUT_SEED} (the held-out evaluation seeds), got {seeds}")
    if workers < 1:
        raise ValueError(f"build_pool: workers must be >= 1, got {workers}")
    if not isinstance(extra, Pending):
        _training_only(extra)
    n = len(seeds) + (extra.count if isinstance(extra, Pending) else len(extra))
    spec = image_spec(cfg)
    tiles = np.empty((n, spec.tiles, 3, spec.tile_size, spec.tile_size), np.float16)
    labels = np.empty((n, cfg.tiles_per_frame * cfg.tokens_per_tile), np.int8)
    # Threads, not processes: OpenCV's drawing and numpy leave the GIL for most of a frame, and a scene's frame
    # depends on its seed alone, so the pool is the same whatever the threads' order
    with ThreadPoolExecutor(workers) as executor:
        frame = partial(_frame, spec=spec, patch=cfg.vision.patch_size)

        def draw(part: list[Scene], start: int) -> None:
            for i, (px, lb) in enumerate(executor.map(frame, part), start):
                tiles[i], labels[i] = px, lb
                if progress:
                    progress(1)

        scenes = [sample_scene(seed) for seed in seeds]
        draw(scenes, 0)
        later = _training_only(extra.result()) if isinstance(extra, Pending) else list(extra)
        draw(later, len(scenes))
    return ScenePool(scenes=[*scenes, *later], tiles=tiles, labels=labels)


def _training_only(scenes: Sequence[Scene]) -> list[Scene]:
    held_out = [s.seed for s in scenes if s.seed >= HELD_OUT_SEED]
    if held_out:
        raise ValueError(f"training seeds must stay below {HELD_OUT_SEED} (the held-out evaluation seeds), got extra "
                         f"scenes of seeds {held_out}")
    return list(scenes)
