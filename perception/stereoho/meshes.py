"""Triangle meshes to ground truth: OBJ reading, hole closing, surface sampling and T-SDFs.

The T-SDF of a mesh on the model's grid: the unsigned distance is the distance to a dense sample
of the surface (spacing a quarter voxel, so the error is below ~0.15 voxel); the sign comes from a
flood fill of the voxels away from the surface, from the cube's border: what the fill cannot reach
is inside. Open meshes (MANO's wrist opening) are closed first by a fan over each boundary loop.
No mesh library is needed (scipy only). ~1-3 s for a 128^3 grid; datasets cache the results.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from core.errors import InputError
from perception.stereoho.geometry import grid_points


def read_obj(path: str | Path) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Vertices (N, 3) and triangles (M, 3) of a Wavefront OBJ (polygons are fanned; 1-based or negative indices)."""
    p = Path(path)
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    try:
        with p.open("r", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("v "):
                    verts.append([float(x) for x in line.split()[1:4]])
                elif line.startswith("f "):
                    idx = []
                    for tok in line.split()[1:]:
                        i = int(tok.split("/")[0])
                        idx.append(i - 1 if i > 0 else len(verts) + i)
                    faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    except FileNotFoundError:
        raise InputError(f"mesh {p} does not exist") from None
    except (OSError, ValueError, IndexError) as exc:
        raise InputError(f"mesh {p} is not a readable OBJ ({exc})") from None
    if not verts or not faces:
        raise InputError(f"mesh {p} has no vertices or faces")
    v = np.asarray(verts, dtype=np.float64)
    fa = np.asarray(faces, dtype=np.int64)
    if fa.min() < 0 or fa.max() >= len(v):
        raise InputError(f"mesh {p}: a face refers to a vertex that does not exist")
    return v, fa


def close_holes(verts: NDArray, faces: NDArray) -> tuple[NDArray, NDArray]:
    """Add a fan of triangles over every boundary loop (edges used by one face only)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    boundary = uniq[counts == 1]
    if boundary.size == 0:
        return verts, faces
    # Boundary loops: connected components of the boundary edges' vertices.
    n = len(verts)
    parent = np.arange(n)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in boundary:
        ra, rb = find(int(a)), find(int(b))
        if ra != rb:
            parent[ra] = rb
    roots = np.array([find(int(a)) for a in boundary[:, 0]])
    new_v = [verts]
    new_f = [faces]
    for k, r in enumerate(np.unique(roots)):
        loop = boundary[roots == r]
        centre = verts[np.unique(loop)].mean(axis=0)
        c = n + k
        new_v.append(centre[None])
        new_f.append(np.column_stack([loop[:, 0], loop[:, 1], np.full(len(loop), c)]))
    return np.concatenate(new_v), np.concatenate(new_f)


def sample_surface(verts: NDArray, faces: NDArray, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """n points area-uniformly on the triangles."""
    tri = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.sum() <= 0:
        raise InputError("mesh has zero surface area")
    pick = rng.choice(len(faces), n, p=area / area.sum())
    r1, r2 = rng.uniform(size=(2, n))
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return np.einsum("nk,nkd->nd", w, tri[pick])


def mesh_tsdf(verts_wrist: NDArray, faces: NDArray, *, cube_m: float, grid: int, truncation_m: float,
              rng: np.random.Generator | None = None) -> NDArray[np.float32]:
    """The mesh's T-SDF (G, G, G) metres on the wrist-frame cube (vertices already in the wrist frame)."""
    rng = rng or np.random.default_rng(0)
    verts, faces = close_holes(np.asarray(verts_wrist, dtype=np.float64), np.asarray(faces, dtype=np.int64))
    voxel = cube_m / grid
    tri = verts[faces]
    area = float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    n = int(np.clip(area / (0.25 * voxel) ** 2, 20_000, 2_000_000))
    surf = np.concatenate([sample_surface(verts, faces, n, rng), verts])
    pts = grid_points(cube_m, grid)
    d, _ = cKDTree(surf).query(pts, distance_upper_bound=truncation_m + voxel)
    d = np.minimum(d, truncation_m + voxel).reshape(grid, grid, grid)
    wall = d < 0.87 * voxel  # voxels the surface passes through (half the voxel diagonal)
    labels, _ = ndimage.label(~wall)
    border = np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(), labels[:, :, [0, -1]].ravel()]))
    outside = np.isin(labels, border[border > 0])
    near_outside = ndimage.binary_dilation(outside, structure=np.ones((3, 3, 3), bool))
    inside = (~wall & ~outside) | (wall & ~near_outside)
    s = np.where(inside, -d, d)
    return np.clip(s, -truncation_m, truncation_m).astype(np.float32)
