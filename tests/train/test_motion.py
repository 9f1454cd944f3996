"""Motion grounding: labels derived by hand, where the head reads, the labels on the understanding sequences'
speed tokens, the term splitting over data-parallel shards, and the recipe field."""

import copy

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from linkvla.sim.scene import redream, sample_scene
from linkvla.train.loop import LossModule, TrainConfig
from linkvla.train.motion import MOTIONS, LastLayerInput, MotionHead, motion_labels
from linkvla.train.objectives import LossConfig, hidden_states
from linkvla.train.sequences import SequenceOptions, collate, make_sequence

H, U, D, S = (MOTIONS.index(m) for m in ("holds", "speeds up", "slows down", "standing"))


def test_labels_by_hand_on_a_straight_road():
    # 4 m/s for 1 s (1 m per 0.25 s), then 2 m/s (0.5 m per step) for 1 s, then standing
    d = np.array([1, 2, 3, 4, 4.5, 5, 5.5, 6, 6, 6], float)
    labels = motion_labels(4.0, np.stack([d, np.zeros(10)], 1))
    np.testing.assert_array_equal(labels, [H, H, H, H, D, H, H, H, S, S])


def test_a_gentle_acceleration_speeds_up_from_the_first_waypoint():
    # 1 m/s^2 from 2 m/s: mean speeds 2.125, 2.375, ...: +0.125 on the first step, +0.25 after, both above HOLD_MPS
    t = 0.25 * np.arange(1, 11)
    d = 2 * t + 0.5 * t**2
    assert (motion_labels(2.0, np.stack([d, np.zeros(10)], 1)) == U).all()


def test_the_same_distances_on_a_curve_give_the_same_labels():
    """Chord lengths on the world's tightest curve (radius 40 m) are the arc to well under HOLD_MPS."""
    d = np.array([1, 2, 3, 4, 4.5, 5, 5.5, 6, 6, 6], float)
    r = 40.0
    curved = np.stack([r * np.sin(d / r), r * (1 - np.cos(d / r))], 1)
    np.testing.assert_array_equal(motion_labels(4.0, curved), motion_labels(4.0, np.stack([d, np.zeros(10)], 1)))


def test_the_dreamer_families_have_their_shapes():
    """A target speed reaches its plateau within 1.5 s: the last three intervals (1.75 .. 2.5 s) hold; "faster" never does."""
    for seed in range(20):
        s = sample_scene(seed, "target_speed")
        labels = motion_labels(s.speed, s.truth.speed)
        assert (labels[-3:] == H).all() and labels[0] == (U if s.target_speed > s.speed else D), seed
        assert (motion_labels(s.speed, redream(s, "faster", np.random.default_rng(seed)).truth.speed) == U).all()
        assert motion_labels(s.speed, redream(s, "stop", np.random.default_rng(seed)).truth.speed)[-1] == S


def test_labels_refuse_points_that_are_not_planar():
    with pytest.raises(ValueError, match=r"\(n, 2\) metres"):
        motion_labels(3.0, np.zeros(10))


def test_understanding_sequences_label_their_speed_tokens(vocab):
    for seed in range(6):
        scene = sample_scene(seed)
        seq = make_sequence(scene, vocab, np.random.default_rng(seed), SequenceOptions(p_understanding=1.0))
        speed_ids = vocab.layout.action_ids(vocab.codebook.encode(scene.truth.speed))
        np.testing.assert_array_equal(seq.ids[seq.motion_at], speed_ids)
        np.testing.assert_array_equal(seq.motion_target, motion_labels(scene.speed, scene.truth.speed))
        assert seq.motion_at.max() < seq.text_at.min()  # in the prompt, before the caption
        gen = make_sequence(scene, vocab, np.random.default_rng(seed), SequenceOptions(p_understanding=0.0))
        assert len(gen.motion_at) == len(gen.motion_target) == 0


def test_the_head_reads_the_stream_entering_the_last_layer(tiny_model, vocab):
    """Its gradient reaches the first layer and not the last; the kept stream is the first layer's output."""
    model = copy.deepcopy(tiny_model).train()  # hooked and given gradients: not the session's shared model
    seqs = [make_sequence(sample_scene(i), vocab, np.random.default_rng(i), SequenceOptions(p_understanding=1.0))
            for i in range(2)]
    batch = collate(seqs, vocab.special.endoftext)
    head = MotionHead(model.cfg.language.hidden)
    tap = LastLayerInput(model.decoder.layers)
    try:
        image = torch.zeros(2 * len(batch.image_positions), model.cfg.language.hidden)
        final = hidden_states(model, batch, image)
        stream = tap.take()
        assert stream.shape == final.shape and not torch.allclose(stream, final)
        model.zero_grad(set_to_none=True)
        head.loss(stream, batch.motion_at, batch.motion_target, len(batch.motion_target)).backward()
        first, last = model.decoder.layers[0], model.decoder.layers[-1]
        assert all(p.grad is None or not p.grad.any() for p in last.parameters())
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in first.parameters())
        with pytest.raises(RuntimeError, match="no forward"):
            tap.take()
    finally:
        tap.remove()


def test_the_loss_is_cross_entropy_over_a_fixed_count_and_splits_over_shards():
    torch.manual_seed(0)
    head = MotionHead(8)
    stream = torch.randn(2, 5, 8)
    at = torch.tensor([[0, 1], [0, 3], [1, 0], [1, 4]])
    y = torch.tensor([H, U, D, S])
    whole = head.loss(stream, at, y, 4)
    torch.testing.assert_close(whole, F.cross_entropy(head.linear(stream[at[:, 0], at[:, 1]]), y))
    torch.testing.assert_close(head.loss(stream, at[:2], y[:2], 4) + head.loss(stream, at[2:], y[2:], 4), whole)
    assert head.loss(stream, at[:0], y[:0], 4) == 0


def test_the_motion_weight_is_part_of_the_recipe():
    old = TrainConfig().to_dict()
    del old["loss"]["motion_weight"]
    assert TrainConfig.from_dict(old).loss.motion_weight == 0.0  # saved before the field: trained without it
    with pytest.raises(ValueError, match="motion_weight"):
        LossConfig(motion_weight=-1.0)


def test_the_loss_module_adds_the_weighted_term(tiny_model, vocab):
    model = copy.deepcopy(tiny_model)  # the loss module hooks its last layer for good
    seqs = [make_sequence(sample_scene(i), vocab, np.random.default_rng(i), SequenceOptions(p_understanding=1.0))
            for i in range(2)]
    batch = collate(seqs, vocab.special.endoftext)
    pixels = torch.zeros(2 * model.cfg.tiles_per_frame, 3, model.cfg.vision.image_size, model.cfg.vision.image_size)
    labels = torch.zeros(2, len(batch.image_positions), dtype=torch.int8)
    head = MotionHead(model.cfg.language.hidden)
    with torch.no_grad():
        off = LossModule(model, LossConfig(grounding_weight=0.0), None, None)(batch, pixels, labels, None)
        on = LossModule(model, LossConfig(grounding_weight=0.0, motion_weight=2.0), None, None, motion=head)(
            batch, pixels, labels, None)
    assert "motion" not in off and on["motion"] > 0
    torch.testing.assert_close(on["total"], off["total"] + 2.0 * on["motion"])
