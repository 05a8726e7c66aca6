"""The MuJoCo cell behind the system's device interfaces: robot backend, gripper and cameras.

``MujocoRobotBackend`` is what ``control.servo.ServoArm`` drives each cycle (servo pose -> nearest
IK branch -> the world's arm at the joint speed limit); ``MujocoGripper`` closes force-limited
fingers until they stop; ``SegmentationRenderer`` draws RGB, the segmentation and the aligned
z-depth (a D435i that reads nothing on transparent objects) of one view, and ``frame_from_render``
attaches the ground truth of the capture instant to it - the cameras themselves are the views of
``sim.rig.MujocoRig``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from sim.world import Truth, World  # noqa: I001  (sets MUJOCO_GL before mujoco is imported)

import mujoco  # noqa: E402

from control.backends.sim import SimRobotBackend  # noqa: E402

from control.config import SimGripperConfig  # noqa: E402
from core.errors import HardwareError  # noqa: E402
from control.interface import MIN_HELD_WIDTH_M, Gripper, GripResult, SafetyStatus  # noqa: E402
from core.types import CameraCalibration, CameraFrame  # noqa: E402

logger = logging.getLogger(__name__)

# The segmentation's look-up table per drawn segid: the pixel's label (0 background, 1 hand,
# 2 object) in the low bits, and the top bit set where a depth camera reads nothing (alpha < 1).
NO_READING_BIT = 0x80
LABEL_BITS = 0x7F

# ----------------------------------------------------------------------------------- the arm


class MujocoRobotBackend(SimRobotBackend):
    """The MuJoCo UR5 at a fixed servo rate on the wall clock; kinematic joints, real contacts.

    The controller side (safety reports, a dropped link, IK, pacing) is the kinematic simulator's;
    only the joints live in the MuJoCo world, where each physics step moves them toward the target.
    """

    def __init__(self, world: World, *, model: str = "ur5", tcp_offset_m: float = 0.174, rate_hz: float = 125.0,
                 clock: Callable[[], float] = time.monotonic, spin_s: float = 0.0005) -> None:
        # The world limits the joint speed itself; the kinematic step limit is not used here.
        super().__init__(model=model, tcp_offset_m=tcp_offset_m, rate_hz=rate_hz, start_joints_rad=[0.0] * 6,
                         max_joint_speed_rps=math.pi, clock=clock, spin_s=spin_s)
        self.world = world
        self.name = f"MujocoRobotBackend({model}, {rate_hz:g} Hz)"

    def trigger_safety(self, status: SafetyStatus, detail: str = "") -> None:
        super().trigger_safety(status, detail)
        if status is not SafetyStatus.NORMAL:
            self._stand_still()  # a stopped arm stands still

    def _joints(self) -> NDArray[np.float64]:
        return self.world.arm_joints()

    def _command_joints(self, q_goal: NDArray[np.float64]) -> None:
        self.world.set_arm_target(q_goal)

    def _stand_still(self) -> None:
        self.world.set_arm_target(self.world.arm_joints())

    def _tcp_force(self) -> NDArray[np.float64] | None:
        return self.world.tcp_contact_force_n()

    def connect(self) -> None:
        self.world.start()
        super().connect()


# ----------------------------------------------------------------------------------- the gripper

# The fingers count as stopped below this speed (m/s) ...
FINGER_STILL_MPS = 0.003
# ... for this long (s); the status is polled this often (s).
FINGER_STILL_S = 0.04
GRIPPER_POLL_S = 0.005


class MujocoGripper(Gripper):
    """The 2F-85 of the MuJoCo cell: moves block until the fingers stop (on an object or at the end)."""

    def __init__(self, world: World, cfg: SimGripperConfig, *, detect_force_n: float = 2.0,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        self.world = world
        self.cfg = cfg
        self.name = "MujocoGripper"
        self.detect_force_n = detect_force_n
        self._clock = clock
        self._sleep = sleep
        self._active = False
        self._lock = threading.Lock()

    def activate(self) -> None:
        self.world.start()
        self._active = True

    def width_m(self) -> float:
        return self.world.gripper_motion()[0]

    def closing_speed_mps(self) -> float:
        return self.cfg.closing_speed_mps

    def _move(self, close: bool) -> GripResult:
        if not self._active:
            raise HardwareError("The simulated gripper was asked to move before activate(): activate it first.")
        if not self.world.running:
            raise HardwareError("The MuJoCo world is not running: the gripper cannot move.")
        with self._lock:
            self.world.command_gripper(close)
            t0 = self._clock()
            sim0 = self.world.gripper_motion()[3]
            still_since: float | None = None
            while True:
                self._sleep(GRIPPER_POLL_S)
                # Stillness is judged on sim time: a world thread starved of CPU for a moment
                # must not look like fingers that stopped.
                width, speed, ramping, sim_t = self.world.gripper_motion()
                if speed < FINGER_STILL_MPS and sim_t - sim0 > 2 * FINGER_STILL_S:
                    still_since = sim_t if still_since is None else still_since
                else:
                    still_since = None
                stalled = still_since is not None and sim_t - still_since >= FINGER_STILL_S
                if stalled and (not ramping or close):
                    break
                if close and self.world.grip_locked:
                    # Both pads press with (nearly) the set force: the fingers have stalled on the
                    # object, as the 2F-85 reports it (the welded object's contacts jitter, so the
                    # finger speed is no test of that).
                    break
                if self._clock() - t0 > self.cfg.timeout_s:
                    raise HardwareError(f"The simulated gripper did not stop within gripper.timeout_s "
                                        f"({self.cfg.timeout_s} s): check the MuJoCo world is running.")
            grip = self.world.grip_state()
        # As the 2F-85 reports it: fingers that closed all the way hold nothing, whatever touches the pads.
        detected = bool(close and grip.touch_l and grip.touch_r and grip.min_force_n >= self.detect_force_n
                        and grip.width_m >= MIN_HELD_WIDTH_M)
        logger.debug("MuJoCo gripper at %.4f m, object %s (%.1f / %.1f N)", grip.width_m, detected, grip.force_l_n,
                     grip.force_r_n)
        return GripResult(object_detected=detected, width_m=grip.width_m)

    def open(self) -> GripResult:
        return self._move(close=False)

    def grasp(self) -> GripResult:
        return self._move(close=True)

    def close(self) -> None:
        self._active = False


# ----------------------------------------------------------------------------------- the cameras


class SegmentationRenderer:
    """Offscreen RGB, segmentation and depth of one MuJoCo camera from one scene copy.

    ``capture`` copies the scene (``mjv_updateScene``) and the ground truth under the world lock;
    ``render`` draws RGB and the per-geom id colours from that copy outside the lock, and reads the
    depth buffer of the segmentation pass (the same scene copy, so depth, masks and ground truth
    are of one instant). The GL context is made in the calling thread and must be used and freed
    from it.
    """

    def __init__(self, world: World, calibration: CameraCalibration, *, rgb: bool = True, depth: bool = True) -> None:
        self.world = world
        self.calibration = calibration
        self.rgb = rgb
        self.depth = depth
        m = world.model
        self.width, self.height = calibration.width, calibration.height
        self._cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, calibration.name)
        if self._cam_id < 0:
            raise ValueError(f"the MuJoCo cell has no camera {calibration.name!r}")
        self._gl = mujoco.GLContext(self.width, self.height)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        # The standard depth map (0 at znear, 1 at zfar), set explicitly: _metric_depth inverts it.
        self._ctx.readDepthMap = int(mujoco.mjtDepthMap.mjDEPTH_ZERONEAR)
        self._znear_m = float(m.vis.map.znear * m.stat.extent)
        self._zfar_m = float(m.vis.map.zfar * m.stat.extent)
        self._scene = mujoco.MjvScene(m, maxgeom=500)
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self._cam_id
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._buf = np.empty((self.height, self.width, 3), np.uint8)
        self._depth_buf = np.empty((self.height, self.width), np.float32)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
            self._scene.flags[flag] = 0
        self._lut_size = 1024
        self._closed = False

    def capture(self):  # -> sim.world.Truth
        with self.world.lock:
            self.capture_scene_locked()
            return self.world.truth_locked()

    def capture_scene_locked(self) -> None:
        """Copy the scene for the next ``render``; call with ``world.lock`` held (a rig copies
        every view's scene under one hold of the lock: one instant for all of them)."""
        mujoco.mjv_updateScene(self.world.model, self.world.data, self._opt, None, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)

    def render(self) -> tuple[NDArray[np.uint8] | None, NDArray[np.uint8], NDArray[np.float32] | None]:
        """(RGB image or None, labels HxW: 0 background, 1 hand, 2 object, depth or None) of the last capture.

        The depth (float32 HxW, z along the optical axis in m, rows as the RGB) is 0 where there is
        no reading: on geoms drawn with alpha < 1 (a D435i's projector pattern passes through
        glass and clear plastic) and where nothing is drawn (beyond the far plane).
        """
        self._gl.make_current()
        rgb = None
        if self.rgb:
            mujoco.mjr_render(self._rect, self._scene, self._ctx)
            mujoco.mjr_readPixels(self._buf, None, self._rect, self._ctx)
            rgb = np.ascontiguousarray(self._buf[::-1])
        seg, idc = mujoco.mjtRndFlag.mjRND_SEGMENT, mujoco.mjtRndFlag.mjRND_IDCOLOR
        self._scene.flags[seg] = 1
        self._scene.flags[idc] = 1
        try:
            mujoco.mjr_render(self._rect, self._scene, self._ctx)
            # Depth from the segmentation pass: every geom is drawn opaque there, so the buffer
            # holds the first surface along each pixel, the same one the labels name.
            mujoco.mjr_readPixels(self._buf, self._depth_buf if self.depth else None, self._rect, self._ctx)
        finally:
            self._scene.flags[seg] = 0
            self._scene.flags[idc] = 0
        # Each drawn geom's colour encodes its segid + 1 (24 bits); map segid -> our label (low 7
        # bits of the table) and "no depth reading" (its top bit), so one look-up gives both.
        lut = np.zeros(self._lut_size, np.uint8)
        label = self.world.geom_label
        geom_t = int(mujoco.mjtObj.mjOBJ_GEOM)
        for i in range(self._scene.ngeom):
            g = self._scene.geoms[i]
            if g.segid + 1 >= self._lut_size:
                continue
            if g.objtype == geom_t and 0 <= g.objid < label.size:
                lut[g.segid + 1] = label[g.objid]
            if g.rgba[3] < 1.0:
                lut[g.segid + 1] |= NO_READING_BIT
        # The segids here are below 2^16: the red and green bytes of each pixel, read as one
        # little-endian uint16 through a strided view of the buffer (no copy), rows flipped to
        # image order (OpenGL's first row is the bottom one).
        h, w = self.height, self.width
        code = np.ndarray((h, w), dtype="<u2", buffer=self._buf, strides=(w * 3, 3))[::-1]
        code = np.minimum(code, self._lut_size - 1)
        looked_up = np.take(lut, code)
        labels = looked_up & np.uint8(LABEL_BITS)
        depth = None
        if self.depth:
            depth = self._metric_depth(self._depth_buf)[::-1].copy()
            depth[looked_up >= NO_READING_BIT] = 0.0
        return rgb, labels, depth

    def _metric_depth(self, buf: NDArray[np.float32]) -> NDArray[np.float32]:
        """z-depth (m) from the [0, 1] depth buffer (0 at znear, 1 at zfar); 0 at the far plane.

        Inverts OpenGL's perspective mapping d = (1/n - 1/z) / (1/n - 1/f). float32 suffices: the
        buffer's own resolution is the limit (~6 um within 3 m of this cell's camera, against a
        float64 conversion), and it is ~3x faster.
        """
        n, f = np.float32(self._znear_m), np.float32(self._zfar_m)
        z = buf * (np.float32(1.0) - n / f)
        np.subtract(np.float32(1.0), z, out=z)
        np.divide(n, z, out=z)
        z[buf >= 1.0] = 0.0  # nothing drawn: no reading
        return z

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._gl.make_current()
            self._ctx.free()
            self._gl.free()
        except Exception:  # a context made in another (ended) thread: leave it to the process exit
            logger.debug("freeing the GL context of %s failed", self.calibration.name, exc_info=True)


def _box_of(mask: NDArray[np.bool_], min_pixels: int) -> tuple[float, float, float, float] | None:
    if int(mask.sum()) < min_pixels:
        return None
    ys = np.flatnonzero(mask.any(axis=1))
    xs = np.flatnonzero(mask.any(axis=0))
    return (float(xs[0]), float(ys[0]), float(xs[-1] + 1), float(ys[-1] + 1))


def frame_from_render(camera: str, index: int, truth: Truth, rgb: NDArray[np.uint8] | None, labels: NDArray[np.uint8],
                      depth: NDArray[np.float32] | None, mask_min_pixels: int, grey: NDArray[np.uint8]) -> CameraFrame:
    """The ``CameraFrame`` of one rendered view, with the ground truth of its capture instant."""
    hand = labels == 1
    obj = labels == 2
    if not truth.hand_visible:
        hand[:] = False
        obj[:] = False
    info = {
        "hand_mask": hand, "object_mask": obj,
        "hand_box": _box_of(hand, mask_min_pixels), "object_box": _box_of(obj, mask_min_pixels),
        "T_base_wrist": truth.T_base_wrist, "T_base_object": truth.T_base_object,
        "object_centre_base": truth.object_centre_base, "t_sim_s": truth.t_sim_s,
    }
    return CameraFrame(camera=camera, index=index, t_s=truth.t_s, image=rgb if rgb is not None else grey,
                       depth_m=depth, truth=info)
