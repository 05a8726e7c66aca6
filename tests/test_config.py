"""Config: the shipped files load; every bad value is one sentence naming file, key, value, rule."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from core.errors import ConfigError
from handover.config import HandoverConfig, load_config
from core.configbase import Section, backend_classes

ROOT = Path(__file__).resolve().parent.parent


def write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "cell.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_default_and_lab_configs_load() -> None:
    default = load_config(ROOT / "config" / "default.yaml")
    assert default.robot.type == "sim" and default.cameras.type == "sim" and default.perception.type == "sim"
    lab = load_config(ROOT / "config" / "lab.yaml")
    assert lab.robot.type == "ur_rtde" and lab.gripper.type == "robotiq_urcap"
    assert lab.task.standoff_m == pytest.approx(0.15) and lab.task.no_object_timeout_s == pytest.approx(10.0)


def test_no_path_means_the_embedded_default() -> None:
    assert load_config().cameras.type == "sim"


def test_unknown_key_names_file_path_and_allowed_keys(tmp_path: Path) -> None:
    p = write(tmp_path, {"robot": {"type": "ur_rtde", "hots": "10.0.0.1"}})
    with pytest.raises(ConfigError) as err:
        load_config(p)
    msg = str(err.value)
    assert str(p) in msg and "robot.hots" in msg and "host" in msg and "\n" not in msg


def test_wrong_type_names_key_and_value(tmp_path: Path) -> None:
    p = write(tmp_path, {"task": {"standoff_m": "far"}})
    with pytest.raises(ConfigError, match=r"task\.standoff_m = 'far'.*number"):
        load_config(p)


def test_out_of_range_says_what_is_allowed(tmp_path: Path) -> None:
    p = write(tmp_path, {"robot": {"type": "ur_rtde", "servo_gain": 5000}})
    with pytest.raises(ConfigError, match=r"robot\.servo_gain = 5000.*less than or equal to 2000"):
        load_config(p)


def test_nested_list_item_error_has_index(tmp_path: Path) -> None:
    p = write(tmp_path, {"cameras": {"views": [{"name": "left", "fps": -1}]}})
    with pytest.raises(ConfigError, match=r"cameras\.views\.0\.fps = -1"):
        load_config(p)


def test_home_pose_outside_the_workspace_is_rejected(tmp_path: Path) -> None:
    p = write(tmp_path, {"task": {"home_pose": [2.0, 0, 0.4, 0, 3.14, 0]}})
    with pytest.raises(ConfigError, match="home_pose.*outside safety.workspace"):
        load_config(p)


def test_set_overrides_any_key(tmp_path: Path) -> None:
    cfg = load_config(None, ["robot.type=ur_rtde", "robot.host=10.0.0.2", "task.standoff_m=0.2",
                             "safety.workspace.max_m=[0.7, 0.6, 0.8]", "gripper.type=robotiq_urcap", "gripper.port=63000"])
    assert cfg.robot.host == "10.0.0.2" and cfg.task.standoff_m == 0.2
    assert cfg.safety.workspace.max_m == [0.7, 0.6, 0.8] and cfg.gripper.port == 63000


def test_bad_set_is_attributed_to_the_command_line() -> None:
    with pytest.raises(ConfigError, match=r"^--set task\.standoff_m: task\.standoff_m = 9"):
        load_config(None, ["task.standoff_m=9"])
    with pytest.raises(ConfigError, match="expected key.path=value"):
        load_config(None, ["task.standoff_m"])
    with pytest.raises(ConfigError, match="unknown key 'nosuch'"):
        load_config(None, ["nosuch.key=1"])


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML at line"):
        load_config(bad)


def _keys(model: type, node: object, prefix: str = "") -> set[str]:
    """Every key of ``model`` as the file ``node`` chooses its backends (a section with several
    backends: the keys of the one its ``type`` names)."""
    out: set[str] = set()
    for name, field in model.model_fields.items():
        ann = field.annotation
        sub = node.get(name) if isinstance(node, dict) else None
        classes = backend_classes(ann)
        if classes is not None:
            ann = classes[(sub or {}).get("type") or next(iter(classes))]
        if isinstance(ann, type) and issubclass(ann, Section):
            out |= _keys(ann, sub, f"{prefix}{name}.")
        else:
            out.add(prefix + name)
    return out


def _yaml_keys(node: object, prefix: str = "") -> set[str]:
    out: set[str] = set()
    if isinstance(node, dict):
        for k, v in node.items():
            if isinstance(v, dict):
                out |= _yaml_keys(v, f"{prefix}{k}.")
            else:
                out.add(prefix + k)
    return out


def test_lab_yaml_lists_every_key_with_a_comment() -> None:
    text = (ROOT / "config" / "lab.yaml").read_text()
    data = yaml.safe_load(text)
    listed = _yaml_keys(data)
    # The scripted person and the MuJoCo cell are not parts of a real cell.
    schema = {k for k in _keys(HandoverConfig, data) if not k.startswith(("scripted.", "sim."))}
    assert schema - listed == set(), "config/lab.yaml misses keys of its backends"
    assert listed - _keys(HandoverConfig, data) == set(), "config/lab.yaml lists keys its backends do not have"
    for line in text.splitlines():
        stripped = line.strip()
        if stripped and not stripped.startswith("#") and not stripped.startswith("- ") and not stripped.endswith(":"):
            assert "#" in line, f"uncommented key in lab.yaml: {line!r}"


def test_every_problem_is_named_at_once_with_its_own_origin(tmp_path: Path) -> None:
    p = write(tmp_path, {"robot": {"type": "ur_rtde", "servo_gain": 5000}, "task": {"standoff_m": 9},
                         "gripper": {"type": "robotiq_urcap"}})
    with pytest.raises(ConfigError) as err:
        load_config(p, ["gripper.port=0"])
    text = str(err.value)
    assert text.startswith("3 config problems: ") and "more problem" not in text
    assert f"{p}: robot.servo_gain = 5000: input should be less than or equal to 2000" in text
    assert f"{p}: task.standoff_m = 9: input should be less than or equal to 0.5" in text
    assert "--set gripper.port: gripper.port = 0: input should be greater than or equal to 1" in text


def test_a_bad_set_key_is_never_blamed_on_the_file() -> None:
    with pytest.raises(ConfigError, match=r"^--set nosuch\.key: unknown key 'nosuch'") as err:
        load_config(None, ["nosuch.key=1"])
    assert "default.yaml" not in str(err.value)


def test_an_empty_config_file_says_it_runs_the_built_in_defaults(tmp_path: Path,
                                                                 caplog: pytest.LogCaptureFixture) -> None:
    empty = tmp_path / "empty.yaml"
    empty.write_text("# nothing yet\n")
    with caplog.at_level("WARNING"):
        cfg = load_config(empty)
    assert cfg == HandoverConfig()
    assert any(f"config file {empty} is empty" in r.getMessage() and "built-in default" in r.getMessage()
               for r in caplog.records)


@pytest.mark.parametrize("path", sorted((ROOT / "config").glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_config_validates_against_the_schema(path: Path) -> None:
    """Every key and value of every file under config/ is one its backends accept (the loader
    names every rejected one at once)."""
    cfg = load_config(path)
    assert isinstance(cfg, HandoverConfig)
    dumped = cfg.model_dump(mode="json")
    assert HandoverConfig.model_validate(dumped) == cfg  # the resolved config (as a run folder keeps it) loads back


def test_each_backend_holds_only_its_own_keys(tmp_path: Path) -> None:
    cfg = load_config(ROOT / "config" / "lab.yaml")
    assert not hasattr(cfg.robot, "sim_start_joints_rad") and not hasattr(cfg.gripper, "sim_stroke_time_s")
    assert not hasattr(cfg.cameras, "playback_speed") and not hasattr(cfg.perception.object, "weights")
    assert cfg.cameras.views[0].serial == "012345678901"
    sim = load_config(ROOT / "config" / "default.yaml")
    assert not hasattr(sim.robot, "host") and not hasattr(sim.gripper, "port")
    assert not hasattr(sim.cameras.views[0], "serial")
    p = write(tmp_path, {"robot": {"type": "sim", "host": "10.0.0.1"}})
    with pytest.raises(ConfigError) as err:
        load_config(p)
    msg = str(err.value)
    assert f"{p}: unknown key 'robot.host' in robot (type sim); allowed keys: " in msg
    assert "sim_start_joints_rad" in msg and "servo_gain" not in msg


def test_a_section_without_type_is_its_default_backend(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, {"robot": {"model": "ur5e"}, "perception": {"object": {"cue_ring": False}}}))
    assert cfg.robot.type == "sim" and cfg.robot.model == "ur5e"
    assert cfg.perception.object.type == "cues" and cfg.perception.object.cue_ring is False


def test_an_unknown_backend_names_the_allowed_ones() -> None:
    with pytest.raises(ConfigError, match=r"^--set robot\.type: robot\.type = 'ur6': not a backend of robot; use one "
                                          r"of sim, ur_rtde$"):
        load_config(None, ["robot.type=ur6"])


def test_set_type_switches_the_backend_and_leaves_out_the_files_other_keys() -> None:
    cfg = load_config(ROOT / "config" / "lab.yaml", ["robot.type=sim", "gripper.type=sim", "cameras.type=recording",
                                                     "cameras.recording=/tmp/rec", "perception.object.type=fastsam",
                                                     "perception.object.weights=w.pt"])
    assert cfg.robot.type == "sim" and cfg.robot.tcp_offset_m == pytest.approx(0.174)
    assert cfg.gripper.type == "sim" and cfg.cameras.type == "recording" and cfg.cameras.recording == "/tmp/rec"
    assert cfg.perception.object.type == "fastsam" and cfg.perception.object.weights == "w.pt"
    assert cfg.perception.object.search_scale == pytest.approx(2.2)
    # The command line's own keys are still checked against the backend it chose.
    with pytest.raises(ConfigError, match=r"^--set robot\.host: unknown key 'robot\.host' in robot \(type sim\)"):
        load_config(ROOT / "config" / "lab.yaml", ["robot.type=sim", "robot.host=10.0.0.9"])
