"""Overlays of the views side by side: masks, landmarks, boxes and projected 3-D points.

Per view: the hand mask tinted green, the object mask red, the hand skeleton, the hand box (green)
and object box (red), the triangulated object centroid projected (yellow cross; the observed mask
centroid is a white dot), the wrist frame's axes (x red, y green, z blue, 5 cm) and any extra base-
frame points (e.g. the reconstruction or the grasp) projected as small dots. ``OverlayWriter``
writes them as an MP4 (fragmented: a run cut short still plays) or a folder of PNGs.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import CameraCalibration, Observation, StereoFrame
from perception.hands.base import FINGER_CHAINS
from perception.triangulation import mask_centroid, project_base_points

POINT_COLOURS = [(0, 255, 255), (255, 0, 255), (255, 160, 0), (0, 160, 255)]


def _tint(img: NDArray[np.uint8], mask: NDArray[np.bool_] | None, colour: tuple[int, int, int], alpha: float = 0.45) -> None:
    if mask is None or not np.any(mask):
        return
    img[mask] = (img[mask] * (1 - alpha) + np.asarray(colour) * alpha).astype(np.uint8)


def _project(calib: CameraCalibration, pts: NDArray[np.floating]) -> NDArray[np.float64]:
    uv, front = project_base_points(calib, pts)
    return uv[front]


def draw_view(image: NDArray[np.uint8], calib: CameraCalibration, obs: Observation, index: int,
              points_base: Mapping[str, NDArray[np.floating]] | None = None) -> NDArray[np.uint8]:
    """One view's overlay (RGB, the image's size)."""
    img = image.copy()
    v = obs.views[index]
    _tint(img, v.hand_mask, (0, 255, 0))
    _tint(img, v.object_mask, (255, 0, 0))
    s = max(1, int(round(max(img.shape[:2]) / 640)))
    if v.landmarks_px is not None:
        lm = np.round(v.landmarks_px).astype(int)
        for chain in FINGER_CHAINS:
            pts = [0] + list(chain)
            for a, b in zip(pts[:-1], pts[1:]):
                cv2.line(img, tuple(lm[a]), tuple(lm[b]), (255, 255, 255), s, cv2.LINE_AA)
        for p in lm:
            cv2.circle(img, tuple(p), 2 * s, (0, 128, 255), -1, cv2.LINE_AA)
    for box, colour in ((v.hand_box, (0, 255, 0)), (v.object_box, (255, 0, 0))):
        if box is not None:
            x0, y0, x1, y1 = (int(round(c)) for c in box)
            cv2.rectangle(img, (x0, y0), (x1, y1), colour, s)
    for k, (name, pts) in enumerate((points_base or {}).items()):
        for u, w in _project(calib, pts):
            if 0 <= u < img.shape[1] and 0 <= w < img.shape[0]:
                cv2.circle(img, (int(u), int(w)), s, POINT_COLOURS[k % len(POINT_COLOURS)], -1)
    if v.object_mask is not None:
        c = mask_centroid(v.object_mask)
        if c is not None:
            cv2.circle(img, (int(round(c[0])), int(round(c[1]))), 3 * s, (255, 255, 255), -1)
    if obs.object_centroid_base is not None:
        uv = _project(calib, obs.object_centroid_base.reshape(1, 3))
        if len(uv):
            cv2.drawMarker(img, (int(round(uv[0, 0])), int(round(uv[0, 1]))), (255, 255, 0), cv2.MARKER_CROSS,
                           14 * s, 2 * s)
    T = obs.T_base_wrist if obs.T_base_wrist is not None else v.T_base_wrist
    if T is not None:
        axes = T[:3, 3] + np.vstack([np.zeros(3), 0.05 * T[:3, :3].T])
        uv, front = project_base_points(calib, axes)
        if np.all(front):
            o = tuple(int(x) for x in np.round(uv[0]))
            for k, colour in enumerate(((255, 0, 0), (0, 255, 0), (0, 0, 255))):
                cv2.line(img, o, tuple(int(x) for x in np.round(uv[k + 1])), colour, 2 * s, cv2.LINE_AA)
    label = f"{calib.name} #{obs.frame_index} {'VALID' if obs.valid else 'invalid'}"
    if index < len(obs.reprojection_px):
        label += f" reproj {obs.reprojection_px[index]:.1f}px"
    cv2.putText(img, label, (8, 24 * s), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * s, (255, 255, 0), max(1, s), cv2.LINE_AA)
    return img


def compose(frame: StereoFrame, obs: Observation, points_base: Mapping[str, NDArray[np.floating]] | None = None,
            scale: float = 0.5) -> NDArray[np.uint8]:
    """Every view's overlay side by side, resized by ``scale`` (RGB)."""
    tiles = []
    for i, (f, calib) in enumerate(zip(frame.frames, frame.calibrations)):
        img = draw_view(f.image, calib, obs, i, points_base)
        if scale != 1.0:
            img = cv2.resize(img, (max(2, int(img.shape[1] * scale)) // 2 * 2, max(2, int(img.shape[0] * scale)) // 2 * 2),
                             interpolation=cv2.INTER_AREA)
        tiles.append(img)
    h = max(t.shape[0] for t in tiles)
    tiles = [np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0))) for t in tiles]
    return np.ascontiguousarray(np.hstack(tiles))


class OverlayWriter:
    """Writes composed overlays: ``<path>`` as an MP4 (``fmt="mp4"``) or PNGs in folder ``<path>``."""

    def __init__(self, path: str | Path, *, fmt: str = "mp4", fps: float = 15.0, scale: float = 0.5) -> None:
        if fmt not in ("mp4", "png"):
            raise ValueError(f"overlay format {fmt!r}: use mp4 or png")
        self.path = Path(path)
        self.fmt, self.fps, self.scale = fmt, fps, scale
        self.frames = 0
        self._writer: Any = None
        self._size: tuple[int, int] | None = None
        if fmt == "png":
            self.path.mkdir(parents=True, exist_ok=True)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, frame: StereoFrame, obs: Observation,
              points_base: Mapping[str, NDArray[np.floating]] | None = None) -> NDArray[np.uint8]:
        img = compose(frame, obs, points_base, self.scale)
        if self.fmt == "png":
            cv2.imwrite(str(self.path / f"{obs.frame_index:06d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        else:
            if self._writer is None:
                import imageio.v2 as iio

                self._size = (img.shape[1], img.shape[0])
                self._writer = iio.get_writer(str(self.path), format="FFMPEG", fps=self.fps, codec="libx264",
                                              quality=7, macro_block_size=2, pixelformat="yuv420p",
                                              output_params=["-movflags", "frag_keyframe+empty_moov"])
            if (img.shape[1], img.shape[0]) != self._size:
                img = cv2.resize(img, self._size)
            self._writer.append_data(img)
        self.frames += 1
        return img

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
