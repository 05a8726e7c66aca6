"""The live view (``--viz``): images, masks, clouds, grasps and the arm streamed to rerun.

rerun-sdk is an optional extra (``pip install -e ".[viz]"``, which ``make test`` installs), imported
only here. It is pinned to the minor version the tests run against (``SUPPORTED``): rerun
changes its logging API between minor versions (``set_time_seconds`` went in 0.23-0.24,
``Transform3D(axis_length=)`` moved to ``TransformAxes3D``) and a viewer reads only files of its
own version. ``LiveView(spawn=True)`` opens the viewer; ``LiveView(save="run.rrd")`` writes a file
to open later with ``rerun run.rrd``.

Entities: ``world/<camera>`` (pose), ``world/<camera>/image`` (pinhole, image, ``masks``,
``landmarks``), ``world/object_centroid``, ``world/wrist``, ``world/hand``, ``world/object``,
``world/grasp``, ``world/tcp``; every frame on the ``capture`` timeline (seconds).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from core.errors import NotAvailableError
from core.types import Mat4, Observation, StereoFrame


# The rerun-sdk versions this module is tested with (pyproject's viz extra says the same).
SUPPORTED = ((0, 46), (0, 47))
INSTALL = 'pip install -e ".[viz]" (rerun-sdk 0.46)'


def import_rerun() -> Any:
    """The rerun module, or ``NotAvailableError`` naming the install line (missing or another version)."""
    try:
        import rerun as rr
    except ImportError:
        raise NotAvailableError(f"--viz needs the rerun viewer, which is not installed: {INSTALL}") from None
    version = tuple(int(x) for x in str(getattr(rr, "__version__", "0.0")).split(".")[:2] if x.isdigit())
    if not SUPPORTED[0] <= version < SUPPORTED[1]:
        raise NotAvailableError(f"--viz needs rerun-sdk 0.46, found {getattr(rr, '__version__', '?')}: {INSTALL}")
    return rr


class LiveView:
    def __init__(self, *, spawn: bool = True, save: str | Path | None = None, app_id: str = "handover") -> None:
        rr = import_rerun()
        self.rr = rr
        try:
            rr.init(app_id, spawn=spawn and save is None)
        except RuntimeError as exc:  # the SDK is there but its viewer executable is not
            raise NotAvailableError("--viz needs the rerun viewer, which the rerun-sdk install could not start "
                                    f"({str(exc).splitlines()[0]}): install the viewer (pip install rerun-sdk "
                                    "brings it on most platforms), or write the view to a file with --viz-save "
                                    "FILE.rrd") from None
        if save is not None:
            rr.save(str(save))

    def log_frame(self, frame: StereoFrame, obs: Observation | None = None) -> None:
        rr = self.rr
        rr.set_time("capture", duration=frame.t_s)
        for i, (f, calib) in enumerate(zip(frame.frames, frame.calibrations)):
            base = f"world/{calib.name}"
            T = calib.T_base_cam
            rr.log(base, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            rr.log(f"{base}/image", rr.Pinhole(image_from_camera=calib.K, width=calib.width, height=calib.height))
            rr.log(f"{base}/image", rr.Image(f.image))
            if obs is not None and i < len(obs.views):
                v = obs.views[i]
                seg = np.zeros(f.image.shape[:2], np.uint8)
                if v.hand_mask is not None:
                    seg[v.hand_mask] = 1
                if v.object_mask is not None:
                    seg[v.object_mask] = 2
                rr.log(f"{base}/image/masks", rr.SegmentationImage(seg))
                if v.landmarks_px is not None:
                    rr.log(f"{base}/image/landmarks", rr.Points2D(v.landmarks_px, radii=2))
        if obs is not None and obs.object_centroid_base is not None:
            rr.log("world/object_centroid", rr.Points3D(obs.object_centroid_base.reshape(1, 3), radii=0.01))
        if obs is not None and obs.T_base_wrist is not None:
            self.log_pose("world/wrist", obs.T_base_wrist)

    def close(self) -> None:
        """Flush and close the stream: an .rrd gets its footer (a file without one reads as truncated)."""
        self.rr.disconnect()

    def log_points(self, path: str, points_base: NDArray[np.floating], colour: tuple[int, int, int] = (200, 200, 200)) -> None:
        self.rr.log(path, self.rr.Points3D(np.asarray(points_base).reshape(-1, 3), colors=[colour], radii=0.003))

    def log_pose(self, path: str, T: Mat4) -> None:
        self.rr.log(path, self.rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), self.rr.TransformAxes3D(0.05))
