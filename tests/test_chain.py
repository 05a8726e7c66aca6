"""The perception chain after the observer, on a synthetic cup held by a hand box."""

from __future__ import annotations

import dataclasses

import numpy as np

from handover.config import HandoverConfig
from core.types import Observation, StereoFrame
from perception.chain import ChainPerceiver
from perception.observer import Observer
from tests.perception.synthetic import DEFAULT_T_BASE_WRIST, make_scene


class ReplayObserver(Observer):
    """Returns a prepared observation (the edge: what a detector would have said)."""

    def __init__(self, obs: Observation) -> None:
        self.obs = obs

    def observe(self, frame: StereoFrame) -> Observation:
        return self.obs


# The synthetic cup lies on an upturned palm: it can only be taken from above, so the approach
# cone is opened to 90 deg from the robot-side direction.
TOP = {"grasps": {"approach_max_angle_rad": 1.5708}}


def gripper_facing(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    T[:3, 3] = p - np.array([0.25, 0.0, 0.0])
    return T


def test_chain_gives_a_grasp_that_follows_the_wrist() -> None:
    scene = make_scene()
    obs = dataclasses.replace(scene.obs, object_centroid_base=scene.T_base_wrist[:3, 3])
    observer = ReplayObserver(obs)
    # Keep a reconstruction only when one beats it, so the second frame re-uses the first. In line,
    # so the first frame's reconstruction is this frame's.
    cfg = HandoverConfig.model_validate({"perception": {"reconstruction": {"keep_quality": 100.0, "background": False},
                                                        **TOP}})
    chain = ChainPerceiver.from_config(cfg, observer)
    tcp = gripper_facing(scene.T_base_wrist[:3, 3])
    tgt = chain.process(scene.frame, tcp)
    assert tgt.valid, tgt.reason
    assert tgt.t_s == scene.frame.t_s and tgt.width_m is not None and tgt.width_m <= 0.085
    back = tgt.T_base_grasp[:3, 3] - tgt.T_base_standoff[:3, 3]
    assert np.allclose(back, 0.15 * tgt.T_base_grasp[:3, 2])
    assert tgt.hand_points_base is not None and len(tgt.hand_points_base) > 0
    # The hand moves 5 cm: the same grasp, re-anchored on the new wrist pose, moves with it.
    moved = DEFAULT_T_BASE_WRIST.copy()
    moved[:3, 3] += [0.0, 0.05, 0.0]
    observer.obs = dataclasses.replace(obs, T_base_wrist=moved,
                                       views=tuple(dataclasses.replace(v, T_base_wrist=moved) for v in obs.views))
    plans = chain.stats.plans
    tgt2 = chain.process(scene.frame, tcp)
    assert tgt2.valid
    assert chain.stats.plans == plans  # the kept reconstruction did not change: no re-plan
    assert np.allclose(tgt2.T_base_grasp[:3, 3] - tgt.T_base_grasp[:3, 3], [0.0, 0.05, 0.0], atol=1e-9)


def test_invalid_observation_gives_an_invalid_target_with_a_reason() -> None:
    scene = make_scene()
    bad = dataclasses.replace(scene.obs, valid=False, object_centroid_base=np.zeros(3), reprojection_px=(9.0, 1.0))
    chain = ChainPerceiver.from_config(HandoverConfig(), ReplayObserver(bad))
    tgt = chain.process(scene.frame, np.eye(4))
    assert not tgt.valid and "triangulation" in tgt.reason and "9.0" in tgt.reason
    assert tgt.T_base_grasp is None


def test_a_new_reconstruction_without_grasps_keeps_the_old_grasps_clear_of_its_hand() -> None:
    scene = make_scene()
    obs = dataclasses.replace(scene.obs, object_centroid_base=scene.T_base_wrist[:3, 3])
    inline = {"perception": {"reconstruction": {"background": False}, **TOP}}  # each frame's own reconstruction
    chain = ChainPerceiver.from_config(HandoverConfig.model_validate(inline), ReplayObserver(obs))
    tcp = gripper_facing(scene.T_base_wrist[:3, 3])
    first = chain.process(scene.frame, tcp)
    assert first.valid and len(chain._grasps) > 0
    n_before = len(chain._grasps)
    # A new kept reconstruction whose planner finds nothing (its hand hull swallowed everything).
    chain.planner.plan = lambda *a, **k: dataclasses.replace(chain._grasps, T_wrist_grasp=chain._grasps.T_wrist_grasp[:0],
                                                               scores=chain._grasps.scores[:0],
                                                               widths_m=chain._grasps.widths_m[:0], reason="all in the hand")
    chain.tracker.reset()
    second = chain.process(scene.frame, tcp)
    assert second.valid and 0 < len(chain._grasps) <= n_before
    # Every grasp kept is still clear of the new hand points.
    assert chain.planner.hand_clear(chain._grasps.T_wrist_grasp, chain.tracker.kept.hand_points_wrist).all()


def test_a_background_reconstruction_never_holds_up_a_target() -> None:
    # The real visual hull, slowed to 0.3 s a call as StereoHO is on a loaded CPU (the wrapper is
    # the slow machine). Every frame must still come back at once; the grasp appears with the first
    # finished reconstruction and then follows the wrist as with one in line.
    import threading
    import time

    scene = make_scene()
    obs = dataclasses.replace(scene.obs, object_centroid_base=scene.T_base_wrist[:3, 3])
    cfg = HandoverConfig.model_validate({"perception": {"reconstruction": {"background": True}, **TOP}})
    chain = ChainPerceiver.from_config(cfg, ReplayObserver(obs))
    inner = chain.reconstructor
    threads: set[str] = set()

    class Slow:
        def reconstruct(self, frame: StereoFrame, o: Observation):  # type: ignore[no-untyped-def]
            threads.add(threading.current_thread().name)
            time.sleep(0.3)
            return inner.reconstruct(frame, o)

    chain.reconstructor = Slow()  # type: ignore[assignment]
    tcp = gripper_facing(scene.T_base_wrist[:3, 3])
    first = time.monotonic()
    tgt = chain.process(scene.frame, tcp)
    assert time.monotonic() - first < 0.2 and not tgt.valid and "no reconstruction kept yet" in tgt.reason
    spent, frames = [], 0
    deadline = time.monotonic() + 5.0
    while tgt.T_base_grasp is None and time.monotonic() < deadline:
        t0 = time.monotonic()
        tgt = chain.process(scene.frame, tcp)
        spent.append(time.monotonic() - t0)
        frames += 1
        time.sleep(0.03)  # ~30 Hz frames
    assert tgt.valid and tgt.T_base_grasp is not None, tgt.reason
    assert frames >= 5 and max(spent[:-1]) < 0.2  # the frames during the reconstruction did not wait for it
    assert threads and all(name.startswith("reconstruction") for name in threads)
    # A reset drops a reconstruction in flight: the new handover starts with nothing kept.
    chain.process(scene.frame, tcp)
    chain.reset()
    tgt = chain.process(scene.frame, tcp)
    assert tgt.T_base_grasp is None and "no reconstruction kept yet" in tgt.reason


def test_the_target_carries_the_grasp_points_velocity_from_the_wrist_poses() -> None:
    """A hand reaching in at 0.4 m/s while turning: the target's velocity is that of the grasp
    point, from the wrist poses of the window (nothing after one frame; none with a window of 0)."""
    scene = make_scene()
    obs = dataclasses.replace(scene.obs, object_centroid_base=scene.T_base_wrist[:3, 3])
    observer = ReplayObserver(obs)
    perception = {"reconstruction": {"keep_quality": 100.0, "background": False}, **TOP}
    tcp = gripper_facing(scene.T_base_wrist[:3, 3])
    v_mps, w_rps = np.array([-0.4, 0.05, 0.0]), 0.5  # toward the robot, and turning about base z

    def run(window_s: float) -> list:
        grasps = {**TOP["grasps"], "velocity_window_s": window_s}
        chain = ChainPerceiver.from_config(HandoverConfig.model_validate({"perception": {**perception, "grasps": grasps}}), observer)
        out = []
        for k in range(6):
            t = 10.0 + 0.1 * k
            T = DEFAULT_T_BASE_WRIST.copy()
            c, s = np.cos(w_rps * 0.1 * k), np.sin(w_rps * 0.1 * k)
            T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ T[:3, :3]
            T[:3, 3] += v_mps * 0.1 * k
            observer.obs = dataclasses.replace(obs, T_base_wrist=T, views=tuple(dataclasses.replace(v, T_base_wrist=T) for v in obs.views))
            out.append(chain.process(dataclasses.replace(scene.frame, t_s=t, index=k), tcp))
        return out

    tgts = run(0.25)
    assert all(t.valid for t in tgts)
    assert tgts[0].v_base_mps is None  # one pose is no motion yet
    for prev, now in zip(tgts[2:-1], tgts[3:]):
        # The grasp point's own path (its finite difference), not the wrist's: the turn moves it too.
        path_v = (now.T_base_grasp[:3, 3] - prev.T_base_grasp[:3, 3]) / 0.1
        assert np.allclose(now.v_base_mps, path_v, atol=0.02)
        assert not np.allclose(now.v_base_mps, v_mps, atol=0.005)
    assert all(t.v_base_mps is None for t in run(0.0))
