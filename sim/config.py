"""The simulated cells' config sections: the MuJoCo cell (``sim``) and the scripted person (``scripted``).

Every field has a default that gives the benchmark's cell, so ``SimConfig()`` is a complete cell.
Distances in m, times in s, masses in kg, forces in N; positions in the base frame (the UR base at
the origin on the table top, x towards the person, z up).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from core.configbase import Section

Vec3 = list[float]

OBJECT_NAMES = ("small_white_cup", "red_cup", "beer_cup", "wine_glass", "tea_box", "cracker_box", "screwdriver",
                "bottle")
ObjectName = Literal["small_white_cup", "red_cup", "beer_cup", "wine_glass", "tea_box", "cracker_box", "screwdriver",
                     "bottle"]
Style = Literal["hold", "sway", "never", "withdraw"]


def _default_locations() -> list[Vec3]:
    # Object centres in front of the robot, reachable by the UR5 with the gripper approaching
    # horizontally from the robot's side and a 15 cm standoff (checked by tests/sim).
    return [[0.60, 0.15, 0.30], [0.60, 0.0, 0.40], [0.55, -0.15, 0.30]]


class SimConfig(Section):
    # -- the trial (handover sim and bench set these per configuration: handover.simrun.trial_config) -
    object: ObjectName = "small_white_cup"
    filled: bool = False  # containers only: 90 % full of rice
    location: int | None = Field(default=None, ge=0, le=7)  # index into locations_m; None: from the seed
    style: Style = "hold"
    # -- physics ----------------------------------------------------------------------------------
    # Fixed step, paced to the wall clock (time.monotonic) on the world thread.
    physics_dt_s: float = Field(default=0.002, ge=0.0005, le=0.01)
    # When the world thread is this far behind the wall clock it logs and continues from now
    # (sim time then lags wall time by the skipped amount; the person's script runs on sim time).
    max_lag_s: float = Field(default=0.1, gt=0, le=5)
    # -- cameras ----------------------------------------------------------------------------------
    # Frame rate of every simulated view (renders cost ~15-25 ms each on a CPU); None: the view's fps.
    camera_fps: float | None = Field(default=10.0, gt=0, le=60)
    # False: skip the RGB render (frames carry a grey image) and render the segmentation only;
    # the ground-truth observer needs only the masks.
    render_rgb: bool = True
    # Aligned z-depth in every frame (CameraFrame.depth_m), read from the segmentation render at
    # ~1-2 ms; 0 on transparent objects (alpha < 1), as a D435i reads nothing on glass.
    render_depth: bool = True
    # A mask with fewer pixels than this counts as not seen (a sliver behind the gripper).
    mask_min_pixels: int = Field(default=30, ge=1, le=100000)
    # -- the person -------------------------------------------------------------------------------
    start_m: Vec3 = Field(default=[1.00, 0.0, 0.35], min_length=3, max_length=3)
    locations_m: list[Vec3] = Field(default_factory=_default_locations, min_length=1, max_length=8)
    delay_s: float = Field(default=0.5, ge=0, le=60)  # standing at the start line before moving
    approach_speed_mps: float = Field(default=0.4, gt=0, le=3)
    # Seeded randomisation of each trial: location offset (per axis, uniform +-), start delay (+-),
    # approach speed (relative +-).
    jitter_m: float = Field(default=0.02, ge=0, le=0.2)
    jitter_s: float = Field(default=0.3, ge=0, le=10)
    jitter_speed: float = Field(default=0.1, ge=0, le=0.5)
    sway_m: float = Field(default=0.03, ge=0, le=0.3)  # style sway: lateral amplitude
    sway_hz: float = Field(default=0.4, gt=0, le=5)
    # style withdraw: the person pulls the object back once the TCP comes this close to it ...
    withdraw_trigger_m: float = Field(default=0.30, gt=0, le=2)
    # ... and moves it this far back towards the start line.
    withdraw_distance_m: float = Field(default=0.35, gt=0, le=2)
    # The person lets go once both finger pads press on the object with at least this force for
    # release_delay_s (a person's reaction to the pull), then withdraws the hand.
    release_force_n: float = Field(default=5.0, gt=0, le=200)
    release_delay_s: float = Field(default=0.15, ge=0, le=5)
    # ... or at once when, with the gripper holding, the arm pulls the object this hard (N).
    release_pull_n: float = Field(default=8.0, gt=0, le=500)
    hand_withdraw_speed_mps: float = Field(default=0.4, gt=0, le=3)
    # -- gripper (Robotiq 2F-85) ------------------------------------------------------------------
    grip_force_n: float = Field(default=40.0, gt=1, le=235)  # per finger (the 2F-85: 20-235 N)
    finger_friction: float = Field(default=1.2, gt=0, le=3)
    # The gripper reports an object when both pads touch it with at least this force.
    grasp_detect_force_n: float = Field(default=2.0, gt=0, le=200)
    # -- scoring ----------------------------------------------------------------------------------
    fill_ratio: float = Field(default=0.9, gt=0, le=1)
    fill_density_kg_m3: float = Field(default=800.0, gt=0, le=3000)  # rice
    # A filled container delivered within this tilt keeps all its content; the ratio falls
    # linearly to 0 at spill_tilt_deg (the worst tilt from the handover to the end of the trial).
    upright_tilt_deg: float = Field(default=30.0, gt=0, le=90)
    spill_tilt_deg: float = Field(default=90.0, gt=0, le=180)

    @model_validator(mode="after")
    def _check(self) -> "SimConfig":
        if self.location is not None and self.location >= len(self.locations_m):
            raise ValueError(f"location {self.location} is not an index into locations_m (0..{len(self.locations_m) - 1})")
        if self.spill_tilt_deg <= self.upright_tilt_deg:
            raise ValueError("spill_tilt_deg must be above upright_tilt_deg")
        return self


class ScriptedConfig(Section):
    """A scripted person for the dry run without a simulator (cameras.type: scripted).

    The person brings the object from ``start_m`` to ``handover_m`` at ``speed_mps``, holds it (or
    sways by ``sway_m``) and lets go once the gripper holds it. ``behaviour`` picks a script.
    """

    behaviour: Literal["hold", "sway", "never", "withdraw"] = "hold"
    start_m: list[float] = Field(default=[1.00, 0.0, 0.35], min_length=3, max_length=3)
    handover_m: list[float] = Field(default=[0.62, 0.0, 0.35], min_length=3, max_length=3)
    speed_mps: float = Field(default=0.5, gt=0, le=3)
    delay_s: float = Field(default=0.5, ge=0, le=60)
    sway_m: float = Field(default=0.03, ge=0, le=0.3)
    sway_hz: float = Field(default=0.5, gt=0, le=5)
    object_width_m: float = Field(default=0.07, gt=0, le=0.3)
    # withdraw: the person pulls the object back this long after the arm starts to approach.
    withdraw_after_s: float = Field(default=1.0, ge=0, le=60)
