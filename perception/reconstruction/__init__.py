"""Hand and object reconstruction in the wrist frame: backends, shared post-processing, tracking."""

from perception.reconstruction.base import (
    ReconstructionInputError,
    ReconstructionResult,
    Reconstructor,
    ViewInput,
    gather_views,
    views_and_wrist,
    wrist_pose,
)
from perception.reconstruction.factory import BackendUnavailableError, make_reconstructor
from perception.reconstruction.postprocess import finish, mask_quality, remove_mask_outliers
from perception.reconstruction.tracker import ReconstructionTracker, with_wrist_pose

__all__ = [
    "BackendUnavailableError",
    "ReconstructionInputError",
    "ReconstructionResult",
    "ReconstructionTracker",
    "Reconstructor",
    "ViewInput",
    "finish",
    "gather_views",
    "make_reconstructor",
    "mask_quality",
    "remove_mask_outliers",
    "views_and_wrist",
    "with_wrist_pose",
    "wrist_pose",
]
