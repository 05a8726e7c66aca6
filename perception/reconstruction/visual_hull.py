"""Visual hull backend: a voxel cube centred on the wrist, carved by the masks of every view.

No weights needed. A voxel belongs to the hand when its centre projects inside the hand mask of
every view; to the object when it projects inside the hand-or-object mask of every view and inside
the object mask of at least one (occlusion-aware, see ``ReconstructionConfig.occlusion_aware``).
The surface voxels of each carved volume are the point clouds.

With two views the hull over-estimates the shape (it is the intersection of two silhouette cones);
the tests measure it on a cylinder and a box (see tests/perception/test_visual_hull.py).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from handover.types import Mat4, Observation, Points, StereoFrame
from perception.config import ReconstructionConfig
from perception.geometry_utils import MIN_DEPTH_M, T_cam_frame, lookup_mask, pixel_indices, project_points
from perception.reconstruction.base import ReconstructionResult, Reconstructor, ViewInput, gather_views, wrist_pose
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


def carve(grid: VoxelGrid, views: Sequence[ViewInput], T_base_wrist: Mat4, *, occlusion_aware: bool = True,
          coarse_to_fine: bool = True) -> HullOccupancy:
    """Carve the grid with the masks of every view (one projection of the voxel centres per view).

    Voxels whose centre falls outside a view's image or behind it are carved away: a mask says
    nothing about them. ``coarse_to_fine`` first drops blocks that miss a mask's bounding box
    (same result, ~10x fewer voxels projected). ~1-6 ms for 52^3 voxels and two views on one core.
    """
    idx_all = _candidate_voxels(grid, views, T_base_wrist) if coarse_to_fine else None
    centres = grid.centres_wrist if idx_all is None else grid.centres_wrist[idx_all]
    hand = np.ones(centres.shape[0], dtype=bool)
    union_all = np.ones_like(hand)
    object_any = np.zeros_like(hand)
    object_all = np.ones_like(hand)
    for view in views:
        labels = view.hand_mask.view(np.uint8) * _HAND_BIT | view.object_mask.view(np.uint8) * _OBJECT_BIT
        uv, in_front = project_points(view.calib, T_cam_frame(view.calib, T_base_wrist), centres)
        idx, inside = pixel_indices(uv, in_front, view.calib.width, view.calib.height)
        code = lookup_mask(labels.ravel(), idx, inside)
        hand &= (code & _HAND_BIT).astype(bool)
        is_obj = (code & _OBJECT_BIT).astype(bool)
        if occlusion_aware:
            union_all &= code.astype(bool)
            object_any |= is_obj
        else:
            object_all &= is_obj
    obj = union_all & object_any if occlusion_aware else object_all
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
        logger.info("VisualHullReconstructor: %d^3 voxels of %.3f m", self.grid.n, self.grid.voxel_m)

    def carve(self, views: Sequence[ViewInput], T_base_wrist: Mat4) -> HullOccupancy:
        return carve(self.grid, views, T_base_wrist, occlusion_aware=self.cfg.occlusion_aware)

    def reconstruct(self, frame: StereoFrame, obs: Observation) -> ReconstructionResult:
        """Carve, take the surface voxels, filter and score (~3 ms for two 640x480 views, one core).

        Empty result with a reason for missing or empty masks, no valid wrist pose, or a hull with
        too few points (masks that do not intersect). Raises ``ReconstructionInputError`` for a
        mask whose size differs from its calibration.
        """
        views, reason = gather_views(frame, obs)
        if not views:
            return ReconstructionResult.empty(reason)
        T_base_wrist, reason = wrist_pose(obs)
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
