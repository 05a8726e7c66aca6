"""The robot cue: the gripper and the last wrist link, projected through a view's calibration.

From the measured tool pose (``T_base_tcp``, the robot's forward kinematics of its joint readings)
a box round the Robotiq 2F-85 and the wrist behind it (in the TCP frame: z the approach axis,
from ``-depth_m`` behind the fingertips to just beyond them; x, y half-widths covering the open
fingers) is projected into the image and filled: those pixels are never the held object.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import CameraCalibration, Mat4
from perception.triangulation import project_base_points

HALF_X_M = 0.065  # across the open fingers (85 mm stroke + pads)
HALF_Y_M = 0.05  # the gripper body's thickness
Z_MIN_M, Z_MAX_M = -0.25, 0.01  # from the wrist link behind the gripper to the fingertips


def gripper_mask(calib: CameraCalibration, T_base_tcp: Mat4, dilate_px: int = 4) -> NDArray[np.bool_]:
    """Boolean (height, width) mask of the gripper box's projection (empty if it is behind the camera)."""
    corners = np.array([[x, y, z, 1.0] for x, y, z in itertools.product((-HALF_X_M, HALF_X_M), (-HALF_Y_M, HALF_Y_M),
                                                                         (Z_MIN_M, Z_MAX_M))])
    pts = (np.asarray(T_base_tcp, dtype=np.float64) @ corners.T).T[:, :3]
    uv, in_front = project_base_points(calib, pts)
    out = np.zeros((calib.height, calib.width), np.uint8)
    if not np.all(in_front) or not np.all(np.isfinite(uv)):
        return out > 0
    uv = np.clip(uv, -4 * calib.width, 4 * calib.width)
    hull = cv2.convexHull(np.round(uv).astype(np.int32))
    # Filled and dilated in the hull's window only (a full-frame dilation cost more than the rest).
    pad = max(dilate_px, 0) + 1
    x0, y0 = (int(max(v, 0)) for v in hull.reshape(-1, 2).min(axis=0) - pad)
    x1, y1 = int(min(hull[..., 0].max() + pad + 1, calib.width)), int(min(hull[..., 1].max() + pad + 1, calib.height))
    if x1 <= x0 or y1 <= y0:
        return out > 0
    window = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillConvexPoly(window, hull - np.array([x0, y0], np.int32), 1)
    if dilate_px > 0:
        window = cv2.dilate(window, np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8))
    out[y0:y1, x0:x1] = window
    return out > 0
