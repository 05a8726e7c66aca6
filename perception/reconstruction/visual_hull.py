"""Visual hull backend: a voxel cube centred on the wrist, carved by the masks of every view.

No weights needed. A voxel belongs to the object when its centre projects inside the
hand-or-object mask of every view and inside the object mask of at least one; to the hand when it
projects inside the hand-or-object mask of every view and inside the hand mask of at least one
(occlusion-aware, see ``ReconstructionConfig.occlusion_aware``: either may hide the other in a view).
The hand rule matters for safety: asking for the hand mask in every view (the reference's rule)
drops the fingers one camera sees only behind the object, which are the hand parts nearest the
gripper, so the grasp's clearance check could not see them. A voxel may belong to both.
The surface voxels of each carved volume are the point clouds.

With two views the hull over-estimates the shape (it is the intersection of two silhouette cones):
a box seen by the cell's two side cameras, ~100 deg apart, comes out as a rhombus three times its
width. Views that carry aligned depth (``ViewInput.depth_m``, z-depth in m) add free-space
carving: a voxel whose camera-frame z is more than ``depth_carve_margin_m`` in front of the
reading at its pixel lies between the camera and a seen surface, so it is carved from both
volumes. Only readings that are surface hits on the hand or object are trusted: the pixel is in
that view's hand or object mask, the reading is within ``depth_min_m..depth_max_m``, and its
back-projection lies inside the wrist cube. A reading through a transparent object (the
background, far beyond the cube) or a missing one (0, NaN) carves nothing, so glass keeps its
silhouette hull. Without depth the result is the silhouette hull alone.

The tests measure the hull on a cylinder and a box, with and without depth (see
tests/perception/test_visual_hull.py and tests/perception/test_depth_carving.py).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from core.types import Mat4, Observation, Points, StereoFrame, invert
from perception.config import ReconstructionConfig
from perception.geometry_utils import MIN_DEPTH_M, T_cam_frame, lookup_mask, pixel_indices, project_points
from perception.reconstruction.base import ReconstructionResult, Reconstructor, ViewInput, views_and_wrist
from perception.reconstruction.postprocess import finish

logger = logging.getLogger(__name__)

# Bit codes of the per-view label image: one gather per view reads both masks at once.
_HAND_BIT = np.uint8(1)
_OBJECT_BIT = np.uint8(2)
# Coarse-to-fine: blocks of BLOCK^3 voxels are first tested against the masks' bounding boxes;
# only voxels of blocks that may be occupied are projected. The largest of these that divides n.
_BLOCK_SIZES = (4, 2)
# Projected block radius (pinhole estimate) is widened by this factor plus a few pixels, so that
# lens distortion never makes the coarse test drop a block the fine test would keep.
_BLOCK_RADIUS_FACTOR = 1.5
_BLOCK_RADIUS_PAD_PX = 2.0


class VoxelGrid:
    """A cube of ``n^3`` voxels of side ``voxel_m`` centred on the origin of the wrist frame.

    ``centres_wrist`` is (n^3, 3) float32 in C order over (i, j, k) = (x, y, z) indices.
    """

    def __init__(self, cube_m: float, voxel_m: float) -> None:
        if voxel_m <= 0 or cube_m < voxel_m:
            raise ValueError(f"voxel grid: need 0 < voxel_m <= cube_m, got voxel_m={voxel_m}, cube_m={cube_m}")
        self.n = int(round(cube_m / voxel_m))
        self.voxel_m = float(voxel_m)
        self.cube_m = self.n * self.voxel_m  # the side actually covered (a whole number of voxels)
        axis = ((np.arange(self.n, dtype=np.float32) + 0.5) * self.voxel_m - self.cube_m / 2).astype(np.float32)
        self.axis_m = axis
        gx, gy, gz = np.meshgrid(axis, axis, axis, indexing="ij")
        self.centres_wrist: NDArray[np.float32] = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
        self.block = next((b for b in _BLOCK_SIZES if self.n % b == 0 and self.n > b), 1)
        nb = self.n // self.block
        bi = np.arange(nb)
        block_axis = ((bi + 0.5) * self.block * self.voxel_m - self.cube_m / 2).astype(np.float32)
        bx, by, bz = np.meshgrid(block_axis, block_axis, block_axis, indexing="ij")
        self.block_centres_wrist: NDArray[np.float32] = np.stack([bx.ravel(), by.ravel(), bz.ravel()], axis=1)
        self.block_half_diag_m = float(np.sqrt(3) * self.block * self.voxel_m / 2)
        # Flat fine-voxel indices of every block: (nb^3, block^3).
        off = np.arange(self.block)
        ox, oy, oz = np.meshgrid(off, off, off, indexing="ij")
        cx, cy, cz = np.meshgrid(bi * self.block, bi * self.block, bi * self.block, indexing="ij")
        fx = cx.reshape(-1, 1) + ox.reshape(1, -1)
        fy = cy.reshape(-1, 1) + oy.reshape(1, -1)
        fz = cz.reshape(-1, 1) + oz.reshape(1, -1)
        self.block_members = ((fx * self.n + fy) * self.n + fz).astype(np.intp)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.n, self.n, self.n)

    def index_of(self, points_wrist: Points) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        """(N, 3) voxel indices of points and whether each lies inside the cube."""
        ijk = np.floor((np.asarray(points_wrist) + self.cube_m / 2) / self.voxel_m).astype(np.intp)
        inside = np.all((ijk >= 0) & (ijk < self.n), axis=1)
        return np.clip(ijk, 0, self.n - 1), inside


@dataclass(frozen=True)
class DepthCarving:
    """Settings of free-space carving with aligned depth (see the module docstring), all in m.

    A voxel stands for its centre, as in the mask test: with exact depth any ``margin_m`` > 0 keeps
    every voxel whose centre is inside the shape. The margin absorbs depth noise and the reading
    being of the pixel's ray rather than the centre's; seen faces keep a shell about
    ``margin_m * cos(incidence)`` thick.
    """

    margin_m: float
    min_m: float
    max_m: float

    @staticmethod
    def from_config(cfg: ReconstructionConfig) -> "DepthCarving | None":
        """The config's depth carving, or ``None`` when ``depth_carving`` is off."""
        if not cfg.depth_carving:
            return None
        return DepthCarving(margin_m=cfg.depth_carve_margin_m, min_m=cfg.depth_min_m, max_m=cfg.depth_max_m)


@dataclass(frozen=True)
class HullOccupancy:
    """Carved volumes, boolean (n, n, n) over the grid, and the grid they index."""

    grid: VoxelGrid
    hand: NDArray[np.bool_]
    object: NDArray[np.bool_]

    def volume_m3(self, part: str) -> float:
        occ = self.hand if part == "hand" else self.object
        return float(np.count_nonzero(occ)) * self.grid.voxel_m**3


def _candidate_voxels(grid: VoxelGrid, views: Sequence[ViewInput], T_base_wrist: Mat4) -> NDArray[np.intp] | None:
    """Flat indices of the voxels in blocks whose projection meets every view's mask bounding box.

    Conservative (a superset of what the fine test keeps); ``None`` when the grid has no blocks.
    """
    if grid.block == 1:
        return None
    keep = np.ones(grid.block_centres_wrist.shape[0], dtype=bool)
    for view in views:
        x0, y0, w, h = cv2.boundingRect((view.hand_mask | view.object_mask).view(np.uint8))
        T = T_cam_frame(view.calib, T_base_wrist)
        uv, _ = project_points(view.calib, T, grid.block_centres_wrist)
        z = grid.block_centres_wrist @ T[2, :3].astype(np.float32) + np.float32(T[2, 3])
        near = z <= grid.block_half_diag_m + MIN_DEPTH_M  # straddles the camera plane: let the fine test decide
        f_px = float(max(view.calib.K[0, 0], view.calib.K[1, 1]))
        r = f_px * grid.block_half_diag_m / np.maximum(z, MIN_DEPTH_M) * _BLOCK_RADIUS_FACTOR + _BLOCK_RADIUS_PAD_PX
        hits = (uv[:, 0] + r >= x0 - 0.5) & (uv[:, 0] - r <= x0 + w - 0.5) & (uv[:, 1] + r >= y0 - 0.5) & (uv[:, 1] - r <= y0 + h - 0.5)
        keep &= hits | near
    return grid.block_members[keep].ravel()


def _free_space_z(view: ViewInput, T_cam_wrist: Mat4, half_cube_m: float,
                  depth: DepthCarving) -> NDArray[np.float32] | None:
    """Per pixel (flat, H*W float32), the camera-frame z in front of which a voxel is free space.

    ``reading - margin`` at the trusted readings (see the module docstring), 0 elsewhere (no voxel
    in front of the camera has z < 0, so such pixels carve nothing). ``None`` when the view has
    no depth or no trusted reading.
    """
    if view.depth_m is None:
        return None
    # Readings off the masks could only carve voxels this view's silhouette has carved already;
    # skipping them saves the work. Only the masks' bounding box is read (~2 % of the image).
    union = view.hand_mask | view.object_mask
    x0, y0, w, h = cv2.boundingRect(union.view(np.uint8))
    depth_box = view.depth_m[y0 : y0 + h, x0 : x0 + w]
    # NaN compares False, so missing readings (0 or NaN) drop out here.
    trusted = union[y0 : y0 + h, x0 : x0 + w] & (depth_box >= depth.min_m) & (depth_box <= depth.max_m)
    rows, cols = np.nonzero(trusted)
    if rows.size == 0:
        return None
    z_m = depth_box[rows, cols].astype(np.float32)
    rows += y0
    cols += x0
    calib = view.calib
    if np.any(np.asarray(calib.dist) != 0.0):
        px = np.stack([cols, rows], axis=1).astype(np.float64).reshape(-1, 1, 2)
        norm = cv2.undistortPoints(px, calib.K, np.asarray(calib.dist, dtype=np.float64)).reshape(-1, 2)
        xn, yn = norm[:, 0].astype(np.float32), norm[:, 1].astype(np.float32)
    else:  # pinhole: invert K directly (undistortPoints costs ~1 ms per 10^4 pixels)
        K = calib.K
        yn = ((rows - K[1, 2]) / K[1, 1]).astype(np.float32)
        xn = ((cols - K[0, 2] - K[0, 1] * yn) / K[0, 0]).astype(np.float32)
    # Back-project and keep readings on something inside the cube: a reading through glass lands
    # on the background, beyond it, and must not carve the glass away.
    T_wrist_cam = invert(T_cam_wrist).astype(np.float32)
    p_cam = np.stack([xn * z_m, yn * z_m, z_m], axis=1)
    p_wrist = p_cam @ T_wrist_cam[:3, :3].T + T_wrist_cam[:3, 3]
    in_cube = np.abs(p_wrist).max(axis=1) <= np.float32(half_cube_m)
    if not np.any(in_cube):
        return None
    free_z = np.zeros(calib.height * calib.width, dtype=np.float32)
    free_z[rows[in_cube] * calib.width + cols[in_cube]] = z_m[in_cube] - np.float32(depth.margin_m)
    return free_z


def carve(grid: VoxelGrid, views: Sequence[ViewInput], T_base_wrist: Mat4, *, occlusion_aware: bool = True,
          coarse_to_fine: bool = True, depth: DepthCarving | None = None) -> HullOccupancy:
    """Carve the grid with the masks of every view (one projection of the voxel centres per view).

    Voxels whose centre falls outside a view's image or behind it are carved away: a mask says
    nothing about them. ``coarse_to_fine`` first drops blocks that miss a mask's bounding box
    (same result, ~10x fewer voxels projected). With ``depth``, views that carry depth also carve
    the free space in front of their trusted readings (see the module docstring); views without
    depth carve with their masks only. ~1-6 ms for 52^3 voxels and two views on one core, under
    1 ms more per view with depth.
    """
    idx_all = _candidate_voxels(grid, views, T_base_wrist) if coarse_to_fine else None
    centres = grid.centres_wrist if idx_all is None else grid.centres_wrist[idx_all]
    hand = np.ones(centres.shape[0], dtype=bool)
    hand_any = np.zeros_like(hand)
    union_all = np.ones_like(hand)
    object_any = np.zeros_like(hand)
    object_all = np.ones_like(hand)
    free = np.zeros_like(hand) if depth is not None else None
    for view in views:
        labels = view.hand_mask.view(np.uint8) * _HAND_BIT | view.object_mask.view(np.uint8) * _OBJECT_BIT
        T_cam_wrist = T_cam_frame(view.calib, T_base_wrist)
        uv, in_front = project_points(view.calib, T_cam_wrist, centres)
        idx, inside = pixel_indices(uv, in_front, view.calib.width, view.calib.height)
        code = lookup_mask(labels.ravel(), idx, inside)
        is_hand = (code & _HAND_BIT).astype(bool)
        hand &= is_hand
        is_obj = (code & _OBJECT_BIT).astype(bool)
        if occlusion_aware:
            union_all &= code.astype(bool)
            object_any |= is_obj
            hand_any |= is_hand
        else:
            object_all &= is_obj
        free_z = None if free is None else _free_space_z(view, T_cam_wrist, grid.cube_m / 2, depth)
        if free_z is not None:
            z_cam = centres @ T_cam_wrist[2, :3].astype(np.float32) + np.float32(T_cam_wrist[2, 3])
            free |= (free_z[idx] > z_cam) & inside  # outside pixels have idx 0: mask them
    obj = union_all & object_any if occlusion_aware else object_all
    if occlusion_aware:
        hand = union_all & hand_any
    if free is not None:
        hand &= ~free
        obj &= ~free
    if idx_all is not None:
        full_hand = np.zeros(grid.centres_wrist.shape[0], dtype=bool)
        full_obj = np.zeros_like(full_hand)
        full_hand[idx_all] = hand
        full_obj[idx_all] = obj
        hand, obj = full_hand, full_obj
    return HullOccupancy(grid=grid, hand=hand.reshape(grid.shape), object=obj.reshape(grid.shape))


def surface(occupied: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Occupied voxels with at least one empty 6-neighbour (the cube's border counts as empty)."""
    padded = np.pad(occupied, 1)
    interior = (
        padded[:-2, 1:-1, 1:-1]
        & padded[2:, 1:-1, 1:-1]
        & padded[1:-1, :-2, 1:-1]
        & padded[1:-1, 2:, 1:-1]
        & padded[1:-1, 1:-1, :-2]
        & padded[1:-1, 1:-1, 2:]
    )
    return occupied & ~interior


def surface_points(grid: VoxelGrid, occupied: NDArray[np.bool_]) -> Points:
    """Centres (wrist frame, float64) of the surface voxels of a carved volume."""
    # Work on the occupied bounding box only: the hull fills a few percent of the cube.
    ranges = []
    for axis in range(3):
        nz = np.flatnonzero(np.any(occupied, axis=tuple(a for a in range(3) if a != axis)))
        if nz.size == 0:
            return np.empty((0, 3))
        ranges.append((int(nz[0]), int(nz[-1]) + 1))
    (i0, i1), (j0, j1), (k0, k1) = ranges
    i, j, k = np.nonzero(surface(occupied[i0:i1, j0:j1, k0:k1]))
    ijk = np.stack([i + i0, j + j0, k + k0], axis=1)
    return grid.axis_m[ijk].astype(np.float64)


class VisualHullReconstructor(Reconstructor):
    """Shape from silhouettes on a wrist-centred voxel cube (``cube_m``, ``voxel_m`` from config)."""

    name = "visual_hull"

    def __init__(self, cfg: ReconstructionConfig) -> None:
        self.cfg = cfg
        self.grid = VoxelGrid(cfg.cube_m, cfg.voxel_m)
        self._depth = DepthCarving.from_config(cfg)
        logger.info("VisualHullReconstructor: %d^3 voxels of %.3f m", self.grid.n, self.grid.voxel_m)

    def carve(self, views: Sequence[ViewInput], T_base_wrist: Mat4) -> HullOccupancy:
        """Carve with the masks and, when ``depth_carving`` is on, the depth of the views that have it."""
        return carve(self.grid, views, T_base_wrist, occlusion_aware=self.cfg.occlusion_aware, depth=self._depth)

    def reconstruct(self, frame: StereoFrame, obs: Observation) -> ReconstructionResult:
        """Carve, take the surface voxels, filter and score (~3 ms for two 640x480 views, one core;
        under 1 ms more per view with depth).

        Empty result with a reason for missing or empty masks, no valid wrist pose, or a hull with
        too few points (masks that do not intersect). Raises ``ReconstructionInputError`` for a
        mask or depth image whose size differs from its calibration.
        """
        views, T_base_wrist, reason = views_and_wrist(frame, obs)
        if T_base_wrist is None:
            return ReconstructionResult.empty(reason)
        occ = self.carve(views, T_base_wrist)
        return finish(
            views,
            T_base_wrist,
            surface_points(self.grid, occ.hand),
            surface_points(self.grid, occ.object),
            t_s=frame.t_s,
            backend=self.name,
            min_points=self.cfg.min_points,
        )
