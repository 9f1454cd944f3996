"""Camera frame -> normalised tiles for vision.onnx, with OpenCV and numpy only.

    1. bottom crop (SimLingo): keep the top crop_rows / height of the camera's rows (linkvla.core.camera)
    2. tile grid (InternVL's dynamic_preprocess, no thumbnail): among cols x rows grids with at most
       `tiles` tiles, the one whose aspect ratio is closest to the image's (ties: the larger grid when
       the image has more than half its pixels); a 1024 x 359 crop with 2 tiles gives 2 x 1
    3. one bicubic resize to (cols * S, rows * S) on float32, so nothing is rounded, then a reshape into
       tiles in row-major order (InternVL's crop order)
    4. RGB, scaled to [0, 1], ImageNet mean and std, channels first
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from linkvla.core.camera import SIMLINGO_CAMERA
from linkvla.core.camera import crop_fraction as kept_rows


class InputError(ValueError):
    """An input frame or array is not what the model takes; the message says what was expected."""


@dataclass(frozen=True)
class ImageSpec:
    tiles: int  # maximum tiles per frame
    tile_size: int  # S
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    crop_fraction: float = kept_rows(SIMLINGO_CAMERA)  # rows kept from the top

    @classmethod
    def from_bundle(cls, image: dict) -> "ImageSpec":
        return cls(tiles=image["tiles_per_frame"], tile_size=image["tile_size"], mean=tuple(image["mean"]),
                   std=tuple(image["std"]), crop_fraction=kept_rows(image["camera"]))


def tile_grid(width: int, height: int, max_tiles: int, tile_size: int) -> tuple[int, int]:
    """(cols, rows) of InternVL's find_closest_aspect_ratio over grids with 1..max_tiles tiles."""
    ratios = sorted({(c, r) for n in range(1, max_tiles + 1) for c in range(1, n + 1) for r in range(1, n + 1)
                     if c * r <= max_tiles}, key=lambda g: g[0] * g[1])
    aspect, area = width / height, width * height
    best, best_diff = (1, 1), float("inf")
    for cols, rows in ratios:
        diff = abs(aspect - cols / rows)
        if diff < best_diff:
            best, best_diff = (cols, rows), diff
        elif diff == best_diff and area > 0.5 * tile_size * tile_size * cols * rows:
            best = (cols, rows)
    return best


def load_image(path: str) -> np.ndarray:
    """An image file -> (H, W, 3) uint8 BGR, or InputError if OpenCV cannot decode it."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"cannot decode {path} as an image (expected a readable JPEG, PNG or other OpenCV format)")
    return img


def check_frame(image: np.ndarray) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise InputError(f"expected a numpy array (H, W, 3), got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 2 or image.shape[1] < 2:
        raise InputError(f"expected an image of shape (H, W, 3), got {image.shape}")
    if image.dtype != np.uint8:
        raise InputError(f"expected uint8 pixels 0..255, got dtype {image.dtype}; convert with (x * 255).astype(np.uint8)")
    return image


def crop_and_grid(height: int, width: int, spec: ImageSpec) -> tuple[int, int, int]:
    """(rows kept from the top, tile columns, tile rows) of a height x width frame: preprocess's geometry."""
    keep = max(1, round(height * spec.crop_fraction))
    cols, rows = tile_grid(width, keep, spec.tiles, spec.tile_size)
    return keep, cols, rows


def preprocess(image: np.ndarray, spec: ImageSpec, color: str = "bgr") -> np.ndarray:
    """(H, W, 3) uint8 frame -> (N, 3, S, S) float32 tiles."""
    if color not in ("bgr", "rgb"):
        raise InputError(f"color must be 'bgr' (OpenCV) or 'rgb', got {color!r}")
    img = check_frame(image)
    keep, cols, rows = crop_and_grid(img.shape[0], img.shape[1], spec)
    img = img[:keep]
    s = spec.tile_size
    if color == "bgr":
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)  # several times faster than a reversed-channel copy
    big = cv2.resize(img.astype(np.float32), (cols * s, rows * s), interpolation=cv2.INTER_CUBIC)
    tiles = big.reshape(rows, s, cols, s, 3).transpose(0, 2, 4, 1, 3)  # (rows, cols, 3, S, S), a view
    scale = (1.0 / (255.0 * np.asarray(spec.std, np.float32))).reshape(3, 1, 1)
    shift = (-np.asarray(spec.mean, np.float32) / np.asarray(spec.std, np.float32)).reshape(3, 1, 1)
    out = np.empty((rows * cols, 3, s, s), np.float32)
    np.multiply(tiles.reshape(rows * cols, 3, s, s), scale, out=out)  # (x / 255 - mean) / std as one multiply-add
    out += shift
    return out
