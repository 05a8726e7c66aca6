"""The data that flows between the stages, named once and used everywhere.

Poses are 4x4 float64 homogeneous transforms named ``T_<to>_<from>``: ``T_base_cam`` maps points
in the camera frame to the robot base frame. All units are SI (m, rad, s). Timestamps ``t_s`` are
seconds on the process's monotonic clock (``time.monotonic``) unless a name says otherwise.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

Mat4 = NDArray[np.float64]
Points = NDArray[np.float64]  # (N, 3)
Image = NDArray[np.uint8]  # (H, W, 3) RGB
Mask = NDArray[np.bool_]  # (H, W)
Box = tuple[float, float, float, float]  # x0, y0, x1, y1 in pixels


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics and extrinsics of one camera.

    ``K`` is the 3x3 pinhole matrix, ``dist`` OpenCV distortion coefficients (5 or more),
    ``T_base_cam`` the camera pose in the robot base frame (from hand-eye calibration).
    """

    name: str
    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    width: int
    height: int
    T_base_cam: Mat4

    def __post_init__(self) -> None:
        if np.shape(self.K) != (3, 3):
            raise ValueError(f"camera {self.name!r}: K must be 3x3, got shape {np.shape(self.K)}")
        if np.size(self.dist) < 4:
            raise ValueError(f"camera {self.name!r}: dist needs at least 4 coefficients")
        if np.shape(self.T_base_cam) != (4, 4):
            raise ValueError(f"camera {self.name!r}: T_base_cam must be 4x4")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera {self.name!r}: size must be positive, got {self.width}x{self.height}")

    @property
    def T_cam_base(self) -> Mat4:
        return invert(self.T_base_cam)

    def projection(self) -> NDArray[np.float64]:
        """3x4 projection matrix K [R | t] from base-frame points to pixels (no distortion)."""
        return self.K @ self.T_cam_base[:3, :]


@dataclass(frozen=True)
class CameraFrame:
    """One image of one camera. ``t_s`` is the capture time (hardware time mapped to our clock)."""

    camera: str
    index: int
    t_s: float
    image: Image
    depth_m: NDArray[np.float32] | None = None
    # Simulator only: ground truth at the capture instant (masks, boxes, wrist pose), for the
    # ground-truth perception backend. Real cameras leave it None.
    truth: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class StereoFrame:
    """Synchronised images of all views (two for the D435i pair; any number from 1 is allowed)."""

    index: int
    t_s: float  # the mean capture time of the views
    frames: tuple[CameraFrame, ...]
    calibrations: tuple[CameraCalibration, ...]

    @property
    def skew_s(self) -> float:
        stamps = [f.t_s for f in self.frames]
        return max(stamps) - min(stamps) if stamps else 0.0


@dataclass(frozen=True)
class ViewObservation:
    """What one view sees of the hand and the object it holds. ``None`` where not found."""

    camera: str
    hand_box: Box | None = None
    object_box: Box | None = None
    hand_mask: Mask | None = None
    object_mask: Mask | None = None
    T_base_wrist: Mat4 | None = None
    landmarks_px: NDArray[np.float64] | None = None  # (21, 2) image landmarks
    handedness: str | None = None
    # This view's own (PnP) wrist distance from the triangulated one (m); None without both. A view
    # beyond perception.hand.max_wrist_disagreement_m has T_base_wrist None (reported, not used).
    wrist_disagreement_m: float | None = None

    @property
    def has_pair(self) -> bool:
        return self.hand_box is not None and self.object_box is not None


@dataclass(frozen=True)
class Observation:
    """All views of one stereo frame, plus the triangulation check of the object centroid."""

    frame_index: int
    t_s: float
    views: tuple[ViewObservation, ...]
    object_centroid_base: NDArray[np.float64] | None = None
    reprojection_px: tuple[float, ...] = ()
    valid: bool = False  # a hand-object pair in every view and the triangulation check passed
    T_base_wrist: Mat4 | None = None  # the fused wrist pose, when any view has one
    # Where T_base_wrist came from: "triangulated" (landmarks of two or more views), "pnp" (one
    # view's PnP: metres off in depth for a small hand, flagged), "" (none).
    wrist_source: str = ""


@dataclass(frozen=True)
class Reconstruction:
    """Hand and object point clouds, in the base frame and in the wrist frame."""

    t_s: float
    T_base_wrist: Mat4
    hand_points_wrist: Points
    object_points_wrist: Points
    quality: float  # the sum of the per-view, per-part convex-hull IoUs
    ious: dict[str, float] = field(default_factory=dict)  # "<camera>/<hand|object>" -> IoU
    backend: str = ""

    @property
    def hand_points_base(self) -> Points:
        return transform_points(self.T_base_wrist, self.hand_points_wrist)

    @property
    def object_points_base(self) -> Points:
        return transform_points(self.T_base_wrist, self.object_points_wrist)


@dataclass(frozen=True)
class GraspSet:
    """Candidate grasps after the hand-clearance filter, kept in the wrist frame.

    The grasp frame follows the usual parallel-gripper convention: z is the approach axis (from the
    palm towards the object), x the closing direction between the fingers.
    """

    t_s: float
    T_wrist_grasp: NDArray[np.float64]  # (N, 4, 4)
    scores: NDArray[np.float64]  # (N,)
    widths_m: NDArray[np.float64]  # (N,)
    rejected_by_hand: int = 0
    reason: str = ""  # why the set is empty, when it is

    def __len__(self) -> int:
        return int(self.scores.shape[0])


@dataclass(frozen=True)
class HandoverTarget:
    """What the state machine acts on: the selected grasp, its standoff pose and the hand.

    ``t_s`` is the capture time of the frame it came from, so its age is ``now - t_s``.
    ``valid`` is False when the frame had no hand-object pair in every view or the triangulation
    check failed, or when no grasp could be chosen. The grasp fields may still be set then (the kept
    grasps re-anchored on a fresh wrist pose); they are ``None`` when there is nothing to act on.
    ``centroid_checked`` says that ``object_centroid_base`` was triangulated from a pair that passed
    the check, whether or not a grasp came of it: the state machine sees a withdrawn or dropped
    object by it even after the object has left the workspace box.
    """

    t_s: float
    frame_index: int
    valid: bool
    reason: str = ""
    T_base_grasp: Mat4 | None = None
    T_base_standoff: Mat4 | None = None
    width_m: float | None = None
    T_base_wrist: Mat4 | None = None
    object_centroid_base: NDArray[np.float64] | None = None
    hand_points_base: Points | None = None
    object_points_base: Points | None = None  # the kept reconstruction, on the latest wrist pose
    v_base_mps: NDArray[np.float64] | None = None  # velocity of the grasp point, for a moving target
    quality: float | None = None
    centroid_checked: bool = False

    def age_s(self, now_s: float) -> float:
        return now_s - self.t_s


def invert(T: Mat4) -> Mat4:
    """Inverse of a rigid transform (no general matrix inverse)."""
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def transform_points(T: Mat4, points: Points) -> Points:
    """Apply a 4x4 transform to (N, 3) points."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return pts @ T[:3, :3].T + T[:3, 3]
