import numpy as np
import pytest
import torch
import torch.nn.functional as F
from linkvla.runtime.preprocess import ImageSpec, InputError, check_frame, preprocess, tile_grid

SPEC = ImageSpec(tiles=2, tile_size=448, mean=(0.485, 0.456, 0.406), std=(0.229, 0.224, 0.225))


def _reference(bgr: np.ndarray, spec: ImageSpec) -> np.ndarray:
    """The same steps written plainly with torch: crop, RGB, bicubic (a = -0.75, as OpenCV), tiles, normalise."""
    keep = round(bgr.shape[0] * spec.crop_fraction)
    rgb = torch.from_numpy(bgr[:keep, :, ::-1].copy()).float().permute(2, 0, 1)[None] / 255.0  # (1, 3, h, w)
    cols, rows = tile_grid(rgb.shape[3], rgb.shape[2], spec.tiles, spec.tile_size)
    s = spec.tile_size
    big = F.interpolate(rgb, size=(rows * s, cols * s), mode="bicubic", align_corners=False)[0]
    tiles = [big[:, r * s:(r + 1) * s, c * s:(c + 1) * s] for r in range(rows) for c in range(cols)]
    mean, std = torch.tensor(spec.mean).view(3, 1, 1), torch.tensor(spec.std).view(3, 1, 1)
    return torch.stack([(t - mean) / std for t in tiles]).numpy()


@pytest.mark.parametrize("shape", [(512, 1024), (480, 640), (300, 1400)])
def test_preprocess_matches_a_plain_reference_within_one_level(shape, rng):
    bgr = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    got, want = preprocess(bgr, SPEC), _reference(bgr, SPEC)
    assert got.shape == want.shape and got.dtype == np.float32
    std = np.asarray(SPEC.std).reshape(1, 3, 1, 1)
    assert np.abs((got - want) * std).max() <= 1 / 255  # compared in [0, 1] pixel units


def test_simlingo_camera_gives_two_tiles_side_by_side():
    assert tile_grid(1024, 359, 2, 448) == (2, 1)
    assert tile_grid(448, 448, 2, 448) == (1, 1)
    assert tile_grid(400, 900, 2, 448) == (1, 2)
    assert tile_grid(1024, 359, 1, 448) == (1, 1)


def test_rgb_input_gives_the_same_tiles_as_bgr(rng):
    bgr = rng.integers(0, 256, (256, 512, 3), dtype=np.uint8)
    np.testing.assert_array_equal(preprocess(bgr, SPEC), preprocess(np.ascontiguousarray(bgr[..., ::-1]), SPEC, color="rgb"))


def test_tiles_are_in_row_major_order():
    img = np.zeros((512, 1024, 3), np.uint8)
    img[:, 512:] = 255  # right half white
    tiles = preprocess(img, SPEC)
    assert tiles[0].mean() < 0 < tiles[1].mean()


@pytest.mark.parametrize("bad, message", [
    (np.zeros((10, 10), np.uint8), r"shape \(H, W, 3\)"),
    (np.zeros((10, 10, 4), np.uint8), r"shape \(H, W, 3\)"),
    (np.zeros((10, 10, 3), np.float32), "uint8"),
    ([[1, 2, 3]], "numpy array"),
])
def test_wrong_frames_raise_input_error(bad, message):
    with pytest.raises(InputError, match=message):
        check_frame(bad)
