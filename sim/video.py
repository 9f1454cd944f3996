"""Videos of closed-loop routes: the camera frame each plan was made from (half size, as drive() records it),
the plan drawn on it with the camera model (which scales with the frame), and a
bird's-eye inset of the driven path against the route. MP4 (OpenCV's mp4v) or an animated GIF.

    write_video(path, world, trace)      the trace must be recorded (drive(..., record=True))
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from linkvla.core.camera import SIMLINGO_CAMERA, project

from .drive import Trace
from .world import World

INSET = 220  # px, the bird's-eye square
INSET_M = 70.0  # m across the inset


def plan_overlay(frame: np.ndarray, path: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """The frame with the path (green) and the speed waypoints (orange) projected by the camera model."""
    img = frame.copy()
    h, w = img.shape[:2]
    for pts, color, r in ((path, (60, 220, 60), 5), (speed, (0, 160, 255), 4)):
        for u, v in project(np.asarray(pts, float), SIMLINGO_CAMERA, w, h):
            cv2.circle(img, (int(u), int(v)), r, color, -1, cv2.LINE_AA)
    return img


def _inset(world: World, tr: Trace, k: int) -> np.ndarray:
    """Bird's-eye square around the ego at tick k: road edges, the route lane, the driven path, the ego."""
    img = np.full((INSET, INSET, 3), 40, np.uint8)
    x0, y0, yaw = tr.x[k], tr.y[k], tr.yaw[k]
    c, s = np.cos(yaw), np.sin(yaw)
    px = INSET / INSET_M

    def to_px(p: np.ndarray) -> np.ndarray:
        rel = p - (x0, y0)
        fwd, right = rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c
        return np.stack([INSET / 2 + right * px, INSET * 0.7 - fwd * px], axis=1).round().astype(np.int32)

    sk = tr.s[k]
    ss = np.linspace(max(0.0, sk - 30.0), sk + 60.0, 120)
    for off in world.route.edges():
        pts, _ = world.route.at(ss, off)
        cv2.polylines(img, [to_px(pts)], False, (200, 200, 200), 1, cv2.LINE_AA)
    lane, _ = world.route.at(ss, world.route.lane_centre(world.lane))
    cv2.polylines(img, [to_px(lane)], False, (90, 90, 160), 1, cv2.LINE_AA)
    driven = np.stack([tr.x[: k + 1], tr.y[: k + 1]], axis=1)
    cv2.polylines(img, [to_px(driven)], False, (60, 220, 60), 2, cv2.LINE_AA)
    cv2.rectangle(img, (INSET // 2 - 3, int(INSET * 0.7) - 7), (INSET // 2 + 3, int(INSET * 0.7) + 7), (255, 255, 255), -1)
    return img


def frames(world: World, tr: Trace, recorded: list | None = None) -> list[np.ndarray]:
    """One composed picture per recorded plan (those of `recorded`, a selection of tr.frames, when given)."""
    out = []
    ticks = np.asarray(tr.t)
    for t, frame, wp, said in tr.frames if recorded is None else recorded:
        k = int(min(np.searchsorted(ticks, t), len(ticks) - 1))
        img = plan_overlay(frame, wp.path, wp.speed)
        inset = _inset(world, tr, k)
        img[4:4 + INSET, -INSET - 4:-4] = inset
        text = f"t {t:5.1f} s  v {tr.v[k]:4.1f} m/s  route {100 * tr.s[k] / world.route.length:3.0f} %"
        cv2.putText(img, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        if said:
            cv2.putText(img, f'"{said}"', (8, 42), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        out.append(img)
    return out


def write_video(path: Path, world: World, tr: Trace, fps: float = 10.0, every: int = 1, width: int | None = None,
                seconds: float | None = None) -> Path:
    """An .mp4 or .gif of a recorded trace: every `every`-th plan, scaled to `width` px, the first `seconds`."""
    pics = frames(world, tr, [f for f in tr.frames if seconds is None or f[0] <= seconds][::every])
    if not pics:
        raise ValueError(f"write_video: the trace of route {world.seed} holds no recorded frames; drive it with record=True")
    if width is not None:
        pics = [cv2.resize(p, (width, p.shape[0] * width // p.shape[1]), interpolation=cv2.INTER_AREA) for p in pics]
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        anim = cv2.Animation()
        anim.frames, anim.durations = pics, [int(1000 * every / fps)] * len(pics)
        if not cv2.imwriteanimation(str(path), anim):
            raise OSError(f"write_video: OpenCV could not write {path}")
        return path
    h, w = pics[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps / every, (w, h))
    if not out.isOpened():
        raise OSError(f"write_video: OpenCV could not open {path} for mp4v")
    for p in pics:
        out.write(p)
    out.release()
    return path
