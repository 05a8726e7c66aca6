"""Config sections of the cameras and the perception chain (detection, reconstruction, grasps)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from handover.configbase import Section


class CameraConfig(Section):
    name: str = Field(min_length=1)
    serial: str = ""  # RealSense serial number (live cameras)
    width: int = Field(default=640, ge=64, le=3840)
    height: int = Field(default=480, ge=48, le=2160)
    fps: float = Field(default=30.0, gt=0, le=120)
    depth: bool = False  # also stream aligned depth (for the depth baseline)
    # YAML file with K (3x3), dist, width, height and T_base_cam (4x4); empty: built-in (sim/scripted).
    calibration: str = ""


def _default_views() -> list[CameraConfig]:
    return [CameraConfig(name="left"), CameraConfig(name="right")]


class CamerasConfig(Section):
    type: Literal["scripted", "sim", "realsense", "recording"] = "scripted"
    views: list[CameraConfig] = Field(default_factory=_default_views, min_length=1, max_length=8)
    # Frames of the views whose capture times differ by more than this are not paired.
    sync_tolerance_s: float = Field(default=0.02, gt=0, le=1.0)
    # A camera that delivers no frame for this long is a hardware fault.
    frame_timeout_s: float = Field(default=2.0, gt=0, le=30)

    @model_validator(mode="after")
    def _unique(self) -> "CamerasConfig":
        names = [v.name for v in self.views]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")
        return self


class TriangulationConfig(Section):
    # The paper's check: the object centroid reprojects within 5 px in each view.
    max_reprojection_px: float = Field(default=5.0, gt=0, le=100)


class ReconstructionConfig(Section):
    type: Literal["visual_hull", "depth", "stereoho"] = "visual_hull"
    cube_m: float = Field(default=0.52, gt=0.05, le=2.0)  # grid side, centred on the wrist
    voxel_m: float = Field(default=0.01, gt=0.001, le=0.1)
    # Keep-best tracking: keep a new reconstruction when its quality (sum of IoUs) beats the kept
    # one or reaches this threshold (the reference: 4 IoUs, >= 2.1).
    keep_quality: float = Field(default=2.1, ge=0)
    reset_after_failures: int = Field(default=10, ge=1, le=1000)
    weights: str = ""  # StereoHO checkpoint path
    device: Literal["cpu", "cuda"] = "cpu"


class GraspConfig(Section):
    num_candidates: int = Field(default=200, ge=1, le=5000)
    max_width_m: float = Field(default=0.085, gt=0, le=0.3)  # Robotiq 2F-85 stroke
    width_margin_m: float = Field(default=0.01, ge=0, le=0.05)
    friction_coeff: float = Field(default=0.5, gt=0, le=2.0)
    finger_depth_m: float = Field(default=0.04, gt=0, le=0.2)
    # Hand-clearance box in the grasp frame (the reference: x +-0.035, y +-0.01, z -0.15..0.20).
    clearance_half_x_m: float = Field(default=0.035, gt=0, le=0.3)
    clearance_half_y_m: float = Field(default=0.01, gt=0, le=0.3)
    clearance_z_min_m: float = Field(default=-0.15, ge=-1.0, le=0)
    clearance_z_max_m: float = Field(default=0.20, ge=0, le=1.0)
    # Selection: cost = position distance + rotation_weight * angle; switch only if better by this.
    rotation_weight_m_per_rad: float = Field(default=0.05, ge=0, le=1.0)
    hysteresis_m: float = Field(default=0.02, ge=0, le=0.5)


class PerceptionConfig(Section):
    # scripted: a scripted person (no images are read); sim: simulator ground truth;
    # rgb: MediaPipe hands + object segmentation on real images.
    type: Literal["scripted", "sim", "rgb"] = "scripted"
    triangulation: TriangulationConfig = TriangulationConfig()
    reconstruction: ReconstructionConfig = ReconstructionConfig()
    grasps: GraspConfig = GraspConfig()
