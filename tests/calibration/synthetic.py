"""Synthetic hand-eye datasets: a ChArUco board rendered into a virtual camera at known poses.

The board image (``CharucoBoard.generateImage``) is warped by the exact plane homography into an
image 3x the camera's size with K scaled to match, then averaged down (``INTER_AREA``), so the
render is anti-aliased and unbiased; pixel noise and blur are optional.

Scenes (base frame: x forward, y left, z up, as on a UR5 on a table):
- eye-to-hand: a camera on a tripod at y = +1 m looking back along -y at the robot, tilted down,
  so the rotation of ``T_base_cam`` is near 180 deg (the case where Tsai's parameterisation is
  singular); the board is fixed to the gripper.
- eye-to-hand from the side (``eye_to_hand_side``, issue 17): a 1280 x 720 camera 1.2 m from the
  board, beside the workspace and looking across it (a rotation of 137 deg), a 6 x 8 board 5 cm in
  front of the flange, the poses of ``--auto``.
- eye-in-hand: a camera on the wrist, the board lying on the table.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calibration.board import BoardSpec, board_image
from core.geometry import vector_from_pose
from core.types import invert

SUPERSAMPLE = 3
PX_PER_SQUARE = 120
WIDTH, HEIGHT = 640, 480
K_D435 = np.array([[615.0, 0.0, 322.0], [0.0, 615.0, 241.0], [0.0, 0.0, 1.0]])
BOARD = BoardSpec("charuco", 5, 7, 0.04, 0.03, "DICT_6X6_100")


def look_at(eye: NDArray, target: NDArray, up: NDArray = np.array([0.0, 0.0, 1.0])) -> NDArray:
    """Camera pose (OpenCV: z forward, y down) at ``eye`` looking at ``target``."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(-np.asarray(up, float), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def transform(rotvec_deg: NDArray | list[float], t: NDArray | list[float]) -> NDArray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.deg2rad(rotvec_deg)).as_matrix()
    T[:3, 3] = t
    return T


def render(T_cam_board: NDArray, spec: BoardSpec = BOARD, K: NDArray = K_D435, *, corner_noise_px: float = 0.0,
           blur_sigma: float = 0.0, grey_noise: float = 0.0, rng: np.random.Generator | None = None,
           background: int = 110, size: tuple[int, int] = (WIDTH, HEIGHT)) -> NDArray[np.uint8]:
    """BGR image of the board seen from the camera through ``T_cam_board``.

    ``corner_noise_px``: each chessboard corner is displaced by N(0, sigma^2) px on each axis (a
    smooth local warp, one Gaussian bump per corner, so the detector sees a moved corner);
    ``blur_sigma``: Gaussian blur (px); ``grey_noise``: Gaussian intensity noise (grey levels);
    ``size``: (width, height) of the image.
    """
    width, height = size
    rng = rng or np.random.default_rng(0)
    margin = PX_PER_SQUARE // 2
    src = board_image(spec, PX_PER_SQUARE, margin)
    m = spec.square_m / PX_PER_SQUARE
    # Source pixel centre (u, v) -> board point ((u - margin + 0.5) m, (v - margin + 0.5) m, 0).
    M = np.array([[m, 0.0, (0.5 - margin) * m], [0.0, m, (0.5 - margin) * m], [0.0, 0.0, 1.0]])
    s = SUPERSAMPLE
    # Low-res pixel centre u <-> high-res coordinate s (u + 0.5) - 0.5.
    S = np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5], [0.0, 0.0, 1.0]])
    H = S @ K @ np.column_stack([T_cam_board[:3, 0], T_cam_board[:3, 1], T_cam_board[:3, 3]]) @ M
    big = cv2.warpPerspective(src, H, (width * s, height * s), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=background)
    img = cv2.resize(big, (width, height), interpolation=cv2.INTER_AREA).astype(np.float32)
    if corner_noise_px > 0:
        corners = np.array([[i * spec.square_m, j * spec.square_m, 0.0] for j in range(1, spec.squares_y)
                            for i in range(1, spec.squares_x)])
        pc = (K @ (corners @ T_cam_board[:3, :3].T + T_cam_board[:3, 3]).T).T
        pc = pc[:, :2] / pc[:, 2:]
        offsets = rng.normal(0.0, corner_noise_px, pc.shape)
        sigma = 0.2 * K[0, 0] * spec.square_m / float(np.median(corners @ T_cam_board[2, :3] + T_cam_board[2, 3]))
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
        dx = np.zeros_like(xx)
        dy = np.zeros_like(yy)
        r = int(np.ceil(5.0 * sigma))  # the bump is below 4e-6 of its peak outside 5 sigma
        for (u, v), (ou, ov) in zip(pc, offsets):
            u0, u1 = max(0, int(u) - r), min(width, int(u) + r + 1)
            v0, v1 = max(0, int(v) - r), min(height, int(v) + r + 1)
            if u0 >= u1 or v0 >= v1:
                continue
            win = (slice(v0, v1), slice(u0, u1))
            w = np.exp(-((xx[win] - u) ** 2 + (yy[win] - v) ** 2) / (2.0 * sigma**2))
            dx[win] += w * ou
            dy[win] += w * ov
        # output(x) = input(x - d): the content near corner k moves by its offset.
        img = cv2.remap(img, xx - dx, yy - dy, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if grey_noise > 0:
        img = img + rng.normal(0.0, grey_noise, img.shape).astype(np.float32)
    return cv2.cvtColor(np.clip(np.rint(img), 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


@dataclass
class Dataset:
    setup: str
    T_base_tcp: list[NDArray]
    T_cam_board: list[NDArray]
    X: NDArray  # T_base_cam (eye-to-hand) or T_tcp_cam (eye-in-hand)
    Y: NDArray  # T_tcp_board (eye-to-hand) or T_base_board (eye-in-hand)
    spec: BoardSpec = BOARD
    K: NDArray = field(default_factory=lambda: K_D435.copy())
    size: tuple[int, int] = (WIDTH, HEIGHT)  # image width, height (px)


def _perturbations(n: int, rng: np.random.Generator, max_rot_deg: float, max_t_m: float,
                   axes: str = "xyz") -> list[NDArray]:
    out = []
    mask = np.array([a in axes for a in "xyz"], float)
    for _ in range(n):
        rv = rng.uniform(-max_rot_deg, max_rot_deg, 3) * mask
        t = rng.uniform(-max_t_m, max_t_m, 3)
        out.append(transform(rv, t))
    return out


def eye_to_hand(n: int = 20, *, seed: int = 1, axes: str = "xyz", max_rot_deg: float = 20.0,
                yaw_deg: float = 0.0) -> Dataset:
    """Camera at y = +1 m facing the robot, tilted down; board on the gripper, facing it.

    With ``yaw_deg`` 0 the camera looks straight back along -y: ``T_base_cam``'s rotation is then
    exactly 180 deg (a symmetric rotation matrix), as for any camera squarely facing the robot.
    """
    rng = np.random.default_rng(seed)
    eye = np.array([0.50, 1.05, 0.62])
    X = look_at(eye, eye + np.array([0.65 * np.sin(np.deg2rad(yaw_deg)), -0.65 * np.cos(np.deg2rad(yaw_deg)), -0.20]))
    # The board 8 cm in front of the TCP, turned a little, its printed face along -z_tcp ... as mounted.
    Y = transform([8.0, -5.0, 93.0], [0.015, -0.02, 0.08])
    # Nominal: board centre 0.6 m in front of the camera, facing it.
    T_cam_board0 = transform([6.0, -4.0, 3.0], [0.0, 0.0, 0.62])
    T_cam_board0[:3, 3] -= T_cam_board0[:3, :3] @ BOARD.centre_m()
    T_base_tcp0 = X @ T_cam_board0 @ invert(Y)
    poses, views = [], []
    centre = BOARD.centre_m()
    for D in _perturbations(n, rng, max_rot_deg, 0.06, axes):
        # Rotate about the board centre (as the auto capture turns the board in view).
        C = np.eye(4)
        C[:3, 3] = centre
        T_base_board = X @ T_cam_board0 @ C @ D @ invert(C)
        T_base_tcp = T_base_board @ invert(Y)
        poses.append(T_base_tcp)
        views.append(invert(X) @ T_base_tcp @ Y)
    return Dataset("eye-to-hand", poses, views, X, Y)


# The side camera of issue 17 (the paper's cell): a 1280 x 720 stream at f = 910 px, no distortion,
# and the 6 x 8 board of 30 mm squares with 22 mm DICT_5X5_100 markers.
SIDE_SIZE = (1280, 720)
K_SIDE = np.array([[910.0, 0.0, 640.0], [0.0, 910.0, 360.0], [0.0, 0.0, 1.0]])
BOARD_SIDE = BoardSpec("charuco", 6, 8, 0.03, 0.022, "DICT_5X5_100")


def _side_camera(board_centre: NDArray, distance_m: float, elevation_deg: float, rotation_deg: float) -> NDArray:
    """A tripod camera ``distance_m`` from ``board_centre``, raised by ``elevation_deg``, looking at
    it from the +x/+y quadrant at the azimuth where ``T_base_cam`` turns by ``rotation_deg``."""
    from scipy.optimize import brentq

    from core.geometry import rotation_angle

    e = np.deg2rad(elevation_deg)

    def cam(az: float) -> NDArray:
        eye = board_centre + distance_m * np.array([np.sin(az) * np.cos(e), np.cos(az) * np.cos(e), np.sin(e)])
        return look_at(eye, board_centre)

    # Azimuth 0 (looking along -y) is the 180 deg case; the angle falls as the camera swings towards +x.
    az = brentq(lambda a: np.rad2deg(rotation_angle(cam(a)[:3, :3], np.eye(3))) - rotation_deg, 1e-3, np.pi / 2)
    return cam(az)


def eye_to_hand_side(n: int = 20, *, seed: int = 1, distance_m: float = 1.2, rotation_deg: float = 137.0,
                     translation_m: float = 0.10) -> Dataset:
    """Issue 17's cell: a tripod camera beside the workspace, ``distance_m`` from the board, looking
    across it (``T_base_cam`` turned by ``rotation_deg``); the 6 x 8 board 5 cm in front of the
    flange; ``n`` poses of the ``--auto`` pose set (``calibration.poses``: the default 25 deg, and
    shifts up to ``translation_m``, the default 0.1 m) around a start pose that faces the board to
    the camera. ``seed`` moves the start pose (a few cm, a few deg) and the board's mount."""
    from calibration.config import CalibrationConfig
    from calibration.poses import generate_poses

    rng = np.random.default_rng(seed)
    spec = BOARD_SIDE
    centre_base = np.array([0.45, 0.0, 0.30]) + rng.uniform(-0.04, 0.04, 3)
    X = _side_camera(centre_base, distance_m, 10.0, rotation_deg)
    # T_tcp_board: the printed face 5 cm out along the tool z (so the board's z, into it, is -z_tcp),
    # centred on the flange to within a centimetre, turned about the tool axis as it happened to be screwed on.
    Y = transform([180.0, 0.0, 0.0], [0.0, 0.0, 0.05])
    Y = Y @ transform([*rng.uniform(-3, 3, 2), rng.uniform(-180, 180)], [0.0, 0.0, 0.0])
    Y[:3, 3] -= Y[:3, :3] @ (spec.centre_m() + np.append(rng.uniform(-0.01, 0.01, 2), 0.0))
    # Start: the board squarely facing the camera, tilted by a few degrees.
    T_cam_board0 = transform(rng.uniform(-8, 8, 3), [0.0, 0.0, 0.0])
    T_cam_board0[:3, 3] = np.array([0.0, 0.0, distance_m]) - T_cam_board0[:3, :3] @ spec.centre_m()
    T_base_tcp0 = X @ T_cam_board0 @ invert(Y)
    poses = generate_poses(T_base_tcp0, CalibrationConfig(auto_poses=max(15, n), translation_m=translation_m))[:n]
    views = [invert(X) @ T @ Y for T in poses]
    return Dataset("eye-to-hand", poses, views, X, Y, spec, K_SIDE.copy(), SIDE_SIZE)


def eye_in_hand(n: int = 20, *, seed: int = 2) -> Dataset:
    """Camera on the wrist, 9 cm off the TCP and turned; board on the table, seen from 0.45 m."""
    rng = np.random.default_rng(seed)
    X = transform([-12.0, 4.0, 92.0], [0.0, -0.09, 0.03])  # T_tcp_cam
    Y = transform([0.0, 0.0, 30.0], [0.45, -0.10, 0.0])  # T_base_board on the table, z down into it
    Y[:3, :3] = Y[:3, :3] @ Rotation.from_euler("x", 180, degrees=True).as_matrix()
    centre = BOARD.centre_m()
    poses, views = [], []
    for _ in range(n):
        # Camera above the board centre looking down at it from a random direction within 25 deg.
        tilt = np.deg2rad(rng.uniform(5, 35))
        az = rng.uniform(-np.pi, np.pi)
        dist = rng.uniform(0.40, 0.52)
        centre_base = (Y @ np.append(centre, 1.0))[:3]
        eye = centre_base + dist * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        T_base_cam = look_at(eye, centre_base + rng.normal(0, 0.01, 3), up=np.array([1.0, 0.0, 0.0]))
        roll = transform([0, 0, rng.uniform(-30, 30)], [0, 0, 0])
        T_base_cam = T_base_cam @ roll
        T_base_tcp = T_base_cam @ invert(X)
        poses.append(T_base_tcp)
        views.append(invert(T_base_cam) @ Y)
    return Dataset("eye-in-hand", poses, views, X, Y)


def write_dataset(ds: Dataset, out: Path, *, corner_noise_px: float = 0.0, blur_sigma: float = 0.0,
                  grey_noise: float = 0.0, seed: int = 0, ext: str = "png") -> Path:
    """The sample folder of ``ds`` (board.yaml, camera.yaml, samples/NNN.png + NNN.json)."""
    rng = np.random.default_rng(seed)
    (out / "samples").mkdir(parents=True, exist_ok=True)
    (out / "board.yaml").write_text(yaml.safe_dump(ds.spec.to_dict(), sort_keys=False), encoding="utf-8")
    (out / "camera.yaml").write_text(yaml.safe_dump({"K": ds.K.tolist(), "dist": [0.0] * 5, "width": ds.size[0],
                                                     "height": ds.size[1], "name": "left"}, sort_keys=False),
                                     encoding="utf-8")
    for i, (T, V) in enumerate(zip(ds.T_base_tcp, ds.T_cam_board)):
        img = render(V, ds.spec, ds.K, corner_noise_px=corner_noise_px, blur_sigma=blur_sigma,
                     grey_noise=grey_noise, rng=rng, size=ds.size)
        cv2.imwrite(str(out / "samples" / f"{i:03d}.{ext}"), img)
        (out / "samples" / f"{i:03d}.json").write_text(json.dumps({"tcp_pose": vector_from_pose(T).tolist()}),
                                                       encoding="utf-8")
    return out
