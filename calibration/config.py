"""The ``calibration`` config section: capture motion, detection and the quality thresholds.

Until the root config has a ``calibration`` key, ``calibration_section(cfg)`` returns the defaults
below, so every value here is also the tool's default.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from core.configbase import Section, backends


class _Board(Section):
    """The printed board that capture writes into board.yaml. Measure the printed squares with a
    calliper and enter what you measure: a scale error of the print is a depth error of every PnP."""

    squares_x: int = Field(default=5, ge=3, le=100)
    squares_y: int = Field(default=7, ge=3, le=100)
    square_m: float = Field(default=0.04, ge=0.001, le=1.0)


class CharucoBoardConfig(_Board):
    """``board.type: charuco`` (the default fits A4; 4x4 markers have the largest cells, for tripod
    cameras about a metre from the gripper)."""

    type: Literal["charuco"] = "charuco"
    marker_m: float = Field(default=0.03, ge=0.0, le=1.0)
    dictionary: str = "DICT_4X4_50"
    legacy_pattern: bool = False


class ChessboardConfig(_Board):
    """``board.type: chessboard``: plain squares, no markers."""

    type: Literal["chessboard"] = "chessboard"


# The ``calibration.board`` section: one class per board type, chosen by ``type``.
BoardConfig = backends(CharucoBoardConfig, ChessboardConfig)


class CalibrationConfig(Section):
    """Hand-eye calibration (``calibrate-handeye``)."""

    board: BoardConfig = CharucoBoardConfig()

    # --auto: moveL tool speed and acceleration. Slow: the arm moves on its own near a person
    # holding a pendant, and a board on the gripper swings when the arm stops hard.
    move_speed_mps: float = Field(default=0.05, gt=0, le=0.25)
    move_accel_mps2: float = Field(default=0.2, gt=0, le=1.2)
    # After a move, wait this long for the board on the gripper to stop swinging before the image.
    settle_s: float = Field(default=0.8, ge=0, le=10)
    # --auto pose set around the start pose: rotations of +-rotation_deg and +-rotation_deg/2 about
    # each tool axis (plus paired axes), translations up to translation_m; at least 15 poses.
    auto_poses: int = Field(default=20, ge=15, le=60)
    rotation_deg: float = Field(default=25.0, gt=0, le=45)
    translation_m: float = Field(default=0.10, ge=0, le=0.3)
    # A planned pose whose IK solution turns any joint further than this from the current joints is
    # skipped (a wrist flip on the way would swing the board through the cell).
    max_joint_step_rad: float = Field(default=1.2, gt=0, le=3.1416)
    # The TCP may move at most this much between the poses read before and after the image
    # (manual mode: the operator still holds the arm; the sample is refused).
    still_position_mm: float = Field(default=1.0, gt=0, le=20)
    still_rotation_deg: float = Field(default=0.2, gt=0, le=5)
    # Detection: an image with fewer ChArUco corners than this is dropped from the solve.
    min_corners: int = Field(default=8, ge=4, le=500)
    # Fewer usable samples than this is an error (hand-eye needs at least 3; 15-25 is good).
    min_samples: int = Field(default=5, ge=3, le=1000)
    # Outliers: a sample whose board pose in the static frame deviates from the consensus by more
    # than these, or whose corners reproject through the chain worse than this, is left out
    # (the worst one first, then the solve is repeated).
    # A limit is raised to outlier_median_factor x the median residual when most samples are that
    # noisy (the whole set is then suspect, which the summary shows, rather than one sample).
    outlier_position_mm: float = Field(default=5.0, gt=0, le=100)
    outlier_rotation_deg: float = Field(default=2.0, gt=0, le=20)
    outlier_reprojection_px: float = Field(default=2.0, gt=0, le=100)
    outlier_median_factor: float = Field(default=3.0, ge=1.5, le=100)
    # At most this share of the samples may be left out as outliers.
    max_outlier_fraction: float = Field(default=0.3, ge=0, le=0.9)
    # Motion diversity: the RMS spread of the tool orientations about their second principal axis
    # must reach min_axis_spread_deg (else the rotation about one axis is undetermined: an error);
    # below warn_axis_spread_deg, or a total rotation span below warn_span_deg, is a warning.
    min_axis_spread_deg: float = Field(default=1.0, gt=0, le=30)
    warn_axis_spread_deg: float = Field(default=5.0, gt=0, le=45)
    warn_span_deg: float = Field(default=20.0, gt=0, le=180)
    # solve: the refined answer is written only when it predicts the corners of left-out samples
    # better than the closed form, over this many interleaved folds (k-fold held-out prediction).
    holdout_folds: int = Field(default=6, ge=2, le=20)
    # solve warns (with advice on which samples to add) when one standard deviation of the camera's
    # position or rotation along any camera axis, from the reprojection Jacobian, exceeds these.
    warn_position_sd_mm: float = Field(default=0.5, gt=0, le=100)
    warn_rotation_sd_deg: float = Field(default=0.05, gt=0, le=20)
    # `check` fails (exit 1) when the mean position or rotation deviation or the mean reprojection
    # error exceeds these.
    check_position_mm: float = Field(default=3.0, gt=0, le=100)
    check_rotation_deg: float = Field(default=0.5, gt=0, le=20)
    check_reprojection_px: float = Field(default=3.0, gt=0, le=100)
    # `crosscheck`: the two cameras' board positions may disagree by at most this (mean over corners).
    crosscheck_mm: float = Field(default=5.0, gt=0, le=100)
    # `handover doctor` should warn when a calibration file is older than this.
    max_age_days: float = Field(default=30.0, gt=0, le=3650)

    @model_validator(mode="after")
    def _consistent(self) -> "CalibrationConfig":
        if self.warn_axis_spread_deg < self.min_axis_spread_deg:
            raise ValueError(f"warn_axis_spread_deg ({self.warn_axis_spread_deg}) must be at least "
                             f"min_axis_spread_deg ({self.min_axis_spread_deg})")
        return self


def calibration_section(cfg: Any | None) -> CalibrationConfig:
    """``cfg.calibration`` when the root config has that section, else the defaults."""
    section = getattr(cfg, "calibration", None) if cfg is not None else None
    return section if isinstance(section, CalibrationConfig) else CalibrationConfig()
