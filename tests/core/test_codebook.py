import math

import numpy as np
import pytest
from linkvla.runtime import ActionCodebook, coarse_trajectory


@pytest.mark.parametrize("k, shape, n", [(5.0, (56, 101), 5656), (10.0, (63, 115), 7245)])
def test_token_counts_match_the_paper(k, shape, n):
    cb = ActionCodebook(k=k)
    assert cb.shape == shape
    assert len(cb) == n


@pytest.mark.parametrize("k", [5.0, 10.0])
def test_decode_then_encode_is_identity_on_every_index(k):
    cb = ActionCodebook(k=k)
    idx = np.arange(len(cb))
    np.testing.assert_array_equal(cb.encode(cb.decode(idx)), idx)


def test_ego_origin_decodes_exactly_to_zero():
    cb = ActionCodebook()
    origin = cb.encode(np.zeros((1, 2)))
    # x bin 0 is row 0; y bin 0 is column 50 of -50..50
    assert origin.tolist() == [50]
    assert cb.decode(origin).tolist() == [[0.0, 0.0]]


def test_golden_cell_by_hand():
    cb = ActionCodebook()
    # x = 10: ln(1 + 50) = 3.932 -> bin 39, centre (e^3.9 - 1) / 5; y = -2: -ln(11) = -2.398 -> bin -24
    idx = cb.encode(np.array([[10.0, -2.0]]))
    assert idx.tolist() == [39 * 101 + (50 - 24)]
    np.testing.assert_allclose(cb.decode(idx)[0], [math.expm1(3.9) / 5, -math.expm1(2.4) / 5], rtol=1e-12)


@pytest.mark.parametrize("k", [5.0, 10.0])
def test_round_trip_error_within_half_the_local_cell(k, rng):
    cb = ActionCodebook(k=k)
    pts = np.stack([rng.uniform(0, 50, 20000), rng.uniform(-30, 30, 20000)], axis=1)
    centres = cb.decode(cb.encode(pts))
    err = np.abs(pts - centres)
    # the cell is step wide in log space; in metres its local width step (1 + k|z|) / k grows away from
    # the origin, so the bound uses the width at whichever of point and centre lies farther out
    far = np.maximum(np.abs(pts), np.abs(centres))
    assert (err <= 0.5 * cb.cell_width(far) + 1e-12).all()
    # and it is a real bound, not a loose one: somewhere the error reaches most of it
    assert (err / (0.5 * cb.cell_width(far))).max() > 0.9


def test_resolution_is_finest_near_the_ego_vehicle():
    cb = ActionCodebook()
    centres = cb.decode(np.arange(cb.shape[0]) * cb.shape[1] + 50)[:, 0]  # the x bins on the centre line
    gaps = np.diff(centres)
    assert gaps[0] < 0.03 and gaps[-1] > 2.0
    assert (np.diff(gaps) > 0).all()


def test_points_off_the_grid_clamp_to_the_border_and_are_reported():
    cb = ActionCodebook()
    pts = np.array([[60.0, 0.0], [-1.0, 0.0], [10.0, 45.0], [10.0, 0.0]])
    res = cb.encode(pts, report=True)
    assert res.clamped.tolist() == [True, True, True, False]
    assert res.n_clamped == 3
    np.testing.assert_array_equal(res.indices[:3], cb.encode(np.array([[50.0, 0.0], [0.0, 0.0], [10.0, 30.0]])))


def test_bad_input_says_what_was_expected():
    cb = ActionCodebook()
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        cb.encode(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        cb.encode(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match=r"\[0, 5656\)"):
        cb.decode(np.array([5656]))
    with pytest.raises(ValueError, match="k must be > 0"):
        ActionCodebook(k=0)


def test_grid_coords_are_x_major():
    cb = ActionCodebook()
    np.testing.assert_array_equal(cb.grid_coords(np.array([0, 100, 101, 5655])), [[0, 0], [0, 100], [1, 0], [55, 100]])


@pytest.mark.parametrize("index", [50, 39 * 101 + 26, 0, 5655])
def test_soft_label_sums_to_one_peaks_at_truth_and_vanishes_beyond_radius(index):
    cb = ActionCodebook()
    q = cb.soft_label(index)
    assert q.shape == (len(cb),)
    assert math.isclose(q.sum(), 1.0, rel_tol=1e-12)
    assert q.argmax() == index
    d = np.linalg.norm(cb.grid_coords() - cb.grid_coords(np.array([index])), axis=1)
    assert (q[d > 10] == 0).all() and (q[d <= 10] > 0).all()
    # Gaussian with sigma 1.2 cells: a neighbour one cell away weighs exp(-1 / 2.88) of the peak
    neighbour = index + 1 if index % 101 < 100 else index - 1
    assert math.isclose(q[neighbour] / q[index], math.exp(-1 / (2 * 1.2**2)), rel_tol=1e-12)


def test_coarse_trajectory_interpolates_from_the_origin():
    w = coarse_trajectory(np.array([20.0, 4.0]), 4)
    np.testing.assert_allclose(w, [[5, 1], [10, 2], [15, 3], [20, 4]])
    np.testing.assert_allclose(coarse_trajectory(np.array([3.0, 3.0]), 2, start=np.array([1.0, 1.0])), [[2, 2], [3, 3]])
