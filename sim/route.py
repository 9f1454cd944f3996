"""The road of a closed-loop route: straights, clothoid transitions and arcs, 2 or 3 lanes, deterministic per seed.

Notation (world frame, metres; yaw counted from x towards y, so that the ego frame's "x forward, y right"
is the world seen from the car):
    s            arc length along the reference line, the centre of lane 0 (the leftmost lane)
    kappa(s)     curvature, 1/m, positive bends right; linear in s on a transition (a clothoid)
    theta(s)     heading of the reference line, the integral of kappa
    c(s), n(s)   the reference line and its right normal (-sin theta, cos theta)
    d            lateral offset to the right of the reference line; lane j's centre is at d = j * LANE_WIDTH
    (s, d)       a road point p = c(s) + d n(s)

The road runs RUN_OUT metres past the finish, so the camera and the navigation targets always have road
ahead. Curvatures stay inside the training scenes' range (|kappa| <= 0.025, sim/scene.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import LANE_WIDTH

STEP = 0.1  # m between the dense points of the reference line
RUN_OUT = 120.0  # m of road past the finish
MAX_CURVATURE = 0.025  # 1/m: sample_scene's range


@dataclass(frozen=True)
class Route:
    kappa: np.ndarray  # (N,) curvature at s = STEP * i
    theta: np.ndarray  # (N,) heading, rad
    xy: np.ndarray  # (N, 2) reference line
    n_lanes: int
    length: float  # m from the start to the finish line (the road goes on for RUN_OUT)

    @property
    def s(self) -> np.ndarray:
        return STEP * np.arange(len(self.kappa))

    def at(self, s, d=0.0) -> tuple[np.ndarray, np.ndarray]:
        """Road points (M, 2) and headings (M,) at arc lengths s (M,) and offsets d (scalar or (M,))."""
        s = np.clip(np.atleast_1d(np.asarray(s, float)), 0.0, self.s[-1])
        i = np.minimum((s / STEP).astype(int), len(self.kappa) - 2)
        u = (s - STEP * i) / STEP  # (M,) fraction of the step
        th = self.theta[i] + u * (self.theta[i + 1] - self.theta[i])
        base = self.xy[i] + u[:, None] * (self.xy[i + 1] - self.xy[i])
        normal = np.stack([-np.sin(th), np.cos(th)], axis=1)  # (M, 2)
        return base + np.asarray(d, float).reshape(-1, 1) * normal, th

    def length_along(self, s0: float, s1, d: float):
        """Metres along the line at offset d from arc length s0 to s1 (scalar or array): s1 - s0 - d (theta(s1) -
        theta(s0)), the integral of 1 - kappa d, which on an arc is shorter on the inside and longer outside."""
        th = np.interp(np.asarray(s1, float), self.s, self.theta) - np.interp(s0, self.s, self.theta)
        return np.asarray(s1, float) - s0 - d * th

    def frenet(self, p: np.ndarray, hint: float | None = None) -> tuple[float, float]:
        """(s, d) of a world point: the nearest reference point, within 30 m of `hint` when given."""
        lo, hi = 0, len(self.kappa)
        if hint is not None:
            lo, hi = max(0, int((hint - 30.0) / STEP)), min(len(self.kappa), int((hint + 30.0) / STEP) + 1)
        i = lo + int(np.argmin(np.sum((self.xy[lo:hi] - p) ** 2, axis=1)))
        t = np.array([np.cos(self.theta[i]), np.sin(self.theta[i])])
        n = np.array([-t[1], t[0]])
        rel = p - self.xy[i]
        return float(STEP * i + rel @ t), float(rel @ n)

    def lane_centre(self, lane: int) -> float:
        return lane * LANE_WIDTH

    def edges(self) -> tuple[float, ...]:
        """Offsets d of the lane boundaries, left to right (n_lanes + 1)."""
        return tuple((j - 0.5) * LANE_WIDTH for j in range(self.n_lanes + 1))

    def lane_of(self, d: float) -> int:
        """The lane whose centre is nearest an offset (clipped to the road's lanes)."""
        return int(np.clip(round(d / LANE_WIDTH), 0, self.n_lanes - 1))

    def on_road(self, d: float) -> bool:
        e = self.edges()
        return e[0] <= d <= e[-1]


def build(pieces: list[tuple[float, float, float]], n_lanes: int, length: float) -> Route:
    """A Route from pieces (length m, curvature at its start, curvature at its end), curvature linear within
    each; the last piece's end curvature is held over the run-out."""
    kappa = [np.linspace(k0, k1, max(2, int(round(ln / STEP))), endpoint=False) for ln, k0, k1 in pieces]
    total = sum(len(k) for k in kappa)
    need = int(round((length + RUN_OUT) / STEP)) + 1
    kappa.append(np.full(max(need - total, 2), pieces[-1][2]))
    k = np.concatenate(kappa)  # (N,)
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * STEP)])  # trapezoid rule
    mid = 0.5 * (theta[1:] + theta[:-1])
    xy = np.vstack([np.zeros((1, 2)), np.cumsum(STEP * np.stack([np.cos(mid), np.sin(mid)], axis=1), axis=0)])
    return Route(kappa=k, theta=theta, xy=xy, n_lanes=n_lanes, length=float(length))


TRANSITION = 15.0  # m of clothoid into and out of each arc


def sample_route(rng: np.random.Generator, length: float) -> Route:
    """Straights and arcs of random curvature and sign, joined by clothoids, until `length` is covered."""
    pieces: list[tuple[float, float, float]] = [(float(rng.uniform(20.0, 40.0)), 0.0, 0.0)]  # start straight
    covered = pieces[0][0]
    while covered < length:
        k = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.006, MAX_CURVATURE))
        arc, straight = float(rng.uniform(20.0, 60.0)), float(rng.uniform(15.0, 60.0))
        pieces += [(TRANSITION, 0.0, k), (arc, k, k), (TRANSITION, k, 0.0), (straight, 0.0, 0.0)]
        covered += 2 * TRANSITION + arc + straight
    return build(pieces, n_lanes=int(rng.integers(2, 4)), length=length)
