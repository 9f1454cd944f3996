"""Overlay pictures: the plan projected into the camera image (linkvla.core.camera), plus a bird's-eye inset."""

from __future__ import annotations

import math

import cv2
import numpy as np
from linkvla.core.camera import project

from .engine import Plan

PATH_BGR = (60, 200, 60)
SPEED_BGR = (0, 150, 255)


def _bev(plan: Plan, size: int = 220, range_m: float = 30.0) -> np.ndarray:
    """Bird's-eye inset: ego at the bottom centre, x up, y right, `range_m` metres to the top edge."""
    img = np.full((size, size, 3), 30, np.uint8)
    scale = (size - 20) / range_m

    def px(p: np.ndarray) -> np.ndarray:
        return np.stack([size / 2 + p[:, 1] * scale, size - 10 - p[:, 0] * scale], axis=1).round().astype(np.int32)

    for m in range(0, int(range_m) + 1, 10):
        y = int(size - 10 - m * scale)
        cv2.line(img, (0, y), (size, y), (70, 70, 70), 1)
        cv2.putText(img, f"{m} m", (4, y - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (150, 150, 150), 1, cv2.LINE_AA)
    cv2.polylines(img, [px(np.vstack([[0, 0], plan.path]))], False, PATH_BGR, 2, cv2.LINE_AA)
    for p in px(plan.speed):
        cv2.circle(img, tuple(int(c) for c in p), 3, SPEED_BGR, -1, cv2.LINE_AA)
    cv2.rectangle(img, (size // 2 - 4, size - 14), (size // 2 + 4, size - 4), (255, 255, 255), -1)
    return img


def draw(frame_bgr: np.ndarray, plan: Plan, camera: dict) -> np.ndarray:
    out = frame_bgr.copy()
    h, w = out.shape[:2]
    path = project(np.vstack([[0.5, 0.0], plan.path]), camera, w, h)
    if len(path) > 1:
        cv2.polylines(out, [path.round().astype(np.int32)], False, PATH_BGR, 3, cv2.LINE_AA)
    for p in project(plan.speed, camera, w, h):
        cv2.circle(out, (int(round(p[0])), int(round(p[1]))), 5, SPEED_BGR, -1, cv2.LINE_AA)
    inset = _bev(plan, size=min(220, h // 2, w // 3))
    out[: inset.shape[0], : inset.shape[1]] = inset
    c = plan.controls
    label = (f"{plan.plan.upper()}  v* {c.desired_speed:.1f} m/s  heading {math.degrees(c.heading):+.1f} deg  "
             f"{'valid' if plan.valid else 'INVALID: ' + plan.reason}")
    cv2.putText(out, label, (inset.shape[1] + 10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out
