"""The front camera: SimLingo's camera, its pinhole projection, and how its frames become tiles.

Camera model (the bundle's `image.camera`): a level pinhole camera with horizontal field of view `fov_deg`
over the full frame width W, focal length f = (W / 2) / tan(fov / 2), principal point at the frame centre,
mounted `mount_z_m` above the ground and `mount_x_m` along x from the ego origin. A point (x, y, z) of the
ego frame (x forward, y right, z up) at depth d = x - mount_x projects to
    u = W / 2 + f * y / d,      v = H / 2 + f * (mount_z - z) / d.
The frame is the one given to the engine, before the bottom crop. The overlay draws plans with this
model and the synthetic world (linkvla.sim) draws its scenes with it, so the two agree by construction.
"""

from __future__ import annotations

import math

import numpy as np

# SimLingo's front camera (docs/facts.md, "SimLingo conventions"): 1024 x 512, 110 deg horizontal FOV, the
# bottom rows cropped to 359 (the bonnet and the road just in front of it carry nothing the planner needs);
# mounted as in SimLingo / TransFuser++ (camera_pos [-1.5, 0, 2.0], level): 1.5 m behind the ego origin, 2 m up.
# Export writes it into every bundle.
SIMLINGO_CAMERA = {"width": 1024, "height": 512, "fov_deg": 110.0, "crop_rows": 359, "mount_x_m": -1.5, "mount_z_m": 2.0}

# InternVL's tile normalisation (ImageNet statistics, RGB), docs/facts.md
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

MIN_DEPTH_M = 0.5  # points nearer the camera plane than this are not drawn


def crop_fraction(camera: dict) -> float:
    """Share of the rows, from the top, that the planner sees (359 / 512 for SimLingo's camera)."""
    return camera["crop_rows"] / camera["height"]


def focal_length(camera: dict, width: int) -> float:
    """f in pixels for a frame `width` pixels wide."""
    return (width / 2) / math.tan(math.radians(camera["fov_deg"]) / 2)


def project(points: np.ndarray, camera: dict, width: int, height: int, z: float = 0.0) -> np.ndarray:
    """(N, 2) points (x, y) in metres at height z -> (M, 2) pixel coordinates of those in front of the camera."""
    f = focal_length(camera, width)
    d = points[:, 0] - camera["mount_x_m"]
    ahead = d > MIN_DEPTH_M
    u = width / 2 + f * points[ahead, 1] / d[ahead]
    v = height / 2 + f * (camera["mount_z_m"] - z) / d[ahead]
    return np.stack([u, v], axis=1)


def upright_box(ground: np.ndarray, width_m: float, height_m: float, camera: dict,
                min_depth: float = 1.0) -> tuple[int, int, int, int] | None:
    """Pixel box (left, top, right, bottom) of an upright rectangle facing the camera, standing on the ground
    point (x, y), in the camera's own frame size; None when it is nearer than min_depth."""
    if ground[0] - camera["mount_x_m"] < min_depth:
        return None
    w, h = camera["width"], camera["height"]
    half = focal_length(camera, w) * width_m / 2 / (ground[0] - camera["mount_x_m"])
    ((u, bottom),) = project(np.array([ground], float), camera, w, h)
    ((_, top),) = project(np.array([ground], float), camera, w, h, z=height_m)
    return int(u - half), int(top), int(u + half), int(bottom)
