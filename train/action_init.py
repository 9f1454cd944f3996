"""How the action tokens' embedding rows start: at random, or where their cells lie on the ground.

Notation: K action cells (codebook), A model width, n = A // 4 wavelengths.

"geometric" gives each action token's input embedding the sinusoids of its cell centre (x, y) in metres,
2 * n features per axis (sin and cos of 2 pi z / lambda_i, lambda_i log-spaced from 1 to 128 m, the scales
from a cell near the car to the grid's half width), scaled to one row norm. Two tokens whose cells are near
on the ground then start near in the embedding (over the first 30 m; further out a cell is metres long), so
the decoder can read distances between a trajectory's tokens (a speed plateau is a spacing that stops
growing: docs/model-card.md) from the first step instead of learning each of the 5,656 cells' places from
the few sequences that hold it. It is an initialisation only: the rows train as before, the graphs and the
runtime are unchanged, and a checkpoint holds plain rows.
"""

from __future__ import annotations

import numpy as np
import torch
from linkvla.core.codebook import ActionCodebook
from linkvla.export.model import LinkVLA

ACTION_INITS = ("random", "geometric")
WAVELENGTHS_M = (1.0, 128.0)  # shortest and longest wavelength, metres
GEOMETRIC_ROW_NORM = 0.5  # the random init's rows have norm about std * sqrt(A) = 0.16 at the tiny width


def geometric_rows(codebook: ActionCodebook, width: int, norm: float = GEOMETRIC_ROW_NORM) -> np.ndarray:
    """(K, width) float64: [sin x, cos x, sin y, cos y] over n = width // 4 wavelengths, each row of norm
    `norm`; the width % 4 columns left over are 0."""
    n = width // 4
    if n < 1:
        raise ValueError(f"geometric_rows: the width must be at least 4 (one wavelength per axis), got {width}")
    xy = codebook.decode(np.arange(len(codebook)))  # (K, 2) cell centres, metres
    lo, hi = WAVELENGTHS_M
    lam = lo * (hi / lo) ** (np.arange(n) / max(n - 1, 1))  # (n,)
    ang = 2.0 * np.pi * xy[:, :, None] / lam  # (K, 2, n)
    feats = np.concatenate([np.sin(ang[:, 0]), np.cos(ang[:, 0]), np.sin(ang[:, 1]), np.cos(ang[:, 1])], 1)  # (K, 4n)
    rows = np.zeros((len(codebook), width))
    rows[:, : 4 * n] = feats * (norm / np.sqrt(2.0 * n))  # each (sin, cos) pair has norm 1: 2n pairs
    return rows


def init_action_embeddings(model: LinkVLA, kind: str) -> LinkVLA:
    """Overwrite the action tokens' input-embedding rows for `kind` (ACTION_INITS); "random" leaves them."""
    if kind not in ACTION_INITS:
        raise ValueError(f"init_action_embeddings: kind must be one of {ACTION_INITS}, got {kind!r}")
    if kind == "geometric":
        a0, k = model.layout.text_vocab, model.layout.n_action
        rows = geometric_rows(model.codebook, model.embed.weight.shape[1])
        with torch.no_grad():
            model.embed.weight[a0 : a0 + k] = torch.from_numpy(rows).to(model.embed.weight.dtype)
    return model
