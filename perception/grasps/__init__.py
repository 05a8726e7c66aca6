"""Grasp planning on the object cloud (antipodal sampler, hand filter) and grasp selection."""

from perception.grasps.antipodal import AntipodalPlanner, Candidates
from perception.grasps.frames import FLIP_Z, box_distance_m, grasps_in_base, points_in_box
from perception.grasps.normals import estimate_normals
from perception.grasps.selection import GraspChoice, GraspSelector, SelectionResult

__all__ = [
    "FLIP_Z",
    "AntipodalPlanner",
    "Candidates",
    "GraspChoice",
    "GraspSelector",
    "SelectionResult",
    "box_distance_m",
    "estimate_normals",
    "grasps_in_base",
    "points_in_box",
]
