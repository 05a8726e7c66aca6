"""Opening width <-> Robotiq position register, over the calibrated open and closed positions."""

from __future__ import annotations

from control.config import RobotiqURCapConfig


def width_from_pos(pos: int, cfg: RobotiqURCapConfig) -> float:
    """Finger opening in m for register position ``pos`` (0 is open), clipped to the stroke."""
    frac = (cfg.closed_pos - pos) / (cfg.closed_pos - cfg.open_pos)
    return cfg.stroke_m * min(1.0, max(0.0, frac))


def pos_from_width(width_m: float, cfg: RobotiqURCapConfig) -> int:
    """Register position for an opening of ``width_m`` (clipped to the calibrated range)."""
    frac = min(1.0, max(0.0, width_m / cfg.stroke_m))
    return int(round(cfg.closed_pos - frac * (cfg.closed_pos - cfg.open_pos)))
