"""The perception chain after the cameras: observe -> reconstruct -> keep best -> grasps -> select.

One ``ChainPerceiver`` runs on the perception worker thread. Grasps are planned in the wrist frame
only when the kept reconstruction changes, and re-anchored on the latest wrist pose every frame
(T_base_grasp = T_base_wrist T_wrist_grasp), so the selected grasp follows the hand between
reconstructions. The result is stamped with the frame's capture time and carries the grasp
point's velocity from the recent wrist poses (``perception.wrist_track``). With
``perception.reconstruction.background`` the reconstruction runs on a thread of its own
(``perception/reconstruction/background.py``) and every frame still gets a target at once.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from core.types import GraspSet, HandoverTarget, Mat4, Observation, Reconstruction, StereoFrame, invert
from perception.grasps import AntipodalPlanner, GraspSelector
from perception.observer import Observer
from perception.config import PerceptionConfig
from perception.pipeline import Perceiver
from perception.reconstruction import ReconstructionTracker, Reconstructor, make_reconstructor
from perception.reconstruction.background import BackgroundReconstruction
from perception.wrist_track import WristTrack

log = logging.getLogger(__name__)


class _Workspace(Protocol):
    @property
    def min_m(self) -> Sequence[float]: ...
    @property
    def max_m(self) -> Sequence[float]: ...


class _Safety(Protocol):
    @property
    def workspace(self) -> _Workspace: ...


class _Task(Protocol):
    @property
    def standoff_m(self) -> float: ...


class ChainSettings(Protocol):
    """What ``ChainPerceiver.from_config`` reads of the root config (``handover.config.HandoverConfig``,
    which perception, a floor below, does not import)."""

    @property
    def perception(self) -> PerceptionConfig: ...
    @property
    def safety(self) -> _Safety: ...
    @property
    def task(self) -> _Task: ...


@dataclass
class ChainStats:
    frames: int = 0
    valid_observations: int = 0
    reconstructions_kept: int = 0
    plans: int = 0
    targets: int = 0


class ChainPerceiver(Perceiver):
    """Observer + reconstruction + keep-best tracking + antipodal grasps + nearest-grasp selection."""

    def __init__(self, observer: Observer, reconstructor: Reconstructor, tracker: ReconstructionTracker,
                 planner: AntipodalPlanner, selector: GraspSelector, *, background: bool = False) -> None:
        self.observer = observer
        self.reconstructor = reconstructor
        # Looked up at each call, so a wrapper set on ``reconstructor`` later (the sim's scorer) is used.
        self.background = BackgroundReconstruction(lambda f, o: self.reconstructor.reconstruct(f, o)) \
            if background else None
        self.tracker = tracker
        self.planner = planner
        self.selector = selector
        self.stats = ChainStats()
        self._planned_for: Reconstruction | None = None
        self._grasps: GraspSet | None = None
        self._hand_room_m: NDArray[np.float64] | None = None  # per grasp of _grasps (planner.hand_room_m)
        self._last_choice: tuple[Mat4, float, float] | None = None
        self.last_observation: Observation | None = None
        # The grasp moves with the wrist: its velocity comes from the wrist poses (config: grasps).
        self.wrist_track = WristTrack(planner.cfg.velocity_window_s, planner.cfg.velocity_max_mps)

    @classmethod
    def from_config(cls, cfg: ChainSettings, observer: Observer,
                    reachable: Callable[[Mat4], bool] | None = None) -> "ChainPerceiver":
        p = cfg.perception
        selector = GraspSelector(p.grasps, reachable=reachable, workspace_min_m=cfg.safety.workspace.min_m,
                                 workspace_max_m=cfg.safety.workspace.max_m, standoff_m=cfg.task.standoff_m)
        return cls(observer, make_reconstructor(p.reconstruction), ReconstructionTracker.from_config(p.reconstruction),
                   AntipodalPlanner(p.grasps), selector, background=p.reconstruction.background)

    def reset(self) -> None:
        self.observer.reset()
        if self.background is not None:
            self.background.reset()
        self.tracker.reset()
        self.selector.reset()
        self._planned_for = None
        self._grasps = None
        self._hand_room_m = None
        self._last_choice = None
        self.wrist_track.reset()

    def _invalid(self, frame: StereoFrame, reason: str, obs: Observation | None = None) -> HandoverTarget:
        # Nothing to act on, but where the hand is still counts for the arm's hand zone: the kept
        # hand on the latest wrist pose whenever a view sees the wrist.
        hand = None
        kept = self.tracker.kept
        if obs is not None and obs.T_base_wrist is not None and kept is not None:
            R, t = obs.T_base_wrist[:3, :3], obs.T_base_wrist[:3, 3]
            hand = kept.hand_points_wrist @ R.T + t
        return HandoverTarget(t_s=frame.t_s, frame_index=frame.index, valid=False, reason=reason,
                              T_base_wrist=obs.T_base_wrist if obs else None,
                              object_centroid_base=obs.object_centroid_base if obs else None,
                              centroid_checked=bool(obs is not None and obs.valid), hand_points_base=hand)

    def _reconstruct(self, frame: StereoFrame, obs: Observation) -> Reconstruction | None:
        """Offer a valid observation to the reconstruction (in line, or to the background thread and
        the finished result of an earlier frame to the tracker); returns the kept reconstruction."""
        if self.background is None:
            return self.tracker.update(self.reconstructor.reconstruct(frame, obs)) if obs.valid else self.tracker.kept
        done = self.background.take()
        if done is not None:
            self.tracker.update(done)
        if obs.valid:
            self.background.offer(frame, obs)
        return self.tracker.kept

    def process(self, frame: StereoFrame, T_base_tcp: Mat4) -> HandoverTarget:
        """One frame. Only a valid observation (a pair in every view, triangulation passed) may
        update the reconstruction; any frame with a wrist pose re-anchors the kept grasps, so the
        target follows the hand even while an approaching gripper hides part of the object. Such a
        target carries ``valid=False`` and its reason, which the state machine's 10 s rule counts."""
        self.stats.frames += 1
        set_robot_pose = getattr(self.observer, "set_robot_pose", None)
        if set_robot_pose is not None:  # the robot cue: its gripper is never the held object
            set_robot_pose(T_base_tcp)
        obs = self.observer.observe(frame)
        self.last_observation = obs
        why = ""
        if not obs.valid:
            why = "triangulation check failed" if obs.object_centroid_base is not None else "no hand-object pair in every view"
            if obs.reprojection_px:
                why += " (reprojection " + ", ".join(f"{e:.1f}" for e in obs.reprojection_px) + " px)"
        else:
            self.stats.valid_observations += 1
        if obs.T_base_wrist is None:
            return self._invalid(frame, why or "no wrist pose", obs)
        self.wrist_track.add(frame.t_s, obs.T_base_wrist)
        kept = self._reconstruct(frame, obs)
        if kept is None:
            return self._invalid(frame, why or "no reconstruction kept yet", obs)
        if kept is not self._planned_for:
            self.stats.reconstructions_kept += 1
            hint_base = np.asarray(obs.object_centroid_base if obs.object_centroid_base is not None
                                   else obs.T_base_wrist[:3, 3], dtype=np.float64).copy()
            hint_base[2] = 0.0  # approach horizontally, from the robot towards the object
            n = float(np.linalg.norm(hint_base))
            hint_wrist = invert(obs.T_base_wrist)[:3, :3] @ (hint_base / n) if n > 1e-6 else None
            plan = self.planner.plan(kept.object_points_wrist, kept.hand_points_wrist,
                                     approach_hint_wrist=hint_wrist, t_s=kept.t_s)
            reused = len(plan) == 0 and self._grasps is not None and len(self._grasps) > 0
            if reused and self._grasps is not None:
                # A better-scoring reconstruction that leaves no grasp: keep those of the previous
                # plan that are still clear of the new hand, so one bloated hand hull does not
                # leave the arm with nothing while the person waits.
                prev = self._grasps
                clear = self.planner.hand_clear(prev.T_wrist_grasp, kept.hand_points_wrist)
                plan = GraspSet(t_s=prev.t_s, T_wrist_grasp=prev.T_wrist_grasp[clear], scores=prev.scores[clear],
                                widths_m=prev.widths_m[clear], rejected_by_hand=int((~clear).sum()),
                                reason="" if clear.any() else plan.reason)
            if self._last_choice is not None and len(plan) > 0 and not reused:
                # The grasp chosen last stays a candidate while it is clear of the new hand, so a
                # fresh sample does not make the choice jump (the selector's hysteresis keeps it
                # unless a new grasp is better by hysteresis_m).
                T_last, width_last, score_last = self._last_choice
                if bool(self.planner.hand_clear(T_last[None], kept.hand_points_wrist)[0]):
                    plan = GraspSet(t_s=plan.t_s, T_wrist_grasp=np.concatenate([plan.T_wrist_grasp, T_last[None]]),
                                    scores=np.append(plan.scores, score_last), widths_m=np.append(plan.widths_m, width_last),
                                    rejected_by_hand=plan.rejected_by_hand, reason=plan.reason)
            self._grasps = plan
            # Wrist frame, like the grasps: it changes only with the plan, not with every frame.
            self._hand_room_m = self.planner.hand_room_m(plan.T_wrist_grasp, kept.hand_points_wrist)
            self._planned_for = kept
            self.stats.plans += 1
        grasps = self._grasps
        if grasps is None or len(grasps) == 0:
            return self._invalid(frame, why or f"no grasp clear of the hand ({grasps.reason if grasps is not None else 'not planned'})",
                                 obs)
        # The grasps live in the wrist frame of the kept reconstruction; anchor them on the latest wrist.
        sel = self.selector.select(grasps, obs.T_base_wrist, T_base_tcp, self._hand_room_m)
        if sel.choice is None:
            return self._invalid(frame, why or sel.reason, obs)
        c = sel.choice
        self._last_choice = (c.T_wrist_grasp, c.width_m, c.score)
        self.stats.targets += 1
        R, t = obs.T_base_wrist[:3, :3], obs.T_base_wrist[:3, 3]
        return HandoverTarget(
            t_s=frame.t_s, frame_index=frame.index, valid=obs.valid, reason=why, T_base_grasp=c.T_base_grasp,
            T_base_standoff=c.T_base_standoff, width_m=c.width_m, T_base_wrist=obs.T_base_wrist,
            object_centroid_base=obs.object_centroid_base, hand_points_base=kept.hand_points_wrist @ R.T + t,
            object_points_base=kept.object_points_wrist @ R.T + t, quality=kept.quality,
            centroid_checked=obs.valid, v_base_mps=self.wrist_track.velocity_mps(c.T_wrist_grasp[:3, 3]),
        )
