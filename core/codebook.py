"""The LinkVLA action codebook: a log-scaled bird's-eye-view grid (paper, section 3.1 and appendix A).

Each axis z in {x, y} of the ego frame (x forward, y lateral, metres) is warped with the signed log
    z' = sign(z) * ln(1 + k |z|)
and quantised uniformly with `step` in the warped space: bin b holds z' in [(b - 1/2) step, (b + 1/2) step),
so b = round(z' / step) and the cell centre is z = sign(b) (exp(|b| step) - 1) / k. Bin 0 is centred on
the ego origin exactly. With the paper's ranges, x in [0, 50] and y in [-30, 30]:
    k = 5:  x bins 0..55 (ln 251 / 0.1 = 55.25), y bins -50..50 (ln 151 / 0.1 = 50.17) -> 56 x 101 = 5,656
    k = 10: x bins 0..62, y bins -57..57 -> 63 x 115 = 7,245
A token index is x-major: index = (bx - bx_min) * ny + (by - by_min).

Numpy only: the vehicle runtime decodes tokens with this module, and export/training import it from here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SOFT_LABEL_SIGMA = 1.2  # cells; paper, section 4.2 ("implementation details")
SOFT_LABEL_RADIUS = 10  # cells; paper, section 4.2


def _warp(z: np.ndarray, k: float) -> np.ndarray:
    return np.sign(z) * np.log1p(k * np.abs(z))


def _unwarp(w: np.ndarray, k: float) -> np.ndarray:
    return np.sign(w) * np.expm1(np.abs(w)) / k


@dataclass(frozen=True)
class EncodeResult:
    """Codebook indices of some points, plus how many of them fell outside the grid and were clamped."""

    indices: np.ndarray  # (N,) int64
    clamped: np.ndarray  # (N,) bool: True where the point lay outside x_range or y_range

    @property
    def n_clamped(self) -> int:
        return int(self.clamped.sum())


@dataclass(frozen=True)
class ActionCodebook:
    """Maps BEV points in metres to action-token indices 0..len-1 and back to cell centres."""

    k: float = 5.0
    x_range: tuple[float, float] = (0.0, 50.0)
    y_range: tuple[float, float] = (-30.0, 30.0)
    step: float = 0.1
    _bins: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)
    _limits: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)  # (2,) low, high metres
    _bin_lo: np.ndarray = field(init=False, repr=False, compare=False)  # (2,) first x and y bin
    _bin_hi: np.ndarray = field(init=False, repr=False, compare=False)  # (2,) last x and y bin

    def __post_init__(self) -> None:
        if not self.k > 0:
            raise ValueError(f"ActionCodebook: k must be > 0 (the paper uses 5), got {self.k}")
        if not self.step > 0:
            raise ValueError(f"ActionCodebook: step must be > 0 (the paper uses 0.1), got {self.step}")
        for name, (lo, hi) in (("x_range", self.x_range), ("y_range", self.y_range)):
            if not lo < hi:
                raise ValueError(f"ActionCodebook: {name} must be (low, high) with low < high, got {(lo, hi)}")
        object.__setattr__(self, "x_range", tuple(float(v) for v in self.x_range))
        object.__setattr__(self, "y_range", tuple(float(v) for v in self.y_range))
        bins = tuple(
            np.arange(self._bin(lo), self._bin(hi) + 1, dtype=np.int64) for lo, hi in (self.x_range, self.y_range)
        )
        object.__setattr__(self, "_bins", bins)
        object.__setattr__(self, "_limits", (np.array([self.x_range[0], self.y_range[0]]),
                                             np.array([self.x_range[1], self.y_range[1]])))
        object.__setattr__(self, "_bin_lo", np.array([bins[0][0], bins[1][0]]))
        object.__setattr__(self, "_bin_hi", np.array([bins[0][-1], bins[1][-1]]))

    def _bin(self, z: float | np.ndarray) -> np.ndarray:
        # round half away from zero, so the grid is symmetric about the origin
        w = _warp(np.asarray(z, dtype=np.float64), self.k) / self.step
        return (np.sign(w) * np.floor(np.abs(w) + 0.5)).astype(np.int64)

    # ---- shape of the grid -------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """(nx, ny): bins along x (forward) and along y (lateral)."""
        return len(self._bins[0]), len(self._bins[1])

    def __len__(self) -> int:
        nx, ny = self.shape
        return nx * ny

    def to_dict(self) -> dict:
        return {"k": self.k, "x_range": list(self.x_range), "y_range": list(self.y_range), "step": self.step}

    @classmethod
    def from_dict(cls, d: dict) -> "ActionCodebook":
        return cls(k=d["k"], x_range=tuple(d["x_range"]), y_range=tuple(d["y_range"]), step=d["step"])

    def grid_coords(self, indices: np.ndarray | None = None) -> np.ndarray:
        """(N, 2) integer grid coordinates (row along x, column along y) of each index; all if None."""
        idx = np.arange(len(self)) if indices is None else self._check_indices(indices)
        nx, ny = self.shape
        return np.stack([idx // ny, idx % ny], axis=-1)

    def _check_indices(self, indices: np.ndarray) -> np.ndarray:
        idx = np.asarray(indices)
        if not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"ActionCodebook: indices must be integers, got dtype {idx.dtype}")
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise ValueError(
                f"ActionCodebook: indices must lie in [0, {len(self)}), got range [{idx.min()}, {idx.max()}]; "
                "subtract the token layout's action_start from vocabulary ids first"
            )
        return idx.astype(np.int64)

    # ---- metres <-> indices ------------------------------------------------------------------------
    def encode(self, points: np.ndarray, *, report: bool = False) -> np.ndarray | EncodeResult:
        """(N, 2) metres -> (N,) indices. Points off the grid clamp to the border cell.

        With report=True returns an EncodeResult that also says which points were clamped.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"ActionCodebook.encode: expected points of shape (N, 2) in metres, got {p.shape}")
        if not np.isfinite(p).all():
            raise ValueError("ActionCodebook.encode: points contain NaN or inf")
        # Both axes in one pass of each elementwise op: training encodes ~100 short trajectories a batch, and
        # numpy's per-call overhead, not the arithmetic, is what they cost
        lo, hi = self._limits
        clamped = ((p < lo) | (p > hi)).any(axis=1)
        b = np.minimum(np.maximum(self._bin(np.minimum(np.maximum(p, lo), hi)), self._bin_lo), self._bin_hi)  # (N, 2)
        indices = (b[:, 0] - self._bin_lo[0]) * self.shape[1] + (b[:, 1] - self._bin_lo[1])
        return EncodeResult(indices, clamped) if report else indices

    def decode(self, indices: np.ndarray) -> np.ndarray:
        """(...,) indices -> (..., 2) cell centres in metres."""
        idx = self._check_indices(indices)
        ny = self.shape[1]
        bx = self._bins[0][idx // ny]
        by = self._bins[1][idx % ny]
        return np.stack([_unwarp(bx * self.step, self.k), _unwarp(by * self.step, self.k)], axis=-1)

    def cell_width(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) local cell width in metres at each point: step / (dz'/dz) = step (1 + k|z|) / k."""
        p = np.asarray(points, dtype=np.float64)
        return self.step * (1.0 + self.k * np.abs(p)) / self.k

    # ---- what training and C2F decoding need ------------------------------------------------------
    def soft_label(
        self, index: int, sigma: float = SOFT_LABEL_SIGMA, radius: float = SOFT_LABEL_RADIUS
    ) -> np.ndarray:
        """(len,) target distribution q(a) of the paper's eq. (soft_target) around one true cell.

        q(a) = exp(-||pos(a) - pos(a_gt)||^2 / (2 sigma^2)) / Z for ||pos(a) - pos(a_gt)|| <= radius, else 0,
        pos() in grid cells; Z normalises over the action tokens, so q sums to 1 even at the grid border.
        """
        grid = self.grid_coords().astype(np.float64)
        d2 = ((grid - grid[int(self._check_indices(np.array([index]))[0])]) ** 2).sum(-1)
        q = np.where(d2 <= radius**2, np.exp(-d2 / (2.0 * sigma**2)), 0.0)
        return q / q.sum()


def coarse_trajectory(endpoint: np.ndarray, n: int, start: np.ndarray | None = None) -> np.ndarray:
    """(2,) endpoint w_T -> (n, 2) coarse waypoints w_i = w_0 + (i / n)(w_T - w_0), i = 1..n (paper, eq. 5).

    w_0 is the ego origin (0, 0) unless `start` is given; the last point is w_T itself.
    """
    w_t = np.asarray(endpoint, dtype=np.float64).reshape(2)
    w_0 = np.zeros(2) if start is None else np.asarray(start, dtype=np.float64).reshape(2)
    if n < 1:
        raise ValueError(f"coarse_trajectory: n must be >= 1, got {n}")
    i = np.arange(1, n + 1, dtype=np.float64)[:, None]  # (n, 1)
    return w_0 + (i / n) * (w_t - w_0)
