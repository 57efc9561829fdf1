"""Eqs. 16-24 (SM-AT), Eq. 25 (translation), Eq. 32 (correlation) against hand-checked values."""
import math

import numpy as np
import pytest

from workers.bench.correlation import rank_difference, correlation_table
from workers.stages.fit import centred_iou, eq25_translation, project_boxes
from workers.stages.retrieve import affine_scale, rank_at, rotation_error, s_at


def test_eq19_scale():
    # S = sqrt((a1^2 + a4^2) / 2): a1 = 3, a4 = 4 -> sqrt(12.5) = 3.5355
    A = np.array([[3.0, 0.0, 7.0], [0.0, 4.0, -2.0]])
    assert affine_scale(A) == pytest.approx(math.sqrt(12.5))


def test_eq20_22_rotation_error():
    # pure scale: A_normal = I, E = 0
    assert rotation_error(np.array([[2.0, 0, 5], [0, 2.0, 1]])) == pytest.approx(0.0)
    # A_sim = [[1, 0.5], [-0.5, 1]]: S = 1, E = [[0, .5], [-.5, 0]] -> e_rot = 1.0
    assert rotation_error(np.array([[1.0, 0.5, 0], [-0.5, 1.0, 0]])) == pytest.approx(1.0)
    # A_sim = [[2, 0], [0, 1]]: S = sqrt(2.5) = 1.5811; E = [[2/S - 1, 0], [0, 1/S - 1]]
    # = [[0.26491, 0], [0, -0.36754]] -> e_rot = 0.63246
    assert rotation_error(np.array([[2.0, 0, 0], [0, 1.0, 0]])) == pytest.approx(0.632456, abs=1e-5)


def test_eq23_s_at():
    assert s_at(0.0) == pytest.approx(1.0)
    # e_rot = 1: sigmoid(1) = 0.7310586 -> 1 - 2 * 0.2310586 = 0.5378828
    assert s_at(1.0) == pytest.approx(0.5378828, abs=1e-6)
    assert s_at(50.0) == pytest.approx(0.0, abs=1e-12)
    assert s_at(float("inf")) == 0.0


def test_eq24_rank_at():
    A = np.array([[1.0, 0.5, 0], [-0.5, 1.0, 0]])  # e_rot = 1
    assert rank_at(A, 20) == pytest.approx(20 * 0.5378828, abs=1e-5)
    assert rank_at(np.array([[1.5, 0, 0], [0, 1.5, 0]]), 7) == pytest.approx(7.0)


def test_eq25_translation():
    # tz = 2, u = 740, v = 200, c = (640, 360), f = 800: tx = 2 * 100 / 800 = 0.25, ty = 2 * -160 / 800 = -0.4
    assert eq25_translation(2.0, 740, 200, 640, 360, 800) == pytest.approx([0.25, -0.4, 2.0])


def test_fit_grid_helpers():
    hull = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.25, 0.25) for z in (-0.1, 0.1)])
    boxes = project_boxes(hull, np.eye(3), np.array([100.0]), np.array([2.0]))
    # nearest face z = -0.1 at depth 1.9: x extent = 100 * 0.5 / 1.9 = 26.3158
    assert boxes[0] == pytest.approx([-26.3158, -13.1579, 26.3158, 13.1579], abs=1e-3)
    # centred IoU: 4 x 2 box vs 2 x 2 box -> inter 4, union 8 -> 0.5
    assert centred_iou(np.array([[0, 0, 4, 2]], float), 2, 2)[0] == pytest.approx(0.5)


def test_eq32_rank_difference():
    # s_corr = r_conventional - r_proposed: true model 4th with the baseline pose, 1st with ours -> +3
    assert rank_difference(4, 1) == 3
    table = correlation_table([("Better", 4, 1), ("Better", 2, 1), ("Worse", 1, 3), ("Same or similar", 2, 2)])
    assert table["Better"] == {"n": 2, "mean_s_corr": 2.0}
    assert table["Worse"] == {"n": 1, "mean_s_corr": -2.0}
    assert table["Same or similar"] == {"n": 1, "mean_s_corr": 0.0}
