"""Motion grounding: a training-only head that tells, for every speed waypoint of a trajectory the model is
asked to describe, what the car does there: holds its speed, speeds up, slows down or stands.

Notation
    B   batch      T   sequence length      A   model width      n_s   speed waypoints (10)
    Nm  positions with a motion label (n_s per understanding sequence)      C   classes (MOTIONS)
    L   decoder layers

Why. The captions of the three speed families are the default's one missed target (docs/model-card.md,
"Why the speed families' captions miss"): "Drive at 11 m/s." is read as "Drive faster." because the model
reads the direction of the speed change and not the plateau that follows, although a 5-nearest-neighbour
classifier tells the families apart from the same tokens 97 % of the time. The plateau is a local fact of
the last few speed tokens (their spacing stops growing), as an object's side was a local fact of a few image
tokens, which train.grounding taught with a dense label per token. Here each speed token of an understanding
sequence ([V, A, L]) is asked by a linear head what the car does over the 0.25 s that end at it.

Where. The head reads the residual stream *entering the last decoder layer*, not the final hidden state:
a caption position reads the speed tokens through the last layer's attention, whose keys and values are
made from that stream, so a fact has to be there to be read in one step. The head is dropped afterwards; the
exported model is the paper's.

    motion = sum over the batch's Nm positions of CE(head(x_{L-1}), class) / Nm

    per waypoint k (d_k the distance travelled at t_k = 0.25 k s, d_0 = 0, v_0 the ego speed):
        v_k = (d_k - d_{k-1}) / 0.25 s          mean speed over the interval that ends at waypoint k
        dv_k = v_k - v_{k-1}
        standing   v_k < STANDING_MPS
        speeds up  dv_k >  HOLD_MPS            (a constant 1 m/s^2, the dreamer's gentlest "faster", gives 0.25)
        slows down dv_k < -HOLD_MPS
        holds      otherwise

The sum over a fixed count (Nm) splits over data-parallel shards as the other terms do.

Its one full run learnt the labels and left the captions where they were, with worse plans
(docs/model-card.md, "Motion labels on the speed tokens"): an option, off in the recipe.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from linkvla.core.schedule import SPEED_INTERVAL_S

MOTIONS = ("holds", "speeds up", "slows down", "standing")
HOLD_MPS = 0.05  # a speed change per 0.25 s below this (0.2 m/s^2) is holding: above the chord's rounding
STANDING_MPS = 0.25


def interval_speeds(speed_points: np.ndarray) -> np.ndarray:
    """Speed waypoints (n_s, 2) metres from the ego origin -> (n_s,) v_k, m/s, of the module docstring.

    Distances are chord lengths between consecutive waypoints: on the world's curves (radius >= 40 m) they
    are within a millimetre of the arc, far below HOLD_MPS * 0.25 s."""
    pts = np.asarray(speed_points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"speed waypoints must be (n, 2) metres from the ego origin, got shape {pts.shape}")
    steps = np.diff(np.vstack([np.zeros((1, 2)), pts]), axis=0)  # (n_s, 2)
    return np.linalg.norm(steps, axis=1) / SPEED_INTERVAL_S


def motion_labels(v0: float, speed_points: np.ndarray) -> np.ndarray:
    """v0 m/s, speed waypoints (n_s, 2) metres from the ego origin -> (n_s,) int8 index into MOTIONS."""
    v = interval_speeds(speed_points)  # (n_s,)
    dv = np.diff(np.concatenate([[float(v0)], v]))  # (n_s,)
    labels = np.where(dv > HOLD_MPS, 1, np.where(dv < -HOLD_MPS, 2, 0))
    labels[v < STANDING_MPS] = 3
    return labels.astype(np.int8)


class LastLayerInput:
    """Keeps the residual stream that enters a decoder's last layer, on every forward, while installed."""

    def __init__(self, layers: torch.nn.ModuleList):
        self.value: torch.Tensor | None = None
        self._handle = layers[-1].register_forward_pre_hook(self._keep)

    def _keep(self, module, args) -> None:
        self.value = args[0]  # (B, T, A)

    def take(self) -> torch.Tensor:
        if self.value is None:
            raise RuntimeError("LastLayerInput: no forward has run since the last take()")
        value, self.value = self.value, None
        return value

    def remove(self) -> None:
        self._handle.remove()


class MotionHead(torch.nn.Module):
    """Linear(A, C) over the speed tokens' stream entering the last layer; `loss` is the module docstring's term."""

    def __init__(self, width: int):
        super().__init__()
        self.linear = torch.nn.Linear(width, len(MOTIONS))

    def loss(self, stream: torch.Tensor, at: torch.Tensor, labels: torch.Tensor, count: int) -> torch.Tensor:
        """stream (B, T, A), at (Nm, 2) [row, index], labels (Nm,) -> the summed cross-entropy over `count`."""
        if not len(at):
            return stream.new_zeros(())
        x = stream[at[:, 0], at[:, 1]]  # (Nm, A)
        return F.cross_entropy(self.linear(x), labels.long(), reduction="sum") / count
