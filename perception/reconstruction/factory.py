"""Choose the reconstruction backend by ``perception.reconstruction.type``."""

from __future__ import annotations

import logging

from perception.config import ReconstructionConfig
from perception.reconstruction.base import Reconstructor

logger = logging.getLogger(__name__)


class BackendUnavailableError(NotImplementedError):
    """The configured backend exists in the schema but is not implemented in this build."""


def make_reconstructor(cfg: ReconstructionConfig) -> Reconstructor:
    """A reconstructor for ``cfg.type``. Builds its voxel grid (~10 ms) or, for ``stereoho``, loads
    the checkpoint ``cfg.weights`` (raises ``perception.stereoho.CheckpointError``, an ``InputError``,
    for a missing or unfitting checkpoint).

    Raises ``ValueError`` for an unknown type.
    """
    if cfg.type == "visual_hull":
        from perception.reconstruction.visual_hull import VisualHullReconstructor

        return VisualHullReconstructor(cfg)
    if cfg.type == "depth":
        from perception.reconstruction.depth import DepthReconstructor

        return DepthReconstructor(cfg)
    if cfg.type == "stereoho":
        from perception.reconstruction.stereoho import StereoHOReconstructor

        return StereoHOReconstructor(cfg)
    raise ValueError(f"perception.reconstruction.type: unknown backend {cfg.type!r} (allowed: visual_hull, depth, stereoho)")
