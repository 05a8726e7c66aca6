"""The reconstruction interface: a stereo frame and its observation in, hand and object clouds out.

Every backend (visual hull, depth, StereoHO later) implements ``Reconstructor.reconstruct`` and uses
``gather_views`` to check its input and ``postprocess.finish`` to filter and score its clouds, so
the checks and the quality measure are the same for all of them.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from core.types import CameraCalibration, Mask, Mat4, Observation, Reconstruction, StereoFrame
from perception.geometry_utils import is_rigid

logger = logging.getLogger(__name__)


class ReconstructionInputError(ValueError):
    """The frame and the observation do not fit together (a configuration or wiring fault).

    Raised for a mask or depth image whose size differs from its camera's calibration, or a view
    with no calibration. A frame that merely has nothing to reconstruct gives an empty
    ``ReconstructionResult`` with a reason instead.
    """


@dataclass(frozen=True)
class ReconstructionResult:
    """A reconstruction, or ``None`` with a one-sentence ``reason`` saying why there is none."""

    reconstruction: Reconstruction | None
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.reconstruction is not None

    @staticmethod
    def empty(reason: str) -> "ReconstructionResult":
        logger.debug("no reconstruction: %s", reason)
        return ReconstructionResult(None, reason)


@dataclass(frozen=True)
class ViewInput:
    """One view, checked: its calibration, both masks (calibration-sized) and the aligned depth."""

    calib: CameraCalibration
    hand_mask: Mask
    object_mask: Mask
    depth_m: NDArray[np.float32] | None = None

    @property
    def camera(self) -> str:
        return self.calib.name


class Reconstructor(ABC):
    """Reconstructs hand and object point clouds in the wrist frame from masks of any number of views.

    ``reconstruct`` blocks for the computation (tens of ms on a CPU for the built-in backends) and
    never returns a reconstruction that failed its checks. Implementations are not thread-safe: use
    one per perception worker.
    """

    name: str = ""

    @abstractmethod
    def reconstruct(self, frame: StereoFrame, obs: Observation) -> ReconstructionResult:
        """Reconstruct from ``frame`` (calibrations, depth) and ``obs`` (masks, wrist pose).

        Returns an empty result with a reason when there is nothing to reconstruct (no views, a
        missing or empty mask, no valid wrist pose, too few points). Raises
        ``ReconstructionInputError`` when a mask or depth image does not match its calibration.
        """


def _check_image(camera: str, what: str, image: NDArray, calib: CameraCalibration) -> None:
    expected = (calib.height, calib.width)
    if tuple(image.shape[:2]) != expected or image.ndim != 2:
        raise ReconstructionInputError(
            f"camera {camera!r}: {what} has shape {tuple(image.shape)}, expected {expected} "
            f"(the calibration's height x width)"
        )


def gather_views(frame: StereoFrame, obs: Observation) -> tuple[list[ViewInput], str]:
    """Pair every observed view with its calibration and depth; ``([], reason)`` when unusable.

    Views are matched by camera name. Every view of ``obs`` must have both masks, each with at
    least one pixel: carving with a view that lost the hand would give a hull unbounded along that
    view's rays, which the quality measure cannot detect. Raises ``ReconstructionInputError`` for a
    view without calibration or an image of the wrong size.
    """
    if not obs.views:
        return [], "the observation has no views"
    calibs = {c.name: c for c in frame.calibrations}
    depths = {f.camera: f.depth_m for f in frame.frames}
    views: list[ViewInput] = []
    for view in obs.views:
        calib = calibs.get(view.camera)
        if calib is None:
            raise ReconstructionInputError(
                f"view {view.camera!r} has no calibration in the stereo frame (cameras: {sorted(calibs)})"
            )
        for what, mask in (("hand mask", view.hand_mask), ("object mask", view.object_mask)):
            if mask is None:
                return [], f"camera {view.camera!r}: no {what}"
            _check_image(view.camera, what, np.asarray(mask), calib)
            if not np.any(mask):
                return [], f"camera {view.camera!r}: empty {what}"
        depth = depths.get(view.camera)
        if depth is not None:
            _check_image(view.camera, "depth image", np.asarray(depth), calib)
        views.append(
            ViewInput(
                calib=calib,
                hand_mask=np.ascontiguousarray(view.hand_mask, dtype=bool),
                object_mask=np.ascontiguousarray(view.object_mask, dtype=bool),
                depth_m=None if depth is None else np.asarray(depth, dtype=np.float32),
            )
        )
    return views, ""


def views_and_wrist(frame: StereoFrame, obs: Observation) -> tuple[list[ViewInput], Mat4 | None, str]:
    """What every backend starts from: ``gather_views`` and ``wrist_pose``, with the reason of the
    first that fails (``([], None, why)`` without usable views, ``(views, None, why)`` without a
    valid wrist pose). Raises as ``gather_views`` does."""
    views, reason = gather_views(frame, obs)
    if not views:
        return [], None, reason
    T_base_wrist, reason = wrist_pose(obs)
    return views, T_base_wrist, reason


def wrist_pose(obs: Observation) -> tuple[Mat4 | None, str]:
    """The fused wrist pose of ``obs``, else the first view's; ``(None, reason)`` when none is valid."""
    candidates = [obs.T_base_wrist] + [v.T_base_wrist for v in obs.views]
    seen_invalid = False
    for T in candidates:
        if T is None:
            continue
        if is_rigid(T):
            return np.asarray(T, dtype=np.float64), ""
        seen_invalid = True
    if seen_invalid:
        return None, "the wrist pose is not a finite rigid transform"
    return None, "no wrist pose in the observation"
