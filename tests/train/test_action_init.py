"""The action rows' initialisation: geometric rows by hand, only the action rows change, the recipe field."""

import numpy as np
import pytest
import torch
from linkvla.core.codebook import ActionCodebook
from linkvla.core.shipped import TINY_TOKENIZER
from linkvla.export.config import preset
from linkvla.export.model import LinkVLA, init_weights
from linkvla.train.action_init import GEOMETRIC_ROW_NORM, geometric_rows, init_action_embeddings
from linkvla.train.loop import TrainConfig, Trainer


def test_geometric_rows_by_hand():
    cb = ActionCodebook()
    rows = geometric_rows(cb, 8, norm=2.0)  # n = 2 wavelengths: 1 m and 128 m
    s = 2.0 / np.sqrt(4.0)  # each of the 4 (sin, cos) pairs has norm 1; the row has norm 2
    origin = int(cb.encode(np.array([[0.0, 0.0]]))[0])
    np.testing.assert_allclose(rows[origin], [0, 0, s, s, 0, 0, s, s], atol=1e-12)  # sin 0, cos 0
    x, y = cb.decode(np.array([1234]))[0]
    want = [np.sin(2 * np.pi * x), np.sin(2 * np.pi * x / 128), np.cos(2 * np.pi * x), np.cos(2 * np.pi * x / 128),
            np.sin(2 * np.pi * y), np.sin(2 * np.pi * y / 128), np.cos(2 * np.pi * y), np.cos(2 * np.pi * y / 128)]
    np.testing.assert_allclose(rows[1234], s * np.array(want), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(rows, axis=1), 2.0)
    wide = geometric_rows(cb, 10, norm=2.0)  # 10 = 4 * 2 + 2: two columns left over
    np.testing.assert_array_equal(wide[:, 8:], 0.0)
    np.testing.assert_allclose(wide[:, :8], rows)


def test_near_cells_start_near():
    """Over the first 30 m ahead, a cell's row is nearer to the next cell's than to one 5 m further on.

    Further out a cell is itself several metres long and the 1 m wavelengths no longer order its neighbours.
    """
    cb = ActionCodebook()
    rows = geometric_rows(cb, 64)
    x = np.arange(2.0, 30.0, 0.5)
    ahead = [cb.encode(np.stack([x + d, np.zeros_like(x)], 1)) for d in (0.0, 0.5, 5.0)]
    here, next_cell, far = (rows[a] for a in ahead)
    assert np.all(np.linalg.norm(here - next_cell, axis=1) < np.linalg.norm(here - far, axis=1))


def test_only_the_action_rows_change():
    cfg = preset("tiny")
    before = init_weights(LinkVLA(cfg))
    after = init_action_embeddings(init_weights(LinkVLA(cfg)), "geometric")
    a0, k = after.layout.text_vocab, after.layout.n_action
    for (name, p), q in zip(before.named_parameters(), after.parameters(), strict=True):
        if name != "embed.weight":
            assert torch.equal(p, q), name
    w0, w1 = before.embed.weight.detach(), after.embed.weight.detach()
    assert torch.equal(w0[:a0], w1[:a0]) and torch.equal(w0[a0 + k :], w1[a0 + k :])  # text rows and the goal tokens'
    want = torch.from_numpy(geometric_rows(after.codebook, cfg.language.hidden, GEOMETRIC_ROW_NORM)).float()
    assert torch.equal(w1[a0 : a0 + k], want)
    assert torch.equal(init_action_embeddings(init_weights(LinkVLA(cfg)), "random").embed.weight, w0)


def test_errors_and_the_recipe_field():
    with pytest.raises(ValueError, match="kind must be one of"):
        init_action_embeddings(init_weights(LinkVLA(preset("tiny"))), "sinusoid")
    with pytest.raises(ValueError, match="at least 4"):
        geometric_rows(ActionCodebook(), 3)
    with pytest.raises(ValueError, match="action_init must be one of"):
        TrainConfig(action_init="sinusoid")
    geo = TrainConfig(action_init="geometric")
    old = {k: v for k, v in geo.to_dict().items() if k != "action_init"}  # a run saved before the field
    assert TrainConfig.from_dict(old).action_init == "random" and TrainConfig.from_dict(geo.to_dict()) == geo
    assert geo.recipe() != TrainConfig().recipe()  # it decides the weights


def test_a_geometric_run_starts_from_the_geometric_rows():
    cfg = TrainConfig(scenes=4, hazards=0, world_views=0, steps=1, batch=2, warmup=1, action_init="geometric")
    model = Trainer.create(cfg, TINY_TOKENIZER).model
    a0, k = model.layout.text_vocab, model.layout.n_action
    want = geometric_rows(model.codebook, model.embed.weight.shape[1])
    np.testing.assert_allclose(model.embed.weight.detach()[a0 : a0 + k].numpy(), want, atol=1e-7)
