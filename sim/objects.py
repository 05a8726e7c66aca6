"""The objects a simulated person hands over: the CORSMAL containers and a few everyday items.

Each object is a set of primitives in its own frame: origin at the centre of its base, z up,
x its depth (along the robot's approach when it is handed over), y its width (the gripper's
closing direction). Sizes are realistic; containers are solid for contact (the content is an
invisible mass inside, so the centre of mass moves as it would).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Robotiq 2F-85 stroke: an object is graspable across a width below this.
GRIPPER_STROKE_M = 0.085


@dataclass(frozen=True)
class Part:
    """One primitive of an object: MuJoCo geom ``type`` with its ``size`` at ``pos`` (object frame)."""

    type: str  # "cylinder" (size: radius, half height), "box" (half sizes), "capsule" (radius, half length)
    size: tuple[float, ...]
    pos: tuple[float, float, float]
    mass_kg: float


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    geometry: str  # cylinder, tapered_cup, wine_glass, box, screwdriver, bottle
    size_m: tuple[float, float, float]  # bounding box: depth x, width y, height z
    empty_mass_kg: float
    fill_capacity_kg: float  # content mass when filled (rice at the configured ratio); 0: not a container
    is_container: bool
    graspable_widths_m: tuple[float, ...]  # widths the 2F-85 can close across (m)
    rgba: tuple[float, float, float, float]
    parts: tuple[Part, ...]
    # The content when filled: a cylinder (radius, height) standing on the inner bottom at this height.
    inner_radius_m: float = 0.0
    inner_height_m: float = 0.0
    inner_bottom_m: float = 0.0

    @property
    def height_m(self) -> float:
        return self.size_m[2]

    @property
    def centre_m(self) -> tuple[float, float, float]:
        """The centre of the bounding box in the object frame (the 'true object centre')."""
        return (0.0, 0.0, self.size_m[2] / 2.0)

    def fill_mass_kg(self, ratio: float, density_kg_m3: float) -> float:
        if not self.is_container:
            return 0.0
        return math.pi * self.inner_radius_m ** 2 * self.inner_height_m * ratio * density_kg_m3


WALL_M = 0.002  # container wall and bottom thickness
RICE_KG_M3 = 800.0
FILL_RATIO = 0.9


def _cup(name: str, diameter: float, height: float, mass: float, rgba: tuple[float, float, float, float],
         geometry: str = "cylinder") -> ObjectSpec:
    r = diameter / 2.0
    inner_r, inner_h = r - WALL_M, height - WALL_M
    spec = ObjectSpec(
        name=name, geometry=geometry, size_m=(diameter, diameter, height), empty_mass_kg=mass, fill_capacity_kg=0.0,
        is_container=True, graspable_widths_m=(diameter,), rgba=rgba,
        parts=(Part("cylinder", (r, height / 2.0), (0.0, 0.0, height / 2.0), mass),),
        inner_radius_m=inner_r, inner_height_m=inner_h, inner_bottom_m=WALL_M,
    )
    return _with_capacity(spec)


def _with_capacity(spec: ObjectSpec) -> ObjectSpec:
    from dataclasses import replace

    return replace(spec, fill_capacity_kg=spec.fill_mass_kg(FILL_RATIO, RICE_KG_M3))


def _wine_glass() -> ObjectSpec:
    bowl_r, bowl_h, stem_h, foot_r, foot_h = 0.035, 0.08, 0.07, 0.032, 0.004
    h = foot_h + stem_h + bowl_h
    spec = ObjectSpec(
        name="wine_glass", geometry="wine_glass", size_m=(2 * bowl_r, 2 * bowl_r, h), empty_mass_kg=0.02,
        fill_capacity_kg=0.0, is_container=True, graspable_widths_m=(2 * bowl_r, 0.008), rgba=(0.85, 0.9, 0.95, 0.55),
        parts=(
            Part("cylinder", (foot_r, foot_h / 2), (0.0, 0.0, foot_h / 2), 0.006),
            Part("cylinder", (0.004, stem_h / 2), (0.0, 0.0, foot_h + stem_h / 2), 0.004),
            Part("cylinder", (bowl_r, bowl_h / 2), (0.0, 0.0, foot_h + stem_h + bowl_h / 2), 0.010),
        ),
        inner_radius_m=bowl_r - WALL_M, inner_height_m=bowl_h - WALL_M, inner_bottom_m=foot_h + stem_h + WALL_M,
    )
    return _with_capacity(spec)


def _box(name: str, depth: float, width: float, height: float, mass: float,
         rgba: tuple[float, float, float, float]) -> ObjectSpec:
    widths = tuple(w for w in (width, depth) if w < GRIPPER_STROKE_M)
    return ObjectSpec(
        name=name, geometry="box", size_m=(depth, width, height), empty_mass_kg=mass, fill_capacity_kg=0.0,
        is_container=False, graspable_widths_m=widths, rgba=rgba,
        parts=(Part("box", (depth / 2, width / 2, height / 2), (0.0, 0.0, height / 2), mass),),
    )


def _screwdriver() -> ObjectSpec:
    handle_r, handle_h, shaft_r, shaft_h = 0.015, 0.10, 0.003, 0.10
    return ObjectSpec(
        name="screwdriver", geometry="screwdriver", size_m=(2 * handle_r, 2 * handle_r, handle_h + shaft_h),
        empty_mass_kg=0.06, fill_capacity_kg=0.0, is_container=False, graspable_widths_m=(2 * handle_r, 2 * shaft_r),
        rgba=(0.9, 0.75, 0.1, 1.0),
        parts=(
            Part("cylinder", (handle_r, handle_h / 2), (0.0, 0.0, handle_h / 2), 0.045),
            Part("cylinder", (shaft_r, shaft_h / 2), (0.0, 0.0, handle_h + shaft_h / 2), 0.015),
        ),
    )


def _bottle() -> ObjectSpec:
    r, body_h, neck_r, neck_h = 0.0325, 0.15, 0.013, 0.05
    spec = ObjectSpec(
        name="bottle", geometry="bottle", size_m=(2 * r, 2 * r, body_h + neck_h), empty_mass_kg=0.03,
        fill_capacity_kg=0.0, is_container=True, graspable_widths_m=(2 * r, 2 * neck_r), rgba=(0.3, 0.7, 0.4, 0.9),
        parts=(
            Part("cylinder", (r, body_h / 2), (0.0, 0.0, body_h / 2), 0.024),
            Part("cylinder", (neck_r, neck_h / 2), (0.0, 0.0, body_h + neck_h / 2), 0.006),
        ),
        inner_radius_m=r - WALL_M, inner_height_m=body_h - WALL_M, inner_bottom_m=WALL_M,
    )
    return _with_capacity(spec)


OBJECTS: dict[str, ObjectSpec] = {
    # CORSMAL containers (sizes of the benchmark's cups and glass; the red cup's taper is a cylinder).
    "small_white_cup": _cup("small_white_cup", 0.07, 0.08, 0.006, (0.95, 0.95, 0.93, 1.0)),
    "red_cup": _cup("red_cup", 0.08, 0.12, 0.012, (0.85, 0.1, 0.1, 1.0), geometry="tapered_cup"),
    "beer_cup": _cup("beer_cup", 0.07, 0.16, 0.015, (0.8, 0.85, 0.9, 0.7)),
    "wine_glass": _wine_glass(),
    # Everyday items: the cracker box is wider than the 2F-85 opens, except across its 6 cm.
    "tea_box": _box("tea_box", 0.125, 0.07, 0.13, 0.10, (0.2, 0.45, 0.75, 1.0)),
    "cracker_box": _box("cracker_box", 0.16, 0.06, 0.21, 0.41, (0.85, 0.65, 0.2, 1.0)),
    "screwdriver": _screwdriver(),
    "bottle": _bottle(),
}


def get_object(name: str) -> ObjectSpec:
    try:
        return OBJECTS[name]
    except KeyError:
        raise ValueError(f"unknown object {name!r}; known: {', '.join(OBJECTS)}") from None
