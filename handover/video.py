"""The run video: both camera views with the masks, the kept reconstruction, the chosen grasp and
the state drawn in, written as MP4 on the perception worker thread."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import CameraCalibration, HandoverTarget, StereoFrame, transform_points

log = logging.getLogger(__name__)

HAND_RGB = (255, 170, 60)
OBJECT_RGB = (60, 200, 255)
GRASP_RGB = (60, 255, 60)
MASK_ALPHA = 0.35
FINGER_LENGTH_M = 0.045  # drawn finger length of the 2F-85


def project(calib: CameraCalibration, points_base: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pixel coordinates (N, 2) of base-frame points; points behind the camera are dropped."""
    pts = np.asarray(points_base, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros((0, 2))
    cam = transform_points(calib.T_cam_base, pts)
    cam = cam[cam[:, 2] > 1e-3]
    if len(cam) == 0:
        return np.zeros((0, 2))
    px, _ = cv2.projectPoints(cam, np.zeros(3), np.zeros(3), calib.K, np.asarray(calib.dist, dtype=np.float64))
    return px.reshape(-1, 2)


def _tint(img: NDArray[np.uint8], mask: NDArray[np.bool_] | None, rgb: tuple[int, int, int]) -> None:
    if mask is None or mask.shape != img.shape[:2]:
        return
    img[mask] = (img[mask] * (1 - MASK_ALPHA) + np.asarray(rgb) * MASK_ALPHA).astype(np.uint8)


def draw_view(img: NDArray[np.uint8], calib: CameraCalibration, view: Any, target: HandoverTarget,
              object_points_base: NDArray[np.float64] | None) -> NDArray[np.uint8]:
    out = img.copy()
    if view is not None:
        _tint(out, view.hand_mask, HAND_RGB)
        _tint(out, view.object_mask, OBJECT_RGB)
    for pts, rgb in ((target.hand_points_base, HAND_RGB), (object_points_base, OBJECT_RGB)):
        if pts is not None:
            for u, v in project(calib, pts).astype(int):
                cv2.circle(out, (int(u), int(v)), 1, rgb, -1)
    if target.T_base_grasp is not None and target.width_m is not None:
        T = target.T_base_grasp
        x, z, c = T[:3, 0], T[:3, 2], T[:3, 3]
        half = target.width_m / 2
        tips = [c + x * half, c - x * half]
        bases = [p - z * FINGER_LENGTH_M for p in tips]
        px = project(calib, np.array(tips + bases))
        if len(px) == 4:
            p = px.astype(int)
            for a, b in ((0, 2), (1, 3), (2, 3)):
                cv2.line(out, tuple(p[a]), tuple(p[b]), GRASP_RGB, 2)
    return out


class VideoWriter:
    """Side-by-side views at the camera rate. ``write`` is called from the worker thread only."""

    def __init__(self, path: Path, fps: float, runtime: Any) -> None:
        self.path = path
        self.fps = fps
        self.runtime = runtime
        self._writer: Any = None
        self.frames = 0

    def write(self, frame: StereoFrame, target: HandoverTarget, state: str) -> None:
        perceiver = self.runtime.cell.perceiver
        obs = getattr(perceiver, "last_observation", None)
        tracker = getattr(perceiver, "tracker", None)
        kept = tracker.kept if tracker is not None else None
        obj_base = None
        if kept is not None and target.T_base_wrist is not None:
            obj_base = transform_points(target.T_base_wrist, kept.object_points_wrist)
        tiles = []
        for f, calib in zip(frame.frames, frame.calibrations):
            view = next((v for v in obs.views if v.camera == calib.name), None) if obs is not None else None
            tiles.append(draw_view(f.image, calib, view, target, obj_base))
        h = max(t.shape[0] for t in tiles)
        tiles = [cv2.copyMakeBorder(t, 0, h - t.shape[0], 0, 0, cv2.BORDER_CONSTANT) for t in tiles]
        img = np.ascontiguousarray(np.concatenate(tiles, axis=1))
        if target.T_base_grasp is None:
            status = f"no target: {target.reason}"
        else:
            status = "target" if target.valid else f"kept grasp ({target.reason})"
        label = f"{state}  frame {frame.index}  {status}"
        cv2.putText(img, label[:110], (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        if self._writer is None:
            import imageio.v2 as imageio

            self.path.parent.mkdir(parents=True, exist_ok=True)
            # Even sizes for H.264; macro_block_size 1 keeps the frame as drawn.
            self._writer = imageio.get_writer(self.path, fps=self.fps, codec="libx264", quality=7,
                                              macro_block_size=1, ffmpeg_log_level="error")
        if img.shape[0] % 2 or img.shape[1] % 2:
            img = img[: img.shape[0] // 2 * 2, : img.shape[1] // 2 * 2]
        self._writer.append_data(img)
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            log.info("video: %d frames in %s", self.frames, self.path)


def attach_video(runtime: Any, path: Path) -> VideoWriter:
    """Write the run's video to ``path`` (frames as the perception worker processes them)."""
    fps = min(v.fps for v in runtime.cfg.cameras.views)
    sim_fps = getattr(getattr(runtime.cfg, "sim", None), "camera_fps", None)
    writer = VideoWriter(path, sim_fps or fps, runtime)
    runtime.frame_hooks.append(writer.write)
    runtime.close_hooks.append(writer.close)
    return writer
