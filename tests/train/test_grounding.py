"""Image grounding labels: each image token's class, in the vision tower's token order; the loss splits over
data-parallel shards."""

import dataclasses

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from linkvla.export.config import preset
from linkvla.runtime.preprocess import preprocess
from linkvla.sim.render import LABELS, render
from linkvla.sim.scene import sample_scene
from linkvla.train.data import image_spec
from linkvla.train.grounding import GroundingHead, token_labels

CFG = preset("tiny")
SPEC = image_spec(CFG)
PATCH = CFG.vision.patch_size


def token_of(tile: int, y: int, x: int) -> int:
    """By hand: pixel shuffle (export.vision) merges each 2 x 2 block of patches into one token, row by row."""
    half = SPEC.tile_size // PATCH // 2
    return tile * half * half + (y // PATCH // 2) * half + (x // PATCH // 2)


def test_an_objects_token_is_where_the_tiles_change():
    """The token whose tile pixels change most when the object is drawn is labelled with the object's side,
    and every labelled token holds some of the change."""
    checked = 0
    for seed in range(30):
        s = sample_scene(seed, "objects")
        if s.lead is not None or s.stop_line is not None:
            continue
        labels = token_labels(s, SPEC, PATCH)
        assert labels.shape == (CFG.tiles_per_frame * CFG.tokens_per_tile,) and labels.dtype == np.int8
        bare = dataclasses.replace(s, objects=(), target_object=None)
        diff = np.abs(preprocess(render(s), SPEC) - preprocess(render(bare), SPEC)).sum(1)  # (N, S, S)
        mass = np.zeros(labels.shape)
        for tile, y, x in zip(*np.nonzero(diff > 0.05), strict=True):
            mass[token_of(tile, y, x)] += diff[tile, y, x]
        side = LABELS.index("object left" if s.objects[0].offset < 0 else "object right")
        assert labels[mass.argmax()] == side, seed
        assert set(np.unique(labels)) <= {0, side} and (mass[labels == side] > 0).all(), seed
        checked += 1
    assert checked >= 10


def test_a_road_without_anything_is_background():
    s = next(sample_scene(i, "none") for i in range(300) if not sample_scene(i, "none").objects
             and sample_scene(i, "none").lead is None and sample_scene(i, "none").stop_line is None)
    assert not token_labels(s, SPEC, PATCH).any()


def test_the_loss_is_weighted_cross_entropy_over_a_fixed_count_and_splits_over_shards():
    torch.manual_seed(0)
    head = GroundingHead(8, weight=4.0)
    x, y = torch.randn(2 * 6, 8), torch.randint(0, len(LABELS), (2, 6))
    whole = head.loss(x, y, tokens=12)
    ce = F.cross_entropy(head.linear(x), y.reshape(-1), reduction="none")
    w = torch.where(y.reshape(-1) == 0, 1.0, 4.0)
    torch.testing.assert_close(whole, (w * ce).sum() / 12)
    torch.testing.assert_close(head.loss(x[:6], y[:1], 12) + head.loss(x[6:], y[1:], 12), whole)
    with pytest.raises(IndexError):
        head.loss(x, torch.full((2, 6), len(LABELS)), 12)
