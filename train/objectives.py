"""The paper's training objectives (sections 3 and 4.2; docs/facts.md, "The model"), on top of the reference model.

Notation
    B   batch      T   sequence length      A   model width      K   action tokens      V   unified vocabulary
    Na  positions that predict an action token       Nt  positions that predict a text (or goal) token
    J   grid neighbours within the soft-label radius (317 cells for R = 10)

    action     spatial soft-label cross-entropy over the action slice of the head:
               -sum_a q(a) log p(a), q a 2-D Gaussian (sigma 1.2 cells) over grid cells within R = 10 of
               the true cell, renormalised over the cells that exist (the grid border cuts it); one-hot q
               (plain cross-entropy) for the ablation
    language   cross-entropy over the whole vocabulary V (commentary, captions)
    total      L_gen + lambda * L_und (+ mu * grounding, train.grounding, + nu * motion, train.motion: not
               the paper's, training aids of the tiny default): L_gen = action + commentary terms of the
               [V, L, A] sequences, L_und = the caption term of the [V, A, L] sequences
The soft label is computed sparsely (only the J neighbours carry weight), which is exactly the dense
q of ActionCodebook.soft_label without a (Na, K) target matrix.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from linkvla.core.codebook import SOFT_LABEL_RADIUS, SOFT_LABEL_SIGMA, ActionCodebook
from linkvla.export.model import LinkVLA

from .flags import flag
from .sequences import Batch, sequence_mask


@dataclass(frozen=True)
class LossConfig:
    # False: the paper's ablation
    soft_labels: bool = field(default=True, metadata=flag("one-hot action targets instead of spatial soft labels",
                                                          name="--one-hot", negate=True))
    sigma: float = SOFT_LABEL_SIGMA
    radius: float = SOFT_LABEL_RADIUS
    understanding_weight: float = field(default=0.5, metadata=flag(  # lambda
        "weight of the action-understanding loss (default {default})", name="--lambda"))
    # mu: the image-grounding term (train.grounding); 0 as the default did before 2026-12-16
    grounding_weight: float = field(default=1.0, metadata=flag(
        "weight of the image-grounding term, 0 to train without it (default {default}; docs/training.md)",
        name="--grounding"))
    grounding_class_weight: float = 8.0  # w_c of the classes other than background
    # nu: the motion-grounding term (train.motion); 0, the recipe: its one full run left the captions where they
    # were and cost the plans (docs/model-card.md)
    motion_weight: float = field(default=0.0, metadata=flag(
        "weight of the motion-grounding term on the understanding sequences' speed tokens, 0 to train without it "
        "(default {default}; docs/training.md)", name="--motion"))

    def __post_init__(self) -> None:
        if self.sigma <= 0 or self.radius < 0 or min(self.understanding_weight, self.grounding_weight,
                                                     self.motion_weight) < 0 or self.grounding_class_weight <= 0:
            raise ValueError(f"LossConfig: sigma must be > 0, grounding_class_weight > 0, radius, understanding_weight, "
                             f"grounding_weight and motion_weight >= 0, got {self}")


class SoftLabel:
    """Neighbour offsets and weights of the soft label on one codebook grid."""

    def __init__(self, codebook: ActionCodebook, sigma: float = SOFT_LABEL_SIGMA, radius: float = SOFT_LABEL_RADIUS):
        r = int(np.floor(radius))
        d = np.arange(-r, r + 1)
        dx, dy = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
        keep = dx**2 + dy**2 <= radius**2
        self.dx, self.dy = torch.from_numpy(dx[keep]), torch.from_numpy(dy[keep])  # (J,)
        self.weight = torch.exp(-(self.dx**2 + self.dy**2).double() / (2.0 * sigma**2)).float()  # (J,)
        self.nx, self.ny = codebook.shape

    def __call__(self, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """target (Na,) indices -> neighbour indices (Na, J) and their probabilities q (Na, J) summing to 1."""
        bx, by = target[:, None] // self.ny + self.dx, target[:, None] % self.ny + self.dy  # (Na, J)
        inside = (bx >= 0) & (bx < self.nx) & (by >= 0) & (by < self.ny)
        q = self.weight * inside
        q = q / q.sum(-1, keepdim=True)
        return (bx.clamp(0, self.nx - 1) * self.ny + by.clamp(0, self.ny - 1)), q


class _NeighbourCE(torch.autograd.Function):
    """Summed cross-entropy against targets that weigh only J columns a row, -sum_j q_j log softmax(z)[n_j],
    whose gradient is softmax(z) - q (each row of q sums to 1).

    Written out because the step spends a large share of its time on the (Na, K) logits (docs/training.md, the
    loop): autograd's log_softmax, gather and their backward make four full passes and two zero-filled
    (Na, K) tensors; this keeps one, the probabilities, and turns them into the gradient in place,
    softmax(z) - q scattered, times the upstream gradient."""

    @staticmethod
    def forward(ctx, logits: torch.Tensor, neighbours: torch.Tensor, q: torch.Tensor, scale: float) -> torch.Tensor:
        logp = logits.log_softmax(-1)  # (Na, K)
        per = -(q * logp.gather(1, neighbours)).sum(-1)  # (Na,)
        ctx.save_for_backward(logp.exp_(), neighbours, q)  # softmax (Na, K), in logp's memory
        ctx.scale, ctx.spent = scale, False
        return per.sum() * scale

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        if ctx.spent:  # the probabilities became the first gradient
            raise RuntimeError("soft_label_ce: its backward runs once per forward (no retain_graph)")
        ctx.spent = True
        p, neighbours, q = ctx.saved_tensors
        c = grad * ctx.scale
        return p.mul_(c).scatter_add_(1, neighbours, q * -c), None, None, None


def soft_label_ce_reference(logits: torch.Tensor, target: torch.Tensor, soft: SoftLabel | None,
                            reduction: str = "mean") -> torch.Tensor:
    """soft_label_ce as autograd's log_softmax and gather compute it: the bits of runs with kernels "reference"."""
    if soft is None:
        return F.cross_entropy(logits, target, reduction=reduction)
    neighbours, q = soft(target)
    per = -(q * logits.log_softmax(-1).gather(1, neighbours)).sum(-1)  # (Na,)
    return per.mean() if reduction == "mean" else per.sum()


def soft_label_ce(logits: torch.Tensor, target: torch.Tensor, soft: SoftLabel | None, reduction: str = "mean") -> torch.Tensor:
    """logits (Na, K), target (Na,) -> mean (or summed) soft-label cross-entropy (one-hot when soft is None)."""
    if reduction not in ("mean", "sum"):
        raise ValueError(f"soft_label_ce: reduction must be 'mean' or 'sum', got {reduction!r}")
    if soft is None:
        neighbours, q = target[:, None], logits.new_ones(len(target), 1)  # (Na, 1)
    else:
        neighbours, q = soft(target)  # (Na, J)
    return _NeighbourCE.apply(logits, neighbours, q.to(logits.dtype), 1.0 / len(target) if reduction == "mean" else 1.0)


def hidden_states(model: LinkVLA, batch: Batch, image_embeds: torch.Tensor) -> torch.Tensor:
    """The decoder over a training batch: ids + image embeddings (B*M, A), model.vision of its tiles -> hidden (B, T, A)."""
    embeds = model.embed_prompt(batch.ids, image_embeds, batch.image_positions)  # (B, T, A)
    past = model.decoder.empty_cache(batch.ids.shape[0], embeds.dtype)
    hidden, _ = model.decoder(embeds, batch.positions, sequence_mask(batch.segments), past)
    return hidden


def position_counts(batch: Batch) -> dict[str, int]:
    """How many positions each term averages over: what a data-parallel shard divides its sums by."""
    return {"action": len(batch.action_target), "commentary": int((~batch.text_understanding).sum()),
            "understanding": int(batch.text_understanding.sum()),
            "grounding": batch.ids.shape[0] * batch.image_positions.shape[0], "motion": len(batch.motion_target)}


def action_logits(model: LinkVLA, hidden: torch.Tensor) -> torch.Tensor:
    """model.action_logits, the same values, from the head's K action rows: the model's (Na, K + 2) product
    and its slice cost a copy forward and a zero-filled (Na, K + 2) gradient backward."""
    return F.linear(hidden, model.head_action.weight[: model.layout.n_action])  # (Na, K)


def losses(model: LinkVLA, hidden: torch.Tensor, batch: Batch, cfg: LossConfig, soft: SoftLabel | None,
           counts: dict[str, int] | None = None, fused: bool = True) -> dict[str, torch.Tensor]:
    """{"total", "action", "commentary", "understanding"}; a term with no positions in the batch is 0.

    fused: the action term by soft_label_ce from the head's action rows; False: by autograd's form from
    model.action_logits (TrainConfig.kernels "reference"), the same values to float rounding.

    counts: the positions of the whole batch when `batch` is one shard of it (data-parallel training): each
    term is then the shard's sum over the whole batch's count, so the shards' terms add up to the whole
    batch's mean. None: the batch's own means, as one process trains."""
    zero = hidden.new_zeros(())
    out = {"action": zero, "commentary": zero, "understanding": zero}
    reduction = "mean" if counts is None else "sum"

    def scaled(name: str, value: torch.Tensor) -> torch.Tensor:
        return value if counts is None else value / counts[name]

    if len(batch.action_target):
        h = hidden[batch.action_at[:, 0], batch.action_at[:, 1]]  # (Na, A)
        if fused:
            term = soft_label_ce(action_logits(model, h), batch.action_target, soft, reduction)
        else:
            term = soft_label_ce_reference(model.action_logits(h), batch.action_target, soft, reduction)
        out["action"] = scaled("action", term)
    for name, rows in (("commentary", ~batch.text_understanding), ("understanding", batch.text_understanding)):
        if rows.any():
            at = batch.text_at[rows]
            out[name] = scaled(name, F.cross_entropy(model.text_logits(hidden[at[:, 0], at[:, 1]]), batch.text_target[rows],
                                                     reduction=reduction))
    out["total"] = out["action"] + out["commentary"] + cfg.understanding_weight * out["understanding"]
    return out
