"""The dry run: a recording through the real perception chain, the kinematic simulator as the arm.

Every stereo frame of the recording is processed (the runtime runs lossless: camera threads wait
for the chain), and the run ends cleanly at the end of the recording. Besides the usual records it
writes ``observations.jsonl`` (one line per stereo frame), ``hand.ply`` and ``object.ply`` (the best
reconstruction, base frame) and ``overlay.mp4`` (both views with masks, landmarks, projected points).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from control.config import SimGripperConfig, SimRobotConfig
from handover.config import HandoverConfig
from core.configbase import retype
from core.errors import InputError
from core.types import HandoverTarget, StereoFrame
from perception.config import RecordingCamerasConfig

log = logging.getLogger(__name__)

# Trials to run at most: the end of the recording ends the run long before.
DRY_RUN_MAX_TRIALS = 1000


def dry_run_config(cfg: HandoverConfig, recording: str) -> HandoverConfig:
    """The config with the recording as cameras, RGB perception and simulated robot and gripper."""
    if not Path(recording).exists():
        raise InputError(f"--recording {recording}: no such file or folder")
    # The views keep their names, sizes, rois and plates; a live camera's own keys are left out.
    return cfg.model_copy(update={
        "cameras": retype(cfg.cameras, RecordingCamerasConfig, recording=str(recording)),
        "perception": cfg.perception.model_copy(update={"type": "rgb"}),
        "robot": retype(cfg.robot, SimRobotConfig),
        "gripper": retype(cfg.gripper, SimGripperConfig),
        "run": cfg.run.model_copy(update={"trials": DRY_RUN_MAX_TRIALS}),
    })


class DryRunOutputs:
    """Frame hook and close hook of the runtime writing the dry run's extra files."""

    def __init__(self, runtime: Any, out_dir: Path, *, overlay_fps: float) -> None:
        from perception.dry_run import ObservationLog
        from perception.overlay import OverlayWriter

        self.runtime = runtime
        self.out_dir = out_dir
        self.log = ObservationLog(out_dir / "observations.jsonl")
        self.overlay = OverlayWriter(out_dir / "overlay.mp4", fps=overlay_fps)
        runtime.frame_hooks.append(self.on_frame)
        runtime.close_hooks.append(self.close)

    def on_frame(self, frame: StereoFrame, target: HandoverTarget, state: str) -> None:
        perceiver = self.runtime.cell.perceiver
        obs = perceiver.last_observation
        if obs is None:
            return
        self.log.write(obs)
        points = {}
        kept = perceiver.tracker.kept
        if kept is not None and obs.T_base_wrist is not None:
            from core.types import transform_points

            points = {"hand": transform_points(obs.T_base_wrist, kept.hand_points_wrist),
                      "object": transform_points(obs.T_base_wrist, kept.object_points_wrist)}
        self.overlay.write(frame, obs, points)

    def close(self) -> None:
        from perception.dry_run import write_ply

        self.log.close()
        self.overlay.close()
        kept = self.runtime.cell.perceiver.tracker.kept
        if kept is not None:
            write_ply(self.out_dir / "hand.ply", kept.hand_points_base)
            write_ply(self.out_dir / "object.ply", kept.object_points_base)
        self.runtime.records.extra["dry_run"] = {"observations": self.log.lines, "valid": self.log.valid,
                                                 "reconstruction_kept": kept is not None}
        log.info("dry run: %d stereo frames, %d valid; reconstruction %s", self.log.lines, self.log.valid,
                 "written" if kept is not None else "none")
