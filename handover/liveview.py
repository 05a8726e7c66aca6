"""The live view of a run (``handover run --viz``): each processed frame streamed to rerun."""

from __future__ import annotations

from typing import Any

from core.types import HandoverTarget, StereoFrame


def attach_live_view(runtime: Any, *, save: str | None = None) -> None:
    """Stream each processed frame (images, masks), the clouds, the grasp and the arm to rerun.

    Raises ``NotAvailableError`` (exit 2) with the install line when rerun is not installed.
    """
    from perception.viz import LiveView

    view = LiveView(spawn=save is None, save=save)

    def hook(frame: StereoFrame, target: HandoverTarget, state: str) -> None:
        view.log_frame(frame, getattr(runtime.cell.perceiver, "last_observation", None))
        if target.hand_points_base is not None:
            view.log_points("world/hand", target.hand_points_base, (255, 170, 60))
        if target.object_points_base is not None:
            view.log_points("world/object", target.object_points_base, (60, 200, 255))
        if target.T_base_grasp is not None:
            view.log_pose("world/grasp", target.T_base_grasp)
        view.log_pose("world/tcp", runtime.cell.arm.state().T_base_tcp)

    runtime.frame_hooks.append(hook)
    runtime.close_hooks.append(view.close)  # the .rrd footer: without it the file reads as truncated
