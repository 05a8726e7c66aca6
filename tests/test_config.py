"""Config: the shipped files load; every bad value is one sentence naming file, key, value, rule."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from core.errors import ConfigError
from handover.config import HandoverConfig, load_config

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
    p = write(tmp_path, {"robot": {"hots": "10.0.0.1"}})
    with pytest.raises(ConfigError) as err:
        load_config(p)
    msg = str(err.value)
    assert str(p) in msg and "robot.hots" in msg and "host" in msg and "\n" not in msg


def test_wrong_type_names_key_and_value(tmp_path: Path) -> None:
    p = write(tmp_path, {"task": {"standoff_m": "far"}})
    with pytest.raises(ConfigError, match=r"task\.standoff_m = 'far'.*number"):
        load_config(p)


def test_out_of_range_says_what_is_allowed(tmp_path: Path) -> None:
    p = write(tmp_path, {"robot": {"servo_gain": 5000}})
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
    cfg = load_config(None, ["robot.host=10.0.0.2", "task.standoff_m=0.2", "safety.workspace.max_m=[0.7, 0.6, 0.8]",
                             "gripper.port=63000"])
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


def _keys(model: type, prefix: str = "") -> set[str]:
    out: set[str] = set()
    for name, field in model.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, HandoverConfig.__mro__[1]):  # a Section
            out |= _keys(ann, f"{prefix}{name}.")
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
    listed = _yaml_keys(yaml.safe_load(text))
    # The scripted person and the MuJoCo cell are not parts of a real cell.
    schema = {k for k in _keys(HandoverConfig) if not k.startswith(("scripted.", "sim."))}
    assert schema - listed == set(), "config/lab.yaml misses keys"
    for line in text.splitlines():
        stripped = line.strip()
        if stripped and not stripped.startswith("#") and not stripped.startswith("- ") and not stripped.endswith(":"):
            assert "#" in line, f"uncommented key in lab.yaml: {line!r}"


def test_every_problem_is_named_at_once_with_its_own_origin(tmp_path: Path) -> None:
    p = write(tmp_path, {"robot": {"servo_gain": 5000}, "task": {"standoff_m": 9}})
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
