"""The one typed config schema of the whole system, loaded from YAML.

``load_config(path, overrides)`` reads a YAML file, applies ``--set key.path=value`` overrides and
validates everything at once. Any problem raises ``ConfigError`` with one sentence naming the file,
the key path, the value and what is allowed; the CLI turns it into exit code 2.
"""

from __future__ import annotations

import logging
import typing
from collections.abc import Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import Field, ValidationError, model_validator

from calibration.config import CalibrationConfig
from control.config import (ControlConfig, GripperConfig, RobotConfig, SafetyConfig, SimGripperConfig,
                            SimRobotConfig)
from core.configbase import Section, backend_classes, prune
from core.errors import ConfigError
from handover import interrupts
from perception.config import CamerasConfig, PerceptionConfig, ScriptedCamerasConfig
from sim.config import ScriptedConfig, SimConfig

log = logging.getLogger(__name__)

PoseVec = list[float]

DEFAULT_CONFIG_NAME = "default.yaml"


class TaskConfig(Section):
    """The handover task: distances, tolerances and timeouts of the state machine."""

    # The paper's standoff: 15 cm back from the grasp along its approach axis.
    standoff_m: float = Field(default=0.15, ge=0.02, le=0.5)
    # The paper's rule: abort when for this long no hand-object pair is seen in both views or the
    # triangulation check fails.
    no_object_timeout_s: float = Field(default=10.0, gt=0, le=600)
    # A perception result older than this never moves the arm: the arm holds. (The control
    # thread's watchdog, safety.setpoint_max_age_s, stops a tracking arm on the same age.)
    target_max_age_s: float = Field(default=0.3, gt=0, le=10)
    # Holding on a stale target for this long aborts the trial.
    stale_timeout_s: float = Field(default=3.0, gt=0, le=60)
    # Close the gripper when the TCP is within these tolerances of the selected grasp.
    grasp_pos_tol_m: float = Field(default=0.012, gt=0, le=0.1)
    grasp_rot_tol_rad: float = Field(default=0.15, gt=0, le=1.0)
    # A move (standoff, retract, deliver, home) has arrived when within these tolerances.
    reach_pos_tol_m: float = Field(default=0.02, gt=0, le=0.2)
    reach_rot_tol_rad: float = Field(default=0.15, gt=0, le=1.0)
    # The target counts as stable (standoff -> grasping) when it moves slower than this ...
    stable_speed_mps: float = Field(default=0.08, gt=0, le=2)
    # ... for this long.
    stable_time_s: float = Field(default=0.3, ge=0, le=10)
    # A gripper that closes on nothing opens, backs off to the standoff and tries again this often.
    max_grasp_retries: int = Field(default=2, ge=0, le=10)
    # The object counts as withdrawn when it is this much farther from the robot base than the
    # nearest it has been during the approach.
    withdraw_m: float = Field(default=0.15, gt=0, le=2)
    # Time limits of the phases; exceeding one aborts with the phase named.
    approach_timeout_s: float = Field(default=15.0, gt=0, le=600)
    grasp_timeout_s: float = Field(default=8.0, gt=0, le=600)
    move_timeout_s: float = Field(default=15.0, gt=0, le=600)
    # A whole trial (from waiting for the object to the release) may take at most this long.
    trial_timeout_s: float = Field(default=60.0, gt=0, le=3600)
    # Where the object is put down (TCP pose, UR pose vector, base frame). With
    # keep_grasp_orientation only its position is used, so a container stays as upright as it was held.
    # The default stands 0.45 m out to the side, so the straight carry from the handover zone stays
    # clear of the cylinder round the base axis where the UR's shoulder offset has no IK solution.
    delivery_pose: PoseVec = Field(default=[0.45, -0.45, 0.20, 0.0, 3.1416, 0.0], min_length=6, max_length=6)
    keep_grasp_orientation: bool = True
    # With the held object's reconstruction, the TCP goes down until the object's lowest point is
    # this far above the table top at table_z_m (base frame), instead of delivery_pose's height.
    # The lowest reconstructed point clear of the hand (see handover.fsm.lowest_object_z) lies
    # 0.5-2 cm below the real foot in the sim, so the foot is that much higher: the guarded
    # descent below finds the table from here.
    place_clearance_m: float = Field(default=0.005, ge=0, le=0.3)
    # The guarded set-down, on a robot that reports its TCP force: from the pose above, the TCP goes
    # down at place_speed_factor of control.limits.max_speed_mps until the table pushes back by
    # place_contact_force_n (against the reading when the carry started), at most place_search_m
    # below where the reconstruction puts the foot on the table; then the fingers open. Opening 1-3 cm above the table (the foot's
    # error) let a light 80 mm cup in the 85 mm gripper fall and tip over one release in four
    # (sim). 0 N: open at the pose above, as without a force reading.
    place_contact_force_n: float = Field(default=5.0, ge=0, le=100)
    place_search_m: float = Field(default=0.04, ge=0, le=0.2)
    place_speed_factor: float = Field(default=0.2, gt=0, le=1)
    # After letting go (or after an abort with the fingers round the object), the first this far
    # back along the approach axis also goes at place_speed_factor: the pads' length.
    backout_slow_m: float = Field(default=0.05, ge=0, le=0.3)
    table_z_m: float = Field(default=0.0, ge=-1.0, le=1.0)
    # Where the arm waits and returns to (TCP pose, UR pose vector, base frame).
    home_pose: PoseVec = Field(default=[0.45, 0.0, 0.40, 1.2092, 1.2092, 1.2092], min_length=6, max_length=6)
    # After grasping, the retract goes back to the standoff distance (the paper) and up by this.
    retract_lift_m: float = Field(default=0.05, ge=0, le=0.5)
    # The carry starts once the retract is this close to its end (m): the arm blends into the
    # carry instead of braking to the standoff first. The object has then backed out of the hand
    # by the standoff distance less this (10 cm with the defaults).
    retract_blend_m: float = Field(default=0.05, ge=0, le=0.3)
    # The grasp approach takes over this close to the standoff (m) when the target has already
    # been stable for stable_time_s on the way there: the arm turns onto the approach axis
    # without braking to a stop at the standoff first. An unstable target still waits there.
    standoff_blend_m: float = Field(default=0.04, ge=0, le=0.1)
    # The state machine's decision rate.
    tick_hz: float = Field(default=50.0, gt=1, le=500)


class RunConfig(Section):
    trials: int = Field(default=1, ge=1, le=10000)
    out_dir: str = "runs"
    seed: int = 0
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    # Threads of numpy's BLAS (OpenBLAS) while the runtime runs; None leaves the library's own
    # (one per core). The runtime's matrix products are small (points x 3 by 3 x 3): a pool only
    # spins after each, taking the cores from the control, perception and render threads.
    blas_threads: int | None = Field(default=1, ge=1, le=256)


class HandoverConfig(Section):
    """The whole system's config: one file, every section validated together."""

    run: RunConfig = RunConfig()
    task: TaskConfig = TaskConfig()
    cameras: CamerasConfig = ScriptedCamerasConfig()
    perception: PerceptionConfig = PerceptionConfig()
    robot: RobotConfig = SimRobotConfig()
    gripper: GripperConfig = SimGripperConfig()
    control: ControlConfig = ControlConfig()
    safety: SafetyConfig = SafetyConfig()
    scripted: ScriptedConfig = ScriptedConfig()
    sim: SimConfig = SimConfig()
    calibration: CalibrationConfig = CalibrationConfig()

    @model_validator(mode="after")
    def _consistent(self) -> "HandoverConfig":
        box = self.safety.workspace
        for key in ("delivery_pose", "home_pose"):
            p = getattr(self.task, key)[:3]
            if any(v < lo or v > hi for v, lo, hi in zip(p, box.min_m, box.max_m)):
                raise ValueError(f"task.{key} position {p} lies outside safety.workspace {box.min_m}..{box.max_m}")
        return self


def default_config_path() -> Path:
    """The embedded default: the simulated cell (config/default.yaml of the source tree)."""
    here = Path(__file__).resolve().parent.parent / "config" / DEFAULT_CONFIG_NAME
    if here.is_file():
        return here
    return Path(str(resources.files("handover") / DEFAULT_CONFIG_NAME))


def parse_override(text: str) -> tuple[list[str], Any]:
    """``key.path=value`` to (path, value); the value is parsed as YAML (``0.2``, ``[1, 2]``, ``true``)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected key.path=value")
    key, raw = text.split("=", 1)
    path = [p for p in key.strip().split(".") if p]
    if not path:
        raise ConfigError(f"--set {text!r}: the key path is empty")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {key}: value {raw!r} is not valid YAML ({exc.__class__.__name__})") from None
    return path, value


def _apply_override(data: dict[str, Any], path: list[str], value: Any, origin: str) -> None:
    node: Any = data
    for i, part in enumerate(path[:-1]):
        child = node.get(part) if isinstance(node, dict) else None
        if child is None:
            child = {}
            node[part] = child
        if not isinstance(child, dict):
            raise ConfigError(f"{origin}: {'.'.join(path[: i + 1])} is a value, not a section")
        node = child
    node[path[-1]] = value


def _walk(loc: tuple[Any, ...]) -> tuple[list[str], dict[str, str]]:
    """A pydantic error location as config keys: the key path without the backend tags pydantic
    puts after each section with several backends, and ``{section path: its backend type}``."""
    model: Any = HandoverConfig
    keys: list[str] = []
    types: dict[str, str] = {}
    parts = [p for p in loc if p != "__root__"]
    i = 0
    while i < len(parts):
        part = parts[i]
        keys.append(str(part))
        i += 1
        field = model.model_fields.get(part) if isinstance(model, type) and issubclass(model, Section) else None
        if field is None:
            model = None
            continue
        ann = field.annotation
        if typing.get_origin(ann) is list and i < len(parts) and isinstance(parts[i], int):
            keys.append(str(parts[i]))
            i += 1
            ann = typing.get_args(ann)[0]
        classes = backend_classes(ann)
        if classes is not None:
            if i < len(parts) and parts[i] in classes:  # the tag of the backend the error is in
                types[".".join(keys)] = str(parts[i])
                model = classes[str(parts[i])]
                i += 1
            else:
                model = None
            continue
        model = ann
    return keys, types


def _section_class(dotted: str, types: dict[str, str]) -> Any:
    """The class of the section at ``dotted`` (its backend's, where ``types`` names it), or None."""
    model: Any = HandoverConfig
    path: list[str] = []
    for part in [p for p in dotted.split(".") if p]:
        path.append(part)
        if part.isdigit():
            continue
        field = model.model_fields.get(part) if isinstance(model, type) and issubclass(model, Section) else None
        if field is None:
            return None
        ann = field.annotation
        if typing.get_origin(ann) is list:
            ann = typing.get_args(ann)[0]
        classes = backend_classes(ann)
        if classes is not None:
            ann = classes.get(types.get(".".join(path), ""))
        if not (isinstance(ann, type) and issubclass(ann, Section)):
            return None
        model = ann
    return model


def _format_error(err: Mapping[str, Any], origin: str, keys: list[str], types: dict[str, str]) -> str:
    loc = ".".join(keys)
    kind = err.get("type", "")
    value = err.get("input")
    if kind == "extra_forbidden":
        parent = loc.rsplit(".", 1)[0] if "." in loc else ""
        model = _section_class(parent, types)
        allowed = sorted(model.model_fields) if model is not None else []
        where = f" in {parent}" if parent else ""
        if parent in types:
            where += f" (type {types[parent]})"
        return f"{origin}: unknown key {loc!r}{where}; allowed keys: {', '.join(allowed)}"
    if kind == "union_tag_invalid":
        ctx = err.get("ctx") or {}
        tags = str(ctx.get("expected_tags", "")).replace("'", "")
        return f"{origin}: {loc}.type = {ctx.get('tag')!r}: not a backend of {loc}; use one of {tags}"
    msg = str(err.get("msg", "invalid value"))
    msg = msg.replace("Value error, ", "")
    if loc:
        return f"{origin}: {loc} = {value!r}: {msg[0].lower() + msg[1:]}"
    return f"{origin}: {msg}"


def _error_origin(loc: list[str], override_paths: list[list[str]], origin: str) -> str:
    """``--set KEY`` when a command-line override made the error at ``loc`` (it set that key, a
    section holding it, or a key below an unknown one), else the config file."""
    for path in override_paths:
        n = min(len(path), len(loc))
        if loc and path[:n] == loc[:n]:
            return f"--set {'.'.join(path)}"
    return origin


def _drop_other_backends(data: dict[str, Any], override_paths: list[list[str]]) -> None:
    """A ``--set SECTION.type=...`` that changes a section's backend drops the file's keys of that
    section the new backend does not have (the command line's own keys stay, to be validated)."""
    for path in override_paths:
        if len(path) < 2 or path[-1] != "type":
            continue
        parent = _section_class(".".join(path[:-2]), {})
        field = parent.model_fields.get(path[-2]) if parent is not None else None
        classes = backend_classes(field.annotation) if field is not None else None
        section = _node(data, path[:-1])
        if not isinstance(section, dict) or classes is None or section.get("type") not in classes:
            continue
        cls = classes[section["type"]]
        n = len(path) - 1  # the keys the command line sets in this section stay
        own = frozenset(p[n] for p in override_paths if p[:n] == path[:-1] and len(p) > n)
        dropped = prune(section, cls, keep=own)
        if dropped:
            log.info("--set %s=%s: %s's keys of another backend are left out: %s", ".".join(path), section["type"],
                     ".".join(path[:-1]), ", ".join(dropped))


def _node(data: Any, path: list[str]) -> Any:
    for part in path:
        if not isinstance(data, dict):
            return None
        data = data.get(part)
    return data


def load_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> HandoverConfig:
    """Load, override and validate. Reads one file; raises ``ConfigError`` (never a traceback-worthy error)."""
    cfg_path = Path(path) if path is not None else default_config_path()
    origin = str(cfg_path)
    if not cfg_path.is_file():
        raise ConfigError(f"config file {origin} does not exist")
    try:
        data = yaml.safe_load(cfg_path.read_text(encoding="utf-8"))
        if data is None:  # empty, or comments only: say so rather than run defaults silently
            log.warning("config file %s is empty: every key takes its built-in default (config/lab.yaml lists them "
                        "all)", origin)
            data = {}
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {origin} cannot be read: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ConfigError(f"config file {origin} is not valid YAML{where}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {origin}: the top level must be a mapping of sections")
    overrides = list(overrides)
    for text in overrides:
        key_path, value = parse_override(text)
        _apply_override(data, key_path, value, f"--set {'.'.join(key_path)}")
    override_paths = [parse_override(o)[0] for o in overrides]
    _drop_other_backends(data, override_paths)
    try:
        cfg = HandoverConfig.model_validate(data)
    except ValidationError as exc:
        messages = []
        for err in exc.errors():
            keys, types = _walk(tuple(err.get("loc", ())))
            messages.append(_format_error(err, _error_origin(keys, override_paths, origin), keys, types))
        if len(messages) == 1:
            raise ConfigError(messages[0]) from None
        raise ConfigError(f"{len(messages)} config problems: " + "; ".join(messages)) from None
    log.debug("loaded config %s with %d overrides", origin, len(overrides))
    return cfg


def dump_config(cfg: HandoverConfig) -> str:
    """The resolved config as YAML (written into every run folder). A signal meanwhile is raised
    after the dump: pydantic would swallow one raised in its union discriminators."""
    with interrupts.deferred():
        return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
