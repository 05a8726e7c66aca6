"""The paper's Chamfer distance (sum of squared nearest distances, both ways) on known point sets, in cm^2."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.stereoho.metrics import chamfer_cm2, resample


def test_one_point_each_one_centimetre_apart() -> None:
    a = np.array([[0.0, 0.0, 0.0]])
    b = np.array([[0.01, 0.0, 0.0]])
    assert chamfer_cm2(a, b) == pytest.approx(2.0)  # 1 cm^2 each way
    assert chamfer_cm2(a, b, "mean") == pytest.approx(2.0)


def test_asymmetric_sets_sum_and_mean() -> None:
    gt = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]])
    pred = np.array([[0.0, 0.0, 0.0]])
    # gt -> pred: 0 + 4 cm^2; pred -> gt: 0.
    assert chamfer_cm2(gt, pred) == pytest.approx(4.0)
    assert chamfer_cm2(gt, pred, "mean") == pytest.approx(2.0)
    assert chamfer_cm2(pred, gt) == pytest.approx(4.0)  # symmetric


def test_identical_sets_and_empty_sets() -> None:
    pts = np.random.default_rng(0).uniform(-0.1, 0.1, (100, 3))
    assert chamfer_cm2(pts, pts) == 0.0
    assert math.isinf(chamfer_cm2(pts, np.empty((0, 3))))
    with pytest.raises(ValueError):
        chamfer_cm2(pts, pts, "max")


def test_shifted_grid_and_resampling() -> None:
    g = np.stack(np.meshgrid(*[np.arange(5) * 0.01] * 3, indexing="ij"), -1).reshape(-1, 3)
    shifted = g + [0.002, 0.0, 0.0]  # every nearest neighbour is 2 mm away: 0.04 cm^2 per point
    assert chamfer_cm2(g, shifted) == pytest.approx(2 * 125 * 0.04)
    assert chamfer_cm2(g, shifted, "mean") == pytest.approx(0.08)
    rng = np.random.default_rng(0)
    assert resample(g, 50, rng).shape == (50, 3) and resample(g, 500, rng).shape == (500, 3)
