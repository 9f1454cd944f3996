"""The front-camera picture of a Scene, or of any View: SimLingo's camera (linkvla.core.camera), drawn with OpenCV.

Everything is placed in the ego frame and projected with the same pinhole model the overlay draws plans
with, so what the model sees and where the overlay draws its plan agree. Far things are drawn first
(painter's order). A View holds that placement; render(scene) draws a Scene's, and the closed-loop world
draws the ego's view of its route with the same draw(). road_frame() is a plain road without a scene, a
fixed frame for tests and benchmarks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from linkvla.core.camera import MIN_DEPTH_M, SIMLINGO_CAMERA, project, upright_box

from .scene import LANE_WIDTH, OBJECT_COLORS, Looks, RoadObject, Scene, lane_centre

CAR_WIDTH, CAR_HEIGHT = 1.8, 1.5  # m
CAR_COLORS = ((30, 30, 140), (140, 60, 20), (230, 230, 230), (20, 20, 20), (40, 110, 40))  # BGR; none is road grey
# (width, height) m; larger than life so that an object 20 m out still spans a patch of a 112 px tile
OBJECT_SIZE = {"cone": (1.7, 2.5), "barrel": (1.8, 2.4), "box": (2.5, 2.1)}


def _pixels(points: np.ndarray, camera: dict) -> np.ndarray:
    return project(points, camera, camera["width"], camera["height"]).round().astype(np.int32)


@dataclass(frozen=True)
class Thing:
    """An upright thing standing on the ground: a road object (kind in OBJECT_KINDS) or a car (kind "car")."""

    kind: str
    ground: np.ndarray  # (2,) ego frame, m
    color: tuple[int, int, int]  # BGR


@dataclass(frozen=True)
class View:
    """What the front camera sees, in the ego frame: everything render() draws, placed but not yet drawn.

    A Scene makes one from its arc (scene_view); the closed-loop world (sim/world.py) makes one from the
    ego's pose on its route, so both are drawn by the same calls."""

    looks: Looks
    seed: int  # appearance noise
    centre: np.ndarray  # (N, 2) a lane-parallel reference line ahead (the ego lane's centre for a Scene)
    normal: np.ndarray  # (N, 2) its right normals
    arc: np.ndarray  # (N,) route arc length of each point, m: where the dashes fall
    edges: tuple[float, ...]  # lateral offsets of the lane boundaries from `centre`, left to right, m
    stop_quads: tuple[np.ndarray, ...] = ()  # (4, 2) painted stop lines
    things: tuple[Thing, ...] = ()  # far to near (painter's order)


def _object(img: np.ndarray, kind: str, ground: np.ndarray, color: tuple[int, int, int], camera: dict) -> None:
    box = upright_box(ground, *OBJECT_SIZE[kind], camera)
    if box is None:
        return
    left, t, r, b = box
    if kind == "cone":
        cv2.fillPoly(img, [np.array([[left, b], [r, b], [(left + r) // 2, t]], np.int32)], color, cv2.LINE_AA)
        cv2.line(img, (left + (r - left) // 4, (t + 2 * b) // 3), (r - (r - left) // 4, (t + 2 * b) // 3), (245, 245, 245),
                 max(1, (b - t) // 8), cv2.LINE_AA)
    elif kind == "barrel":
        cv2.rectangle(img, (left, t), (r, b), color, -1, cv2.LINE_AA)
        for k in (1, 2):
            y = t + k * (b - t) // 3
            cv2.line(img, (left, y), (r, y), (30, 30, 30), max(1, (b - t) // 10), cv2.LINE_AA)
    else:
        cv2.rectangle(img, (left, t), (r, b), color, -1, cv2.LINE_AA)
        cv2.rectangle(img, (left, t), (r, b), (30, 30, 30), max(1, (b - t) // 12), cv2.LINE_AA)


def _car(img: np.ndarray, ground: np.ndarray, body: tuple[int, int, int], camera: dict) -> None:
    box = upright_box(ground, CAR_WIDTH, CAR_HEIGHT, camera)
    if box is None:
        return
    left, t, r, b = box
    cv2.rectangle(img, (left, t), (r, b), body, -1, cv2.LINE_AA)
    cv2.rectangle(img, (left + (r - left) // 6, t + (b - t) // 10), (r - (r - left) // 6, t + (b - t) // 3), (150, 130, 110), -1)
    lw, lh = max(2, (r - left) // 7), max(2, (b - t) // 8)
    ly = t + (b - t) // 2
    for x0 in (left + lw // 2, r - lw - lw // 2):
        cv2.rectangle(img, (x0, ly), (x0 + lw, ly + lh), (30, 30, 230), -1)


def _thing(img: np.ndarray, thing: Thing, camera: dict) -> None:
    if thing.kind == "car":
        _car(img, thing.ground, thing.color, camera)
    else:
        _object(img, thing.kind, thing.ground, thing.color, camera)


def _stop_quad(scene: Scene) -> np.ndarray:
    """(4, 2) the painted stop line of a Scene, 0.6 m deep across the whole road."""
    band = np.array([scene.stop_line, scene.stop_line + 0.6])
    cb, nb = lane_centre(scene.curvature, band)
    edges = _lane_edges(scene)
    return scene.to_ego(np.vstack([cb + edges[0] * nb, (cb + edges[-1] * nb)[::-1]]))


def _lane_edges(scene: Scene) -> list[float]:
    """Lateral offsets of the lane boundaries, m: (j - ego - 1/2) lane widths, j = 0..n_lanes."""
    return [(j - scene.ego_lane - 0.5) * LANE_WIDTH for j in range(scene.n_lanes + 1)]


def _far_to_near(scene: Scene) -> list[tuple[float, RoadObject | None]]:
    """The scene's objects and lead car (None) in painter's order."""
    things = [(o.s, o) for o in scene.objects] + ([(scene.lead[0], None)] if scene.lead is not None else [])
    return sorted(things, key=lambda t: -t[0])


def _ground(scene: Scene, s: float, offset: float = 0.0) -> np.ndarray:
    c, n = lane_centre(scene.curvature, np.array([s]))
    return scene.to_ego(c[0] + offset * n[0])


def scene_view(scene: Scene, rng: np.random.Generator) -> View:
    """The View of a Scene: its road out to 90 m or a quarter turn, its stop line, objects and lead car; `rng`
    (appearance) draws the lead car's colour."""
    s_max = min(90.0, 0.45 * math.pi / max(abs(scene.curvature), 1e-6))
    s = np.linspace(0.3, s_max, 240)
    c, n = lane_centre(scene.curvature, s)
    c, n = scene.to_ego(c), scene.to_ego(n, direction=True)  # off the lane centre: sim/recovery.py
    things = []
    for _, obj in _far_to_near(scene):
        if obj is None:
            things.append(Thing("car", _ground(scene, scene.lead[0]), CAR_COLORS[int(rng.integers(len(CAR_COLORS)))]))
        else:
            things.append(Thing(obj.kind, _ground(scene, obj.s, obj.offset), OBJECT_COLORS[obj.color]))
    quads = (_stop_quad(scene),) if scene.stop_line is not None else ()
    return View(looks=scene.looks, seed=scene.seed, centre=c, normal=n, arc=s, edges=tuple(_lane_edges(scene)),
                stop_quads=quads, things=tuple(things))


def render(scene: Scene, camera: dict = SIMLINGO_CAMERA) -> np.ndarray:
    """(H, W, 3) uint8 BGR frame of the scene, as the front camera would deliver it (before the crop)."""
    rng = np.random.default_rng(scene.seed + 7919)  # appearance: the lead car's colour, then the sensor noise
    return draw(scene_view(scene, rng), camera, rng)


def draw(view: View, camera: dict = SIMLINGO_CAMERA, rng: np.random.Generator | None = None) -> np.ndarray:
    """(H, W, 3) uint8 BGR frame of a View; `rng` draws the sensor noise (default: from view.seed)."""
    rng = np.random.default_rng(view.seed + 7919) if rng is None else rng
    w, h = camera["width"], camera["height"]
    lk = view.looks
    img = np.empty((h, w, 3), np.uint8)
    sky = (np.array(lk.sky) * (1.0 - 0.25 * np.linspace(0.0, 1.0, h // 2)[:, None])).astype(np.uint8)  # (h/2, 3)
    # a row's colours repeated across by OpenCV: numpy's broadcast of 3 bytes over a row copies them one by one,
    # 4x slower for the same pixels, and the training pool renders 14,000 frames
    img[: h // 2] = cv2.repeat(sky[:, None, :], 1, w)  # (h/2, W, 3)
    img[h // 2 :] = cv2.repeat(np.array(lk.grass, np.uint8)[None, None, :], 1, w)  # (1, W, 3), broadcast down
    c, n, edges = view.centre, view.normal, view.edges
    left, right = _pixels(c + edges[0] * n, camera), _pixels(c + edges[-1] * n, camera)
    a = lk.asphalt
    if len(left) and len(right):
        cv2.fillPoly(img, [np.vstack([left, right[::-1]])], (a, a, a + 5), cv2.LINE_AA)
    for edge in (left, right):
        cv2.polylines(img, [edge], False, lk.marking, 3, cv2.LINE_AA)
    dash = (view.arc % 9.0) < 3.0  # 3 m dashes, 6 m gaps
    for off in edges[1:-1]:
        pts = c + off * n
        ahead = pts[:, 0] - camera["mount_x_m"] > MIN_DEPTH_M  # the points project() keeps
        px, keep = _pixels(pts, camera), dash[ahead]
        pieces = np.flatnonzero(keep[:-1] & keep[1:])  # segments i -> i + 1 inside a dash
        # one call for every segment (each its own 2-point polyline), drawn in the same order as a line each
        cv2.polylines(img, list(np.stack([px[pieces], px[pieces + 1]], axis=1)), False, lk.marking, 2, cv2.LINE_AA)
    for quad in view.stop_quads:
        cv2.fillPoly(img, [_pixels(quad, camera)], (245, 245, 245), cv2.LINE_AA)
    for thing in view.things:
        _thing(img, thing, camera)
    if lk.noise > 0:  # sensor noise in 4 x 4 pixel grains: per-pixel noise would vanish in the tile resize
        grain = rng.normal(0.0, lk.noise, (h // 4, w // 4, 3)).astype(np.float32)
        grain = cv2.resize(grain, (w, h), interpolation=cv2.INTER_NEAREST)
        img = cv2.add(img, grain, dtype=cv2.CV_8U)
    return img


# label_map's classes: what the plan must react to, by pixel; an object's class is its side of the ego lane
LABELS = ("background", "object left", "object right", "lead car", "stop line")


def label_map(scene: Scene, camera: dict = SIMLINGO_CAMERA) -> np.ndarray:
    """(H, W) uint8 index into LABELS of the element each pixel of render(scene) shows, the road and sky
    being background: the same drawing calls, each on a blank canvas, composited in render's order."""
    h, w = camera["height"], camera["width"]
    out = np.zeros((h, w), np.uint8)
    canvas = np.zeros((h, w, 3), np.uint8)

    def paint(draw, label: int) -> None:
        canvas[:] = 0
        draw(canvas)
        # grey > 0 leaves out only the faintest anti-aliased rim; several times faster than any() over colour
        out[cv2.cvtColor(canvas, cv2.COLOR_BGR2GRAY) > 0] = label

    if scene.stop_line is not None:
        paint(lambda c: cv2.fillPoly(c, [_pixels(_stop_quad(scene), camera)], (245, 245, 245), cv2.LINE_AA),
              LABELS.index("stop line"))
    for _, obj in _far_to_near(scene):
        if obj is None:  # the car's colour does not matter here
            paint(lambda c: _car(c, _ground(scene, scene.lead[0]), CAR_COLORS[0], camera), LABELS.index("lead car"))
        else:
            side = "object left" if obj.offset < 0 else "object right"
            paint(lambda c, o=obj: _object(c, o.kind, _ground(scene, o.s, o.offset), OBJECT_COLORS[o.color], camera),
                  LABELS.index(side))
    return out


def road_frame(curvature: float, width: int = SIMLINGO_CAMERA["width"], height: int = SIMLINGO_CAMERA["height"]) -> np.ndarray:
    """A plain two-lane road seen from the front camera, lane centre y(x) = curvature * x^2 (y right): a
    fixed frame for tests, benchmarks, the profiler and the bridge (the demo plans on scenes instead)."""
    img = np.zeros((height, width, 3), np.uint8)
    sky = np.linspace(235, 170, height // 2)[:, None]
    img[: height // 2] = np.stack([sky + 10, sky, sky - 40], axis=-1).clip(0, 255).astype(np.uint8)
    img[height // 2 :] = (60, 120, 70)
    x = np.linspace(0.5, 80, 200)

    def line(offset: float) -> np.ndarray:
        return project(np.stack([x, curvature * x**2 + offset], axis=1), SIMLINGO_CAMERA, width, height)

    left, right = line(-5.25), line(1.75)
    cv2.fillPoly(img, [np.vstack([left, right[::-1]]).round().astype(np.int32)], (90, 90, 90))
    for edge in (left, right):
        cv2.polylines(img, [edge.round().astype(np.int32)], False, (235, 235, 235), 3, cv2.LINE_AA)
    mid = line(-1.75).round().astype(np.int32)
    for a, b in zip(mid[:-1:8], mid[4::8], strict=False):  # dashed lane divider
        cv2.line(img, tuple(int(v) for v in a), tuple(int(v) for v in b), (235, 235, 235), 2, cv2.LINE_AA)
    return img
