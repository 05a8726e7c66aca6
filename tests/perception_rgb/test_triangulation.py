from __future__ import annotations

import numpy as np
import pytest

from perception.triangulation import (mask_centroid, project_base_points, triangulate_centroid, triangulate_points,
                                      undistort_pixels)
from tests.perception_rgb.conftest import make_calib


def test_two_views_recover_points_with_distortion(stereo):
    X = np.array([[0.6, 0.02, 0.36], [0.55, -0.05, 0.30], [0.7, 0.1, 0.45]])
    px = np.stack([project_base_points(c, X)[0] for c in stereo])
    pts, err = triangulate_points(stereo, px)
    np.testing.assert_allclose(pts, X, atol=1e-6)
    assert np.all(err < 1e-4)


def test_three_views_dlt_and_missing_observations(stereo):
    views = [*stereo, make_calib("top", [0.4, 0.05, 1.4])]
    X = np.array([[0.6, 0.02, 0.36], [0.58, -0.03, 0.31]])
    px = np.stack([project_base_points(c, X)[0] for c in views])
    px[2, 1] = np.nan  # the top view misses the second point
    px[0, 0] = np.nan  # the left view misses the first
    pts, err = triangulate_points(views, px)
    np.testing.assert_allclose(pts, X, atol=1e-6)
    assert np.isnan(err[2, 1]) and np.isnan(err[0, 0])
    only_one = px.copy()
    only_one[1:, 0] = np.nan
    pts, _ = triangulate_points(views, only_one)
    assert np.all(np.isnan(pts[0]))


def test_undistort_roundtrip(stereo):
    c = stereo[0]
    X = np.array([[0.62, 0.05, 0.40]])
    uv, _ = project_base_points(c, X)
    ideal = undistort_pixels(c, uv)
    cam = c.T_cam_base[:3, :3] @ X[0] + c.T_cam_base[:3, 3]
    np.testing.assert_allclose(ideal[0], (c.K @ (cam / cam[2]))[:2], atol=1e-4)


def test_centroid_check_valid_and_invalid(stereo):
    X = np.array([0.6, 0.01, 0.34])
    uv = [project_base_points(c, X[None])[0][0] for c in stereo]
    point, reproj, valid = triangulate_centroid([(c, u) for c, u in zip(stereo, uv)], 5.0)
    assert valid and np.allclose(point, X, atol=1e-6) and max(reproj) < 1e-3
    # 20 px off the epipolar geometry in one view: the check fails, each view's error is reported.
    bad = [uv[0], uv[1] + np.array([0.0, 20.0])]
    res = triangulate_centroid([(c, u) for c, u in zip(stereo, bad)], 5.0)
    assert res.point_base is not None and not res.valid and max(res.reprojection_px) > 5.0
    # a missing view: no point, not valid
    res = triangulate_centroid([(stereo[0], uv[0]), (stereo[1], None)], 5.0)
    assert res.point_base is None and not res.valid and np.isinf(res.reprojection_px[1])


def test_centroid_from_masks(stereo):
    X = np.array([0.6, 0.0, 0.35])
    views = []
    for c in stereo:
        u, v = project_base_points(c, X[None])[0][0]
        m = np.zeros((c.height, c.width), bool)
        yy, xx = np.mgrid[: c.height, : c.width]
        m[(xx - u) ** 2 + (yy - v) ** 2 <= 30**2] = True
        views.append((c, m))
        cu, cv = mask_centroid(m)
        assert abs(cu - u) < 0.5 and abs(cv - v) < 0.5
    res = triangulate_centroid(views, 5.0)
    assert res.valid and np.linalg.norm(res.point_base - X) < 0.003
    with pytest.raises(ValueError, match="does not match"):
        triangulate_centroid([(stereo[0], np.zeros((10, 10), bool)), views[1]], 5.0)


def test_three_views_around_the_target(stereo):
    X = np.array([0.6, 0.0, 0.35])
    uv = [project_base_points(c, X[None])[0][0] for c in stereo]
    far = make_calib("far", [1.2, 0.0, 0.35])  # opposite the robot
    far_uv = project_base_points(far, X[None])[0][0]
    res = triangulate_centroid([(stereo[0], uv[0]), (stereo[1], uv[1]), (far, far_uv)], 5.0)
    assert res.valid


def test_point_behind_a_camera_is_invalid(stereo):
    left, right = stereo
    eye = left.T_base_cam[:3, 3]
    behind = eye - 0.2 * left.T_base_cam[:3, 2]  # 20 cm behind the left camera
    mirrored = eye + 0.2 * left.T_base_cam[:3, 2]  # the same ray in front of it: the same pixel
    uv_left = project_base_points(left, mirrored[None])[0][0]
    uv_right = project_base_points(right, behind[None])[0][0]
    res = triangulate_centroid([(left, uv_left), (right, uv_right)], 5.0)
    assert not res.valid and np.isinf(res.reprojection_px[0])
