"""Closed-loop scores of a route, with Bench2Drive's definitions (docs/facts.md, "Closed-loop scores").

    route completion  RC = 100 * (furthest route position reached) / (route length), capped at 100
    penalties         each vehicle collision 0.60, static collision 0.65, stop line run 0.80 (their stop
                      sign), a timeout 0.70 (their scenario timeout), and off the road x (1 - share of the
                      route driven off it) (their "outside route lanes": all our lanes are route lanes)
    driving score     DS = RC * the product of the penalties; a set's DS is the mean over its routes
    success           the route finished with no infraction; a set's SR is the share of such routes
    comfort           Bench2Drive's smoothness: the trace at 10 Hz in 2 s segments; a segment is comfortable
                      when all six of nuPlan's signals stay inside their bounds (COMFORT), each signal a
                      Savitzky-Golay derivative (window 7, order 2); a route's comfort is its share of
                      comfortable segments
    efficiency        ours, not Bench2Drive's (theirs compares the ego's speed with the traffic around it,
                      which most of these routes lack): mean speed over the route's cruise speed, in %
    instructions      per family, the share of orders followed (orders.py); one still open when the route
                      ends counts as not followed
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.signal import savgol_filter

from .drive import Trace
from .world import World

PENALTY = {"collision_vehicle": 0.60, "collision_static": 0.65, "stop_run": 0.80, "timeout": 0.70}
# nuPlan's comfort bounds as Bench2Drive applies them: (low, high)
COMFORT = {"lon_accel": (-4.05, 2.40), "lat_accel": (-4.89, 4.89), "jerk": (-8.37, 8.37), "lon_jerk": (-4.13, 4.13),
           "yaw_accel": (-1.93, 1.93), "yaw_rate": (-0.95, 0.95)}
COMFORT_HZ, SEGMENT_S, SAVGOL = 10.0, 2.0, (7, 2)


@dataclass
class RouteResult:
    seed: int
    planner: str
    end: str
    route_completion: float
    infractions: dict[str, int]
    off_road_share: float
    driving_score: float
    success: bool
    comfort: float
    efficiency: float
    orders: list[dict] = field(default_factory=list)  # family, followed, text
    plans: int = 0
    invalid_plans: int = 0
    fallback_share: float = 0.0
    planner_ms_p50: float = 0.0
    latency_ms_p50: float = 0.0
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def _savgol(x: np.ndarray, deriv: int, dt: float) -> np.ndarray:
    window, order = SAVGOL
    return savgol_filter(x, window, order, deriv=deriv, delta=dt, axis=0, mode="interp")


def comfort_signals(tr: Trace) -> dict[str, np.ndarray]:
    """The six signals at COMFORT_HZ from a trace's poses and speeds."""
    step = max(1, int(round(1.0 / (COMFORT_HZ * (tr.t[1] - tr.t[0])))))
    dt = step * (tr.t[1] - tr.t[0])
    v, yaw = tr.array("v")[::step], np.unwrap(tr.array("yaw")[::step])
    xy = np.stack([tr.array("x")[::step], tr.array("y")[::step]], axis=1)
    yaw_rate = _savgol(yaw, 1, dt)
    acc_world = _savgol(xy, 2, dt)  # (T, 2)
    return {"lon_accel": _savgol(v, 1, dt), "lat_accel": v * yaw_rate,
            "jerk": np.linalg.norm(_savgol(acc_world, 1, dt), axis=1), "lon_jerk": _savgol(v, 2, dt),
            "yaw_accel": _savgol(yaw, 2, dt), "yaw_rate": yaw_rate}


def comfort(tr: Trace) -> float:
    """% of 2 s segments in which every signal stays inside its bounds."""
    if len(tr.t) < 2 * SAVGOL[0]:
        return 100.0
    sig = comfort_signals(tr)
    n = int(round(SEGMENT_S * COMFORT_HZ))
    total = len(sig["yaw_rate"])
    ok = []
    for i in range(0, total - n + 1, n):
        ok.append(all(np.all((sig[k][i:i + n] > lo) & (sig[k][i:i + n] < hi)) for k, (lo, hi) in COMFORT.items()))
    return 100.0 * float(np.mean(ok)) if ok else 100.0


def driving_score(rc: float, infractions: dict[str, int], off_road_share: float) -> float:
    score = rc
    for kind, n in infractions.items():
        score *= PENALTY[kind] ** n
    return score * (1.0 - off_road_share)


def infractions(world: World, end: str) -> dict[str, int]:
    """Each penalised kind's count on a route so far: the world's events, and a timeout if it ended in one."""
    counts = {k: 0 for k in PENALTY}
    for e in world.events:
        if e.kind in counts:
            counts[e.kind] += 1
    counts["timeout"] = int(end == "timeout")
    return counts


def score(world: World, tr: Trace, planner: str, seconds: float = 0.0) -> RouteResult:
    route = world.route
    s, d = tr.array("s"), tr.array("d")
    rc = min(100.0, 100.0 * max(0.0, float(s.max())) / route.length)
    counts = infractions(world, tr.end)
    edges = route.edges()
    off = (d < edges[0]) | (d > edges[-1])
    step = np.abs(np.diff(np.concatenate([[0.0], s])))
    off_share = float(min(1.0, step[off].sum() / route.length))
    orders = [{"family": o.family, "text": o.text(world), "followed": bool(o.done)}
              for o in world.orders if o.issued is not None]
    clean = not any(counts.values()) and off_share == 0.0
    lat = np.asarray(tr.latency_s) * 1e3
    return RouteResult(
        seed=world.seed, planner=planner, end=tr.end, route_completion=round(rc, 2), infractions=counts,
        off_road_share=round(off_share, 4), driving_score=round(driving_score(rc, counts, off_share), 2),
        success=bool(tr.end == "finished" and clean), comfort=round(comfort(tr), 1),
        efficiency=round(100.0 * float(tr.array("v").mean()) / world.cruise, 1), orders=orders, plans=tr.plans,
        invalid_plans=tr.invalid, fallback_share=round(float(np.mean(tr.fallback)), 4),
        planner_ms_p50=round(float(np.median(tr.planner_ms)), 2) if tr.planner_ms else 0.0,
        latency_ms_p50=round(float(np.median(lat)), 1) if len(lat) else 0.0, seconds=round(seconds, 2))


def summary(results: list[RouteResult]) -> dict:
    """A set of routes: mean DS, RC, comfort and efficiency, SR, infractions per route, instruction success."""
    follow: dict[str, list[bool]] = {}
    for r in results:
        for o in r.orders:
            follow.setdefault(o["family"], []).append(o["followed"])
    instr = {k: round(100.0 * float(np.mean(v)), 1) for k, v in sorted(follow.items())}
    said = [k for k in instr if k != "resume"]
    return {
        "routes": len(results),
        "driving_score": round(float(np.mean([r.driving_score for r in results])), 2),
        "success_rate": round(100.0 * float(np.mean([r.success for r in results])), 1),
        "route_completion": round(float(np.mean([r.route_completion for r in results])), 2),
        "comfort": round(float(np.mean([r.comfort for r in results])), 1),
        "efficiency": round(float(np.mean([r.efficiency for r in results])), 1),
        "infractions_per_route": {k: round(float(np.mean([r.infractions[k] for r in results])), 3) for k in PENALTY},
        "off_road_share": round(float(np.mean([r.off_road_share for r in results])), 4),
        "instructions": instr,
        "instruction_success": round(float(np.mean([x for k in said for x in follow[k]])) * 100.0, 1) if said else None,
        "fallback_share": round(float(np.mean([r.fallback_share for r in results])), 4),
        "planner_ms_p50": round(float(np.median([r.planner_ms_p50 for r in results])), 2),
        "latency_ms_p50": round(float(np.median([r.latency_ms_p50 for r in results])), 1),
    }
