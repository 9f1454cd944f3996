"""The plan schedule: which tokens go where, at which rotary positions, under which attention, for C2F and AR.

Notation
    P   prompt length (the planning prompt ends with the path-goal and waypoint-goal tokens [PG] [WG])
    n   waypoints per plan: path p_1..p_20 (1 m arc length), then speed s_1..s_10 (0.25 s), SimLingo's
    w   a waypoint index 0..n-1 in that order (path first)

Goals (both plans): the outputs at [PG] and [WG] predict the endpoints p_20 and s_10 (paper, section 3.3).

C2F (paper, section 3.3, eq. 5), one parallel pass:
    coarse  c_w = interpolation of each trajectory from the ego origin to its predicted endpoint, tokenised
    block   the n coarse tokens at positions P .. P+n-1; each sees the prompt and the whole block;
            the output at c_w predicts w

AR baseline, endpoint first (the paper's reordering w_T, w_1, ..., w_{T-1}, one trajectory after the other):
    chain   inputs p_20 s_10 p_1 .. p_19 s_1 .. s_8 at positions P .. P+n-2, causal among themselves;
            the output at chain input i >= 1 predicts AR_TARGETS[i - 1]: p_1 .. p_19, s_1 .. s_9.
            The two endpoints go in as one chunk (AR_CHUNK), the rest one token at a time.

This is the one description of both plans: the PyTorch reference (export/generate.py), the runtime's
phases (runtime/phases.py) and the training sequences (train/sequences.py) all read it, and
tests/core/test_schedule.py derives each one's positions and masks from it. Training lays C2F and AR out
in one sequence after one prompt under the segment mask of ATTENDS.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .codebook import ActionCodebook, coarse_trajectory

# SimLingo's waypoints (docs/facts.md): 20 path points 1 m apart along the path, 10 future positions 0.25 s apart
N_PATH, N_SPEED = 20, 10
PATH_SPACING_M, SPEED_INTERVAL_S = 1.0, 0.25

# Attention segments of one sequence, and what a query of each sees. "causal": keys at or before the query
# (by sequence index); "all": every key of that segment. Padding sees and is seen by nothing.
PREFIX, BLOCK, AR, PAD = 0, 1, 2, 3
ATTENDS: dict[int, tuple[tuple[int, str], ...]] = {
    PREFIX: ((PREFIX, "causal"),),
    BLOCK: ((PREFIX, "causal"), (BLOCK, "all")),  # the refinement block: the prompt and the whole block
    AR: ((PREFIX, "causal"), (AR, "causal")),  # the chain: the prompt and its own past, never the block
}
AR_CHUNK = 2  # the two endpoints enter the AR chain as one prefill chunk, so both are explicit inputs


@dataclass(frozen=True)
class PlanTokens:
    """Codebook indices (not vocabulary ids) of one plan; path first, then speed waypoints."""

    endpoints: np.ndarray  # (2,) path end, speed end
    coarse: np.ndarray  # (n,) C2F only; empty for AR
    tokens: np.ndarray  # (n,) the plan
    commentary: list[int] = field(default_factory=list)  # vocabulary ids written before the plan (cot), no stop id


@dataclass(frozen=True)
class PlanSchedule:
    n_path: int = N_PATH
    n_speed: int = N_SPEED
    path_spacing_m: float = PATH_SPACING_M
    speed_interval_s: float = SPEED_INTERVAL_S

    def __post_init__(self) -> None:
        if self.n_path < 2 or self.n_speed < 2:
            raise ValueError(f"PlanSchedule: n_path and n_speed must be >= 2, got {self.n_path}, {self.n_speed}")
        if not (self.path_spacing_m > 0 and self.speed_interval_s > 0):
            raise ValueError(f"PlanSchedule: spacings must be > 0, got {self.path_spacing_m} m, {self.speed_interval_s} s")

    @property
    def n(self) -> int:
        return self.n_path + self.n_speed

    # ---- goals ---------------------------------------------------------------------------------------------
    @property
    def goal_waypoints(self) -> tuple[int, int]:
        """The waypoints the outputs at [PG] and [WG] predict: the last path and the last speed waypoint."""
        return self.n_path - 1, self.n - 1

    # ---- C2F -------------------------------------------------------------------------------------------------
    def coarse(self, codebook: ActionCodebook, endpoints: np.ndarray) -> np.ndarray:
        """(2,) endpoint indices -> (n,) coarse indices: each trajectory interpolated from the ego origin."""
        end_path, end_speed = codebook.decode(np.asarray(endpoints))  # (2,), (2,) metres
        return codebook.encode(np.concatenate([coarse_trajectory(end_path, self.n_path),
                                               coarse_trajectory(end_speed, self.n_speed)]))

    def block_positions(self, p: int) -> np.ndarray:
        """Rotary positions of the refinement block after a prompt of p tokens: (n,)."""
        return np.arange(p, p + self.n, dtype=np.int64)

    # ---- AR --------------------------------------------------------------------------------------------------
    @property
    def ar_targets(self) -> tuple[int, ...]:
        """Waypoints the chain generates, in order: p_1..p_19, then s_1..s_9 (n - 2)."""
        return (*range(self.n_path - 1), *range(self.n_path, self.n - 1))

    @property
    def ar_inputs(self) -> tuple[int, ...]:
        """Waypoints fed to the chain, in order: the two endpoints, then every target but the last (n - 1)."""
        return (*self.goal_waypoints, *self.ar_targets[:-1])

    def chain_positions(self, p: int) -> np.ndarray:
        """Rotary positions of the chain's inputs after a prompt of p tokens: (n - 1,)."""
        return np.arange(p, p + len(self.ar_inputs), dtype=np.int64)

    def assemble(self, endpoints: np.ndarray, generated: list[int] | np.ndarray) -> np.ndarray:
        """The endpoints and the chain's n - 2 outputs -> (n,) tokens in waypoint order."""
        if len(generated) != len(self.ar_targets):
            raise ValueError(f"assemble: expected {len(self.ar_targets)} generated tokens, got {len(generated)}")
        tokens = np.empty(self.n, np.int64)
        tokens[list(self.goal_waypoints)] = endpoints
        tokens[list(self.ar_targets)] = generated
        return tokens

    # ---- waypoints -------------------------------------------------------------------------------------------
    def split(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, 2) waypoints -> (n_path, 2) path, (n_speed, 2) speed waypoints."""
        if len(points) != self.n:
            raise ValueError(f"split: expected {self.n} waypoints, got {len(points)}")
        return points[: self.n_path], points[self.n_path :]

    def waypoints(self, codebook: ActionCodebook, tokens: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) codebook indices -> (n_path, 2) path and (n_speed, 2) speed waypoints in metres (cell centres)."""
        return self.split(codebook.decode(tokens))

    # ---- the bundle's "plan" section ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PlanSchedule":
        want = set(asdict(cls()))
        if set(d) != want:
            raise ValueError(f"plan section: expected the fields {sorted(want)}, got {sorted(d)}; re-export the bundle")
        return cls(**d)


SIMLINGO_SCHEDULE = PlanSchedule()  # the paper's and SimLingo's 20 + 10 waypoints


def segment_mask(segments: np.ndarray) -> np.ndarray:
    """segments (T,) of PREFIX / BLOCK / AR / PAD -> attention mask (T, T) bool, query x key, from ATTENDS."""
    t = len(segments)
    q, k = segments[:, None], segments[None, :]
    causal = np.tri(t, dtype=bool)
    m = np.zeros((t, t), bool)
    for q_seg, rules in ATTENDS.items():
        for k_seg, kind in rules:
            m |= (q == q_seg) & (k == k_seg) & (causal if kind == "causal" else True)
    return m
