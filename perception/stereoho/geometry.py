"""Geometry shared by training and inference: the wrist-frame grids, the crops and the cell projection.

Conventions (see ``core.types``): the T-SDF and latent grids are cubes of side ``cube_m``
centred on the wrist origin, indexed ``[i, j, k] = [x, y, z]`` in C order, voxel centres at
``(i + 0.5) * cube_m / n - cube_m / 2``. Pixel centres are at integer coordinates (OpenCV).

A crop is a square box of the source image resampled to ``crop_px`` pixels; ``A_crop`` (3x3) maps
source pixel coordinates to crop pixel coordinates, so a point projected into the full image lands
in the crop at ``A_crop @ [u, v, 1]`` (the crop transform every projection accounts for).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import CameraCalibration, Mat4
from perception.geometry_utils import T_cam_frame, project_points

# ImageNet statistics of the RGB channels (the backbone's pre-training).
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
# Per-cell geometric channels appended to the image features: wrist-frame xyz / (cube / 2),
# camera depth relative to the wrist / (cube / 2), inside-the-crop flag.
GEOM_CHANNELS = 5


def grid_axis(cube_m: float, n: int) -> NDArray[np.float32]:
    """The n voxel-centre coordinates along one axis of the cube (m)."""
    return ((np.arange(n, dtype=np.float64) + 0.5) * cube_m / n - cube_m / 2).astype(np.float32)


def grid_points(cube_m: float, n: int) -> NDArray[np.float32]:
    """(n^3, 3) voxel centres of the wrist-frame cube, C order over (x, y, z) indices."""
    a = grid_axis(cube_m, n)
    gx, gy, gz = np.meshgrid(a, a, a, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)


@dataclass(frozen=True)
class Crop:
    """A square crop: source box with top-left corner ``x0, y0`` and side ``side_px``, output ``out_px``.

    ``x0, y0`` are in source pixel coordinates (pixel centres at integers, so pixel 0 spans -0.5..0.5).
    """

    x0: float
    y0: float
    side_px: float
    out_px: int

    @property
    def scale(self) -> float:
        return self.out_px / self.side_px

    @property
    def A(self) -> NDArray[np.float64]:
        """Source pixel -> crop pixel (pixel centres at integers on both sides)."""
        s = self.scale
        return np.array([[s, 0.0, -s * self.x0 - 0.5], [0.0, s, -s * self.y0 - 0.5], [0.0, 0.0, 1.0]])


def crop_box(hand_mask: NDArray[np.bool_], object_mask: NDArray[np.bool_], *, pad: float, out_px: int) -> Crop | None:
    """The square box around the hand-or-object mask, its longer side times ``pad``; None if empty.

    The box may reach outside the image (the outside reads as zeros, like the masked background).
    """
    union = (hand_mask | object_mask).astype(np.uint8)
    x, y, w, h = cv2.boundingRect(union)
    if w == 0 or h == 0:
        return None
    side = max(w, h) * pad
    cx, cy = x - 0.5 + w / 2.0, y - 0.5 + h / 2.0  # the box centre (pixel x spans x - 0.5 .. x + 0.5)
    return Crop(x0=cx - side / 2, y0=cy - side / 2, side_px=float(side), out_px=int(out_px))


def make_crop(image_rgb: NDArray[np.uint8], hand_mask: NDArray[np.bool_], object_mask: NDArray[np.bool_],
              crop: Crop) -> NDArray[np.float32]:
    """(4, out, out) float32: ImageNet-normalised RGB, zero outside hand-or-object, then the object mask."""
    A = crop.A[:2]
    n = crop.out_px
    flags = cv2.INTER_LINEAR if crop.scale >= 1 else cv2.INTER_AREA
    if flags == cv2.INTER_AREA:  # warpAffine has no area filter: pre-shrink, then warp the rest
        f = crop.scale
        small = cv2.resize(image_rgb, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        # Coordinates of the shrunk image: u_s = f * (u + 0.5) - 0.5.
        S = np.array([[1.0 / f, 0.0, 0.5 / f - 0.5], [0.0, 1.0 / f, 0.5 / f - 0.5], [0.0, 0.0, 1.0]])
        rgb = cv2.warpAffine(small, (crop.A @ S)[:2], (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    else:
        rgb = cv2.warpAffine(image_rgb, A, (n, n), flags=flags, borderMode=cv2.BORDER_CONSTANT)
    masks = np.stack([hand_mask, object_mask], axis=-1).astype(np.uint8) * 255
    m = cv2.warpAffine(masks, A, (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    hand_c = m[..., 0] >= 128
    obj_c = m[..., 1] >= 128
    fg = (hand_c | obj_c).astype(np.float32)
    x = (rgb.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    x *= fg[..., None]
    out = np.empty((4, n, n), dtype=np.float32)
    out[:3] = x.transpose(2, 0, 1)
    out[3] = obj_c
    return out


def cell_geometry(calib: CameraCalibration, T_base_wrist: Mat4, crop: Crop, cells_wrist: NDArray[np.float32],
                  cube_m: float) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Where each latent cell centre lands in the crop, and its geometric channels.

    Returns ``uv`` (N, 2) crop pixels (lens distortion included through ``project_points``) and
    ``geom`` (N, GEOM_CHANNELS) float32.
    """
    T = T_cam_frame(calib, T_base_wrist)
    uv, in_front = project_points(calib, T, cells_wrist)
    uvh = np.concatenate([uv.astype(np.float64), np.ones((uv.shape[0], 1))], axis=1) @ crop.A.T
    uv_crop = uvh[:, :2].astype(np.float32)
    uv_crop[~in_front] = -1e4  # samples nothing (outside the crop)
    half = cube_m / 2.0
    z_cells = cells_wrist.astype(np.float64) @ T[2, :3] + T[2, 3]
    inside = in_front & np.all((uv_crop >= -0.5) & (uv_crop <= crop.out_px - 0.5), axis=1)
    geom = np.empty((cells_wrist.shape[0], GEOM_CHANNELS), dtype=np.float32)
    geom[:, :3] = cells_wrist / half
    geom[:, 3] = (z_cells - T[2, 3]) / half
    geom[:, 4] = inside
    return uv_crop, geom
