"""The training losses against hand computations on tiny tensors."""

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from linkvla.core.codebook import ActionCodebook
from linkvla.train.objectives import (
    LossConfig,
    SoftLabel,
    action_logits,
    losses,
    soft_label_ce,
    soft_label_ce_reference,
)
from linkvla.train.sequences import Batch

# a 3 x 3 grid: x bins 0..2 (x_range up to the centre of bin 2), y bins -1..1
GRID = ActionCodebook(k=5.0, x_range=(0.0, float(np.expm1(0.2) / 5)), y_range=(-float(np.expm1(0.1) / 5), float(np.expm1(0.1) / 5)))


def test_grid_is_three_by_three():
    assert GRID.shape == (3, 3)


def test_soft_label_weights_by_hand():
    """sigma 1, radius 1: the cell itself weighs 1, each edge neighbour e^-1/2, diagonals are outside R."""
    soft = SoftLabel(GRID, sigma=1.0, radius=1.0)
    e = math.exp(-0.5)
    for index, n_neigh in ((4, 4), (0, 2), (1, 3)):  # centre, corner, edge cell
        nbr, q = soft(torch.tensor([index]))
        dense = torch.zeros(9).index_add_(0, nbr[0], q[0])
        want = torch.zeros(9)
        want[index] = 1.0
        r, c = divmod(index, 3)
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            if 0 <= r + dr < 3 and 0 <= c + dc < 3:
                want[(r + dr) * 3 + c + dc] = e
        assert int((want > 0).sum()) == n_neigh + 1
        torch.testing.assert_close(dense, want / want.sum())


def test_soft_label_equals_the_codebook_reference_on_the_paper_grid():
    cb = ActionCodebook()
    soft = SoftLabel(cb)  # sigma 1.2, R 10
    for index in (0, 57, 2828, len(cb) - 1):
        nbr, q = soft(torch.tensor([index]))
        dense = torch.zeros(len(cb), dtype=torch.float64).index_add_(0, nbr[0], q[0].double())
        np.testing.assert_allclose(dense.numpy(), cb.soft_label(index), atol=1e-7)


def test_soft_label_ce_by_hand():
    logits = torch.tensor([[0.0, 1.0, 2.0, 0.5, 0.0, -1.0, 0.0, 0.0, 3.0]])
    logp = logits.log_softmax(-1)[0]
    e = math.exp(-0.5)
    q = {0: 1 / (1 + 2 * e), 1: e / (1 + 2 * e), 3: e / (1 + 2 * e)}  # corner cell 0 with sigma 1, R 1
    want = -sum(w * logp[i] for i, w in q.items())
    got = soft_label_ce(logits, torch.tensor([0]), SoftLabel(GRID, sigma=1.0, radius=1.0))
    assert float(got) == pytest.approx(float(want), rel=1e-6)
    assert float(soft_label_ce(logits, torch.tensor([8]), None)) == pytest.approx(float(-logp[8]), rel=1e-6)  # one-hot


def test_soft_label_ce_is_lowest_at_the_target_distribution():
    soft = SoftLabel(GRID, sigma=1.0, radius=1.0)
    nbr, q = soft(torch.tensor([4]))
    best = torch.full((1, 9), -30.0)
    best[0, nbr[0]] = q[0].log()
    entropy = float(-(q * q.log()).sum())
    assert float(soft_label_ce(best, torch.tensor([4]), soft)) == pytest.approx(entropy, abs=1e-4)
    assert float(soft_label_ce(torch.zeros(1, 9), torch.tensor([4]), soft)) > entropy


@pytest.mark.parametrize("reduction", ["mean", "sum"])
@pytest.mark.parametrize("soft_labels", [True, False])
def test_soft_label_ce_gradient_matches_autograd(soft_labels, reduction):
    """soft_label_ce writes its backward out (softmax minus the scattered q); against autograd's through
    log_softmax and gather (soft_label_ce_reference), in float64."""
    cb = ActionCodebook()
    soft = SoftLabel(cb) if soft_labels else None
    gen = torch.Generator().manual_seed(0)
    logits = (3 * torch.randn(40, len(cb), generator=gen, dtype=torch.float64))
    target = torch.cat([torch.tensor([0, len(cb) - 1]), torch.randint(len(cb), (38,), generator=gen)])  # grid corners too
    ours, ref = logits.clone().requires_grad_(), logits.clone().requires_grad_()
    got, want = soft_label_ce(ours, target, soft, reduction), soft_label_ce_reference(ref, target, soft, reduction)
    (1.7 * got).backward()
    (1.7 * want).backward()
    # q is float32, so a row's q sums to 1 within about 1e-7, which is all the two forms may differ by
    torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(ours.grad, ref.grad, atol=2e-7, rtol=1e-6)


def test_soft_label_ce_backward_runs_once():
    logits = torch.randn(2, 9, requires_grad=True)
    loss = soft_label_ce(logits, torch.tensor([0, 4]), SoftLabel(GRID))
    loss.backward(retain_graph=True)
    with pytest.raises(RuntimeError, match="runs once"):
        loss.backward()
    with pytest.raises(ValueError, match="reduction must be"):
        soft_label_ce(logits, torch.tensor([0, 4]), None, reduction="none")


@torch.no_grad()
def test_action_logits_are_the_models(tiny_model):
    hidden = torch.randn(5, tiny_model.cfg.language.hidden)
    torch.testing.assert_close(action_logits(tiny_model, hidden), tiny_model.action_logits(hidden))


class _Head(torch.nn.Module):
    """What losses() reads of a model, over a 3-wide hidden state: the action head's K = 3 rows are the
    identity (plus the two goal rows, which the action term leaves out); text logits = 2 * hidden."""

    layout = type("Layout", (), {"n_action": 3})()

    def __init__(self):
        super().__init__()
        self.head_action = torch.nn.Linear(3, 5, bias=False)
        with torch.no_grad():
            self.head_action.weight.copy_(torch.cat([torch.eye(3), torch.ones(2, 3)]))

    def text_logits(self, h):
        return 2 * h


def test_total_is_generation_plus_lambda_understanding():
    hidden = torch.arange(24, dtype=torch.float32).reshape(2, 4, 3) / 10
    batch = Batch(
        ids=torch.zeros(2, 4, dtype=torch.long), positions=torch.zeros(2, 4, dtype=torch.long),
        segments=torch.zeros(2, 4, dtype=torch.long), image_positions=torch.zeros(0, dtype=torch.long),
        action_at=torch.tensor([[0, 1], [0, 2]]), action_target=torch.tensor([2, 0]),
        text_at=torch.tensor([[0, 3], [1, 0], [1, 1]]), text_target=torch.tensor([1, 2, 0]),
        text_understanding=torch.tensor([False, True, True]),
        motion_at=torch.zeros(0, 2, dtype=torch.long), motion_target=torch.zeros(0, dtype=torch.long),
    )
    for lam in (0.0, 0.5, 2.0):
        out = losses(_Head(), hidden, batch, LossConfig(soft_labels=False, understanding_weight=lam), None)
        action = F.cross_entropy(hidden[0, 1:3], torch.tensor([2, 0]))
        commentary = F.cross_entropy(2 * hidden[0, 3:4], torch.tensor([1]))
        understanding = F.cross_entropy(2 * hidden[1, 0:2], torch.tensor([2, 0]))
        torch.testing.assert_close(out["action"], action)
        torch.testing.assert_close(out["commentary"], commentary)
        torch.testing.assert_close(out["understanding"], understanding)
        torch.testing.assert_close(out["total"], action + commentary + lam * understanding)


def test_loss_config_rejects_nonsense():
    with pytest.raises(ValueError, match="sigma must be > 0"):
        LossConfig(sigma=0.0)
    with pytest.raises(ValueError, match="grounding_class_weight > 0"):
        LossConfig(grounding_class_weight=0.0)
    for name in ("grounding_weight", "motion_weight"):
        with pytest.raises(ValueError, match="grounding_weight and motion_weight >= 0"):
            LossConfig(**{name: -1.0})
