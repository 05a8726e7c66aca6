"""The MuJoCo cell behind the device interfaces: camera rig, gripper, robot backend, observer, scene."""

from __future__ import annotations

import time

import numpy as np
import pytest

from sim.backends import MujocoGripper, MujocoRobotBackend  # noqa: I001

import mujoco

from control.config import SimGripperConfig
from control.kinematics import fk
from handover.cell import build_cell
from handover.config import HandoverConfig
from core.geometry import translate_along_z
from core.types import CameraFrame, StereoFrame
from sim.build import SimWorld
from sim.observer import GroundTruthObserver
from sim.rig import MujocoRig, RigCamera
from sim.scene import SimScene
from tests.sim.conftest import arrive, grasp_pose, ik_home_branch, make_world


def _wait(pred, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def rig_shot(w, *, fps: float = 10.0, **kw) -> tuple[list[RigCamera], list[CameraFrame]]:
    """One exposure of every view of a rig on ``w`` (which starts the world thread), then the
    world stops, so its state is the exposure's (less the few ms before the stop)."""
    rig = MujocoRig(w, w.calibrations, fps, **kw)
    try:
        for cam in rig.cameras:
            cam.open()
        frames = [cam.read(5.0) for cam in rig.cameras]
    finally:
        for cam in rig.cameras:
            cam.close()
        w.stop()
    return rig.cameras, frames


@pytest.fixture(scope="module")
def zone_frames():
    """Both views at 640x480 with the person holding the cup in the handover zone."""
    w = make_world(size=(640, 480))
    arrive(w)
    cams, frames = rig_shot(w)
    yield w, cams, frames


def test_cameras_render_at_the_configured_size_with_masks(zone_frames):
    w, cams, frames = zone_frames
    for cam, f in zip(cams, frames):
        assert f.image.shape == (480, 640, 3) and f.image.dtype == np.uint8
        tr = f.truth
        assert tr["hand_mask"].shape == (480, 640) and tr["hand_mask"].dtype == bool
        assert tr["hand_mask"].sum() > 200 and tr["object_mask"].sum() > 200
        assert not np.any(tr["hand_mask"] & tr["object_mask"])
        x0, y0, x1, y1 = tr["object_box"]
        ys, xs = np.nonzero(tr["object_mask"])
        assert (x0, y0, x1, y1) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        assert tr["hand_box"] is not None
        # One exposure: both views carry the same instant's truth, the world's (it stopped just after).
        np.testing.assert_array_equal(tr["T_base_wrist"], frames[0].truth["T_base_wrist"])
        assert f.t_s == frames[0].t_s
        np.testing.assert_allclose(tr["T_base_wrist"], w.truth().T_base_wrist, atol=1e-3)
        # The true object centre, projected with the calibration the rest of the system uses.
        p = cam.calibration.projection() @ np.r_[tr["object_centre_base"], 1.0]
        u, v = p[:2] / p[2]
        assert tr["object_mask"][int(round(v)), int(round(u))]
        assert f.image[tr["object_mask"]].mean() > 150  # the white cup is drawn where its mask is


def _true_z_m(world, calibration, u: int, v: int) -> tuple[float, str]:
    """Camera-frame z of the first surface along pixel (u, v)'s ray (MuJoCo's ray cast), and its geom."""
    ray_cam = np.linalg.inv(calibration.K) @ np.array([u, v, 1.0])  # z = 1: the ray parameter is z
    ray_base = calibration.T_base_cam[:3, :3] @ ray_cam
    norm = float(np.linalg.norm(ray_base))
    geom = np.array([-1], np.int32)
    visible_groups = np.array([1, 1, 1, 0, 0, 0], np.uint8)  # group 3: the invisible content
    dist = mujoco.mj_ray(world.model, world.data, calibration.T_base_cam[:3, 3], ray_base / norm, visible_groups, 1,
                         -1, geom)
    return dist / norm, world.geom_names[int(geom[0])]


@pytest.mark.parametrize("object_name", ["red_cup", "wine_glass"])
def test_camera_depth_is_the_first_surface_and_none_on_glass(object_name):
    """z-depth at the object's centre pixel; a D435i reads nothing on the (transparent) wine glass."""
    w = make_world(object_name, size=(320, 240))
    arrive(w)
    try:
        cams, frames = rig_shot(w, render_rgb=False)
        for calib, f in zip(w.calibrations, frames):
            depth, obj = f.depth_m, f.truth["object_mask"]
            assert depth is not None and depth.shape == (240, 320) and depth.dtype == np.float32
            p = calib.projection() @ np.r_[f.truth["object_centre_base"], 1.0]
            u, v = (int(round(c)) for c in p[:2] / p[2])
            assert obj[v, u]
            z_true, geom = _true_z_m(w, calib, u, v)
            assert geom.startswith("obj_")
            # The background (table, floor, arm) keeps its readings in both cases.
            assert np.count_nonzero(depth[~obj & ~f.truth["hand_mask"]] > 0) > 1000
            if object_name == "wine_glass":
                assert depth[v, u] == 0.0 and not np.any(depth[obj])
            else:
                assert depth[v, u] == pytest.approx(z_true, abs=0.01)
                assert np.all(depth[obj] > 0)
        _, frames = rig_shot(w, render_rgb=False, render_depth=False)
        assert all(f.depth_m is None for f in frames)
    finally:
        w.stop()


def test_ground_truth_observer(zone_frames):
    w, cams, frames = zone_frames
    stereo = StereoFrame(index=0, t_s=float(np.mean([f.t_s for f in frames])), frames=tuple(frames),
                         calibrations=tuple(c.calibration for c in cams))
    obs = GroundTruthObserver(5.0).observe(stereo)
    assert obs.valid and len(obs.views) == 2 and all(v.has_pair for v in obs.views)
    np.testing.assert_allclose(obs.object_centroid_base, w.truth().object_centre_base, atol=1e-6)
    assert obs.T_base_wrist is not None and len(obs.reprojection_px) == 2
    assert max(obs.reprojection_px) < 5.0


def test_camera_sees_nothing_of_a_person_who_never_comes():
    w = make_world(style="never")
    w.step(1000)
    _, frames = rig_shot(w)
    for f in frames:
        assert f.truth["hand_box"] is None and f.truth["object_box"] is None
        assert not f.truth["object_mask"].any()


def test_camera_read_paces_to_its_fps():
    w = make_world()
    rig = MujocoRig(w, w.calibrations, 20.0, render_rgb=False)
    cam = rig.cameras[0]
    cam.open()
    try:
        # The first exposures wait for the GL set-up, and the shutter then catches up by one period.
        stamps = [cam.read(5.0).t_s for _ in range(13)][3:]
    finally:
        cam.close()
        w.stop()
    assert np.median(np.diff(stamps)) == pytest.approx(0.05, abs=0.015)


def _move_in_steps(w, T_from, T_to, n: int) -> None:
    """Move the TCP in n short Cartesian steps, as the control thread would: one joint-space jump
    of the whole way starts at the joint speed limit at once, which no grip survives."""
    for s in np.linspace(0.0, 1.0, n + 1)[1:]:
        T_step = T_to.copy()
        T_step[:3, 3] = (1 - s) * T_from[:3, 3] + s * T_to[:3, 3]
        q_step = ik_home_branch(T_step)
        w.set_arm_target(q_step)
        assert _wait(lambda: np.abs(w.arm_joints() - q_step).max() < 1e-6, 10.0)


def test_gripper_grasp_release_and_delivery():
    """Close on the held cup: detected at its width; the person lets go; carry, put down, score."""
    w = make_world()
    arrive(w)
    scene = SimScene(w, seed=0, object_name="small_white_cup", filled=False, location=1, style="hold")
    T = grasp_pose(w)
    w.set_arm_joints(ik_home_branch(T))
    gripper = MujocoGripper(w, SimGripperConfig())
    gripper.activate()  # starts the world thread
    try:
        res = gripper.grasp()
        assert res.object_detected
        assert res.width_m == pytest.approx(0.07, abs=0.002)
        assert _wait(lambda: w.released, 1.0), "the person did not let go"
        clearance = w.min_clearance_m
        assert 0.0 < clearance < 0.2
        tcp_above_base_m = T[2, 3] - w.truth().T_base_object[2, 3]  # as held
        # Back off along the approach and up, while the hand withdraws.
        T_back = translate_along_z(T, -0.12)
        T_back[2, 3] += 0.05
        _move_in_steps(w, T, T_back, 8)
        # Sim time, not wall time: under load the world thread may skip ahead of a lagging clock.
        t_rel = w.person.t_release
        assert _wait(lambda: w.trial_time() > t_rel + 1.2, 10.0)  # the hand has withdrawn
        # Carry it over the delivery target, 1 cm above the table, and open.
        T_put = T.copy()
        T_put[:3, 3] = [w.delivery_xy_m[0], w.delivery_xy_m[1], tcp_above_base_m + 0.01]
        _move_in_steps(w, T_back, T_put, 16)
        assert w.object_state()["in_gripper"]  # still held after the move
        gripper.open()
        # The fingers are clear within ~0.1 s; let the cup land before backing out (one joint-space
        # jump is not a straight line and would sweep a finger through a cup still falling).
        t_open = w.trial_time()
        assert _wait(lambda: w.trial_time() > t_open + 0.3, 10.0)
        w.set_arm_target(ik_home_branch(translate_along_z(T_put, -0.1)))
        assert _wait(lambda: w.trial_time() > t_open + 0.8, 10.0)  # the cup settles
    finally:
        w.stop()
    m = scene.trial_metrics()
    assert m.d_mm is not None and m.d_mm < 20.0
    assert m.upright is True and m.hand_contacts == 0
    assert m.min_hand_clearance_m == pytest.approx(clearance)  # measured before the release only


def test_gripper_reports_nothing_when_empty():
    w = make_world()
    gripper = MujocoGripper(w, SimGripperConfig())
    gripper.activate()
    try:
        res = gripper.grasp()
        assert not res.object_detected and res.width_m < 0.002
        assert gripper.open().width_m == pytest.approx(0.085, abs=0.001)
    finally:
        w.stop()
    assert not w.released


def test_robot_backend_servo_and_read():
    w = make_world()
    be = MujocoRobotBackend(w, model="ur5", tcp_offset_m=0.174, rate_hz=125.0)
    be.connect()
    try:
        s = be.read()
        np.testing.assert_allclose(s.T_base_tcp, fk(s.joints_rad, "ur5", 0.174))
        np.testing.assert_allclose(s.T_base_tcp, w.tcp_pose(), atol=1e-9)
        goal = s.T_base_tcp.copy()
        goal[:3, 3] += [0.05, 0.0, -0.03]
        for _ in range(40):
            be.begin_cycle()
            assert be.servo(goal)
            be.end_cycle()
        np.testing.assert_allclose(be.read().T_base_tcp[:3, 3], goal[:3, 3], atol=1e-4)
        far = goal.copy()
        far[:3, 3] = [3.0, 0.0, 0.0]
        assert be.servo(far)
        assert [e.kind for e in be.drain_events()] == ["unreachable"]
    finally:
        be.disconnect()
        w.stop()


def test_the_mujoco_cell_comes_from_the_factories_with_one_world():
    """cameras, robot and gripper type sim: the factories build the rig's cameras, the MuJoCo arm
    and gripper of the one SimWorld the cell owns; sim.* and run.seed set the trial."""
    cfg = HandoverConfig.model_validate({"cameras": {"type": "sim"}, "perception": {"type": "sim"},
                                         "robot": {"type": "sim"}, "gripper": {"type": "sim"}, "run": {"seed": 3},
                                         "sim": {"object": "bottle", "filled": True, "location": 2, "style": "sway"}})
    cell = build_cell(cfg)
    try:
        assert isinstance(cell.world, SimWorld) and cell.scene is cell.world.scene
        setup = cell.scene.begin_trial(1)
        # sim.location is the 0-based index; the records name locations 1-based, as the CLI does.
        assert (setup.object, setup.filled, setup.location, setup.style, setup.seed) == ("bottle", True, 3, "sway", 4)
        assert [c.name for c in cell.cameras] == ["left", "right"]
        assert all(isinstance(c, RigCamera) and c.rig is cell.world.rig for c in cell.cameras)
        assert cell.cameras[0].calibration.width == cfg.cameras.views[0].width
        assert cell.arm.backend is cell.world.backend and isinstance(cell.arm.backend, MujocoRobotBackend)
        assert cell.arm.backend.world is cell.world.world
        assert cell.arm.backend.period_s == pytest.approx(1 / 125.0)
        assert isinstance(cell.gripper, MujocoGripper) and cell.gripper.world is cell.world.world
        m = cell.scene.trial_metrics()
        assert m.d_mm is None and m.hand_contacts == 0
    finally:
        cell.close()


def test_a_held_filled_cup_neither_creeps_nor_stays_stuck_in_the_fingers():
    """The grip lock: static friction holds a filled cup still in the fingers through a carry
    (MuJoCo's single pad contact let it creep ~1 cm/s), and opening the gripper lets it go."""
    w = make_world(filled=True)
    arrive(w)
    T = grasp_pose(w)
    w.set_arm_joints(ik_home_branch(T))
    gripper = MujocoGripper(w, SimGripperConfig())
    gripper.activate()

    def in_tcp() -> np.ndarray:
        return np.linalg.inv(w.tcp_pose()) @ w.truth().T_base_object

    try:
        assert gripper.grasp().object_detected
        assert _wait(lambda: w.released, 1.0), "the person did not let go"
        start = in_tcp()
        T_to = T.copy()
        T_to[:3, 3] = [0.45, -0.45, 0.2]
        _move_in_steps(w, T, T_to, 20)
        t_end = w.trial_time()
        assert _wait(lambda: w.trial_time() > t_end + 0.5, 10.0)
        moved_m = float(np.linalg.norm(in_tcp()[:3, 3] - start[:3, 3]))
        assert moved_m < 0.003, f"the cup moved {moved_m * 1000:.1f} mm in the fingers"
        gripper.open()
        t_open = w.trial_time()
        assert _wait(lambda: w.trial_time() > t_open + 0.3, 10.0)
        assert float(np.linalg.norm(in_tcp()[:3, 3] - start[:3, 3])) > 0.05  # it fell out: released
    finally:
        w.stop()


def test_the_arm_feels_the_table_under_a_held_cup():
    """The TCP force reading (what a wrist sensor sees) stays near zero through the carry and
    pushes up once the held cup's foot is pressed onto the table: the guarded set-down's signal."""
    w = make_world()
    arrive(w)
    T = grasp_pose(w)
    w.set_arm_joints(ik_home_branch(T))
    gripper = MujocoGripper(w, SimGripperConfig())
    gripper.activate()
    try:
        assert gripper.grasp().object_detected
        assert _wait(lambda: w.released, 1.0), "the person did not let go"
        above = T.copy()
        above[:3, 3] = [0.45, -0.45, 0.2]
        _move_in_steps(w, T, above, 20)
        t_end = w.trial_time()
        assert _wait(lambda: w.trial_time() > t_end + 0.3, 10.0)
        in_air = w.tcp_contact_force_n()
        foot_below_tcp_m = float(w.tcp_pose()[2, 3] - w.truth().T_base_object[2, 3])
        pressed = above.copy()
        pressed[2, 3] = foot_below_tcp_m - 0.005  # the foot 5 mm into the table
        _move_in_steps(w, above, pressed, 20)
        t_end = w.trial_time()
        assert _wait(lambda: w.trial_time() > t_end + 0.1, 10.0)
        on_table = w.tcp_contact_force_n()
        assert np.linalg.norm(in_air) < 1.0, in_air
        assert on_table[2] > 5.0, on_table
    finally:
        w.stop()
