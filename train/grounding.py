"""Image grounding: a training-only head that tells, for every image token, what of the scene it shows.

Notation
    B   batch      N   tiles per frame      S   tile side (pixels)      p   patch side
    M   image tokens per frame (N * tokens per tile)      A   model width      C   classes (sim.render.LABELS)

Why. Trained from scratch on the plans and words alone, the tiny model never learnt which side of the road
an object stands on (docs/model-card.md: "drive towards the cone" at chance), although the vision tower can
learn it and the decoder reads global image cues at once. The side of an object is a *local* feature: one
of M tokens must carry it and the decoder must find that token. Here each image token, as the decoder
receives it (after the projector), is asked by a linear head which element it shows: background, an object
left or right of the ego lane, the lead car, the stop line (sim.render.label_map). That gives the vision
tower a dense signal where the plan's loss gives a weak one; the head is dropped afterwards, the exported
model is the paper's.

    grounding = sum over the batch's B * M tokens of w_c * CE(head(token), class) / (B * M)
                w_c = 1 for background, `weight` for the rest (they cover a few tokens of M)

The sum over a fixed count (B * M) splits over data-parallel shards as the other terms do.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from linkvla.export.vision import pixel_shuffle
from linkvla.runtime.preprocess import ImageSpec, crop_and_grid
from linkvla.sim.render import LABELS, label_map
from linkvla.sim.scene import Scene


def token_labels(scene: Scene, spec: ImageSpec, patch: int) -> np.ndarray:
    """(M,) int8 class of each image token, in the model's token order: of the classes other than
    background among the token's pixels, the one with the most; background when it has none."""
    labels = label_map(scene)
    keep, cols, rows = crop_and_grid(*labels.shape, spec)  # the crop and tiling of runtime.preprocess
    s = spec.tile_size
    big = cv2.resize(labels[:keep], (cols * s, rows * s), interpolation=cv2.INTER_NEAREST)
    g = s // patch
    tiles = big.reshape(rows, g, patch, cols, g, patch).transpose(0, 3, 1, 4, 2, 5)  # (rows, cols, g, g, p, p)
    onehot = np.eye(len(LABELS), dtype=np.float32)[tiles.reshape(rows * cols, g, g, patch * patch)]  # (N, g, g, p*p, C)
    counts = torch.from_numpy(onehot.sum(3))  # (N, g, g, C) pixels of each class per patch
    # the token order of the vision tower: pixel shuffle groups 2 x 2 patches, as export.vision does
    shuffled = pixel_shuffle(counts)  # (N, g/2, g/2, 4C)
    per_token = shuffled.reshape(-1, 4, len(LABELS)).sum(1)  # (M, C)
    fg = per_token[:, 1:]
    return torch.where(fg.sum(1) > 0, fg.argmax(1) + 1, 0).to(torch.int8).numpy()


class GroundingHead(torch.nn.Module):
    """Linear(A, C) over each image token; `loss` is the module docstring's term."""

    def __init__(self, width: int, weight: float):
        super().__init__()
        self.linear = torch.nn.Linear(width, len(LABELS))
        self.register_buffer("class_weight", torch.tensor([1.0] + [weight] * (len(LABELS) - 1)), persistent=False)

    def loss(self, image_embeds: torch.Tensor, labels: torch.Tensor, tokens: int) -> torch.Tensor:
        """image_embeds (B*M, A), labels (B, M) -> the summed weighted cross-entropy over `tokens`."""
        ce = F.cross_entropy(self.linear(image_embeds), labels.reshape(-1).long(), weight=self.class_weight, reduction="sum")
        return ce / tokens
