"""The ur-rtde code and its fakes against the real classes of the installed wheel.

- every fake method exists on the real class with the same parameters and return type;
- every method the backends call (read from their source) exists on the real class, a bool
  result is never dropped and a None result is never read as a verdict;
- the checker the fakes use rejects exactly what the real binding rejects (run on the real
  classes in a subprocess, on instances that never connected: pybind11 checks the arguments and
  ur-rtde its value ranges before anything touches a connection);
- the backend reacts to each documented False return.
"""

from __future__ import annotations

import ast
import inspect
import json
import logging
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from control.backends.ur_rtde import URRtdeBackend
from control.config import URRtdeConfig
from core.errors import HardwareError
from tests.control.fake_rtde import REAL_CONTROL, REAL_RECEIVE, FakeControl, FakeReceive, FakeRobot
from tests.control.rtde_signatures import check_call, overloads, public_methods

ROOT = Path(__file__).resolve().parents[2]
BACKENDS = [ROOT / "control" / "backends" / "ur_rtde.py", ROOT / "calibration" / "robot.py"]
CONTROL_NAMES = {"_control", "ctrl", "control"}
RECEIVE_NAMES = {"_receive", "rx", "receive"}


def _fake_fn(cls: type, name: str):  # the fake's own function, under the checking wrapper
    return getattr(vars(cls)[name], "__wrapped_fake__")


@pytest.mark.parametrize("fake,real", [(FakeControl, REAL_CONTROL), (FakeReceive, REAL_RECEIVE)])
def test_fake_methods_have_the_real_signature(fake: type, real: type) -> None:
    names = [n for n in vars(fake) if not n.startswith("_") and hasattr(vars(fake)[n], "__wrapped_fake__")]
    assert len(names) >= 9
    for name in names:
        assert name in public_methods(real), f"{name} is not a method of {real.__name__}"
        sig = inspect.signature(_fake_fn(fake, name))
        params = list(sig.parameters.values())[1:]  # without self
        shape = ([p.name for p in params], [p.default is not inspect.Parameter.empty for p in params],
                 sig.return_annotation)
        real_shapes = [([p.name for p in o.params], [p.has_default for p in o.params], o.returns)
                       for o in overloads(real, name)]
        assert shape in real_shapes, f"{fake.__name__}.{name}{sig} differs from the real {real_shapes}"


def _receiver(node: ast.expr) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return None


def _calls(path: Path) -> list[tuple[str, str, ast.Call, ast.AST]]:
    """(class kind, method, call node, parent node) for every call on a control/receive interface."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            who = _receiver(node.func.value)
            kind = "control" if who in CONTROL_NAMES else "receive" if who in RECEIVE_NAMES else None
            if kind is not None:
                out.append((kind, node.func.attr, node, parents[node]))
    return out


def _is_verdict(parent: ast.AST, call: ast.Call) -> bool:
    """The call's value decides something: an if/while test, not/and/or, bool()."""
    if isinstance(parent, (ast.If, ast.While, ast.IfExp)) and parent.test is call:
        return True
    if isinstance(parent, (ast.UnaryOp, ast.BoolOp)):
        return True
    return isinstance(parent, ast.Call) and isinstance(parent.func, ast.Name) and parent.func.id == "bool"


@pytest.mark.parametrize("path", BACKENDS, ids=lambda p: p.name)
def test_backend_calls_exist_and_results_are_used_as_documented(path: Path) -> None:
    calls = _calls(path)
    assert len(calls) >= 8
    for kind, name, call, parent in calls:
        real = REAL_CONTROL if kind == "control" else REAL_RECEIVE
        where = f"{path.name}:{call.lineno} {name}"
        assert hasattr(real, name), f"{where}: {real.__name__} has no {name}"
        arity = len(call.args) + len(call.keywords)
        shapes = overloads(real, name)
        assert any(o.required <= arity <= len(o.params) for o in shapes), f"{where}: {arity} arguments"
        returns = {o.returns for o in shapes}
        if returns == {"bool"}:
            assert not isinstance(parent, ast.Expr), f"{where}: its bool result (False on failure) is dropped"
        if returns == {"None"}:
            assert not _is_verdict(parent, call), f"{where}: returns None, which cannot be a verdict"
    # Methods named in strings (getattr loops) must exist too.
    text = path.read_text(encoding="utf-8")
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Tuple) and node.elts and all(isinstance(e, ast.Constant) and isinstance(e.value, str)
                                                               and e.value[:1].islower() and any(c.isupper() for c in e.value)
                                                               for e in node.elts):
            for e in node.elts:
                assert hasattr(REAL_CONTROL, e.value) or hasattr(REAL_RECEIVE, e.value), f"{path.name}: {e.value}"


# Calls the checker must judge as the real binding does: (class, method, args, kwargs).
PROBES = [
    ("control", "servoL", [[0.3, 0.1, 0.3, 3.1, 0.0, 0.0], 0.5, 0.5, 0.008, 0.1], {}),  # 5 of 6 arguments
    ("control", "servoL", ["pose", 0.5, 0.5, 0.008, 0.1, 300.0], {}),
    ("control", "servoL", [[0.3, 0.1, 0.3, 3.1, 0.0, 0.0], 0.5, 0.5, 0.008, 0.1, 50.0], {}),  # gain < 100
    ("control", "servoL", [[0.3, 0.1, 0.3, 3.1, 0.0, 0.0], 0.5, 0.5, 0.008, 0.01, 300.0], {}),  # lookahead < 0.03
    ("control", "servoL", [[0.3, 0.1, 0.3, 3.1, 0.0, 0.0], 4.0, 0.5, 0.008, 0.1, 300.0], {}),  # speed > 3.14
    ("control", "servoL", [[0.3, 0.1, 0.3, 3.1, 0.0, 0.0], 0.5, 0.5, 0.008, 0.1, float("nan")], {}),
    ("control", "moveL", [[0.3, 0.1, 0.3, 3.1, 0.0, 0.0], 5.0, 0.2], {}),  # tool speed > 3 m/s
    ("control", "moveL", [[0.3, 0.1, 0.3, 3.1, 0.0, 0.0], 0.05, 200.0], {}),  # tool acceleration > 150
    ("control", "moveL", [[0.3, 0.1, 0.3, 3.1, 0.0, 0.0]], {"async_": True}),  # no such keyword
    ("control", "servoStop", [], {"a": "fast"}),
    ("control", "setWatchdog", ["10"], {}),
    ("control", "waitPeriod", ["0.008"], {}),  # a timedelta or float seconds (pybind11's chrono caster)
    ("control", "kickWatchdog", [1.0], {}),
    ("control", "servoJ", [[0.0] * 6, 0.5, 0.5, 0.008, 0.1, 300.0, 1.0], {}),  # 7 arguments
    ("receive", "getActualTCPPose", [0], {}),
    ("receive", "getSafetyMode", [], {"verbose": True}),
]

_REAL_PROBE = textwrap.dedent("""
    import json, sys
    import rtde_control, rtde_receive
    classes = {"control": rtde_control.RTDEControlInterface, "receive": rtde_receive.RTDEReceiveInterface}
    for kind, name, args, kwargs in json.loads(sys.argv[1]):
        cls = classes[kind]
        obj = cls.__new__(cls)  # never constructed: no connection, nothing is sent
        args = [float("nan") if a == "NaN" else a for a in args]
        try:
            getattr(obj, name)(*args, **kwargs)
            outcome = "accepted"
        except TypeError:
            outcome = "TypeError"
        except ValueError:
            outcome = "ValueError"
        print(json.dumps([name, outcome]), flush=True)
""")


def _fake_outcome(kind: str, name: str, args: list, kwargs: dict) -> str:
    robot = FakeRobot()
    fake = FakeControl(robot) if kind == "control" else FakeReceive(robot)
    try:
        getattr(fake, name)(*args, **kwargs)
    except AttributeError:
        # The fake leaves out methods the backend never calls; the checker still judges the arguments.
        try:
            check_call(fake.REAL, name, tuple(args), kwargs)
        except TypeError:
            return "TypeError"
        return "accepted"
    except TypeError:
        return "TypeError"
    except ValueError:
        return "ValueError"
    return "accepted"


def test_the_fake_rejects_what_the_real_binding_rejects() -> None:
    encoded = json.dumps([[k, n, ["NaN" if isinstance(a, float) and a != a else a for a in args], kw]
                          for k, n, args, kw in PROBES])
    proc = subprocess.run([sys.executable, "-c", _REAL_PROBE, encoded], capture_output=True, text=True, timeout=60)
    real = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(real) == len(PROBES), f"the real probe stopped early: {proc.stderr[-500:]}"
    for (kind, name, args, kwargs), (_n, real_outcome) in zip(PROBES, real):
        assert real_outcome != "accepted", f"probe {name}{args} is meant to be one the real class rejects"
        assert _fake_outcome(kind, name, args, kwargs) == real_outcome, f"{name}{tuple(args)} {kwargs}"


def test_the_fake_accepts_the_calls_the_backend_makes() -> None:
    robot = FakeRobot()
    c = FakeControl(robot)
    assert c.servoL([0.3, 0.1, 0.3, 3.1, 0.0, 0.0], 0.5, 0.5, 0.008, 0.1, 300) is True  # an int gain converts
    c.waitPeriod(c.initPeriod())
    c.waitPeriod(0.0)  # pybind11's chrono caster takes float seconds too
    assert c.servoStop() is True and c.servoStop(a=2.0) is True
    with pytest.raises(TypeError, match="incompatible function arguments"):
        c.initPeriod(0)


# ----------------------------------------------------------------------------- False returns
def _backend(robot: FakeRobot) -> URRtdeBackend:
    cfg = URRtdeConfig(host="127.0.0.1", controller="cb3", connect_timeout_s=1.0,
                      connect_backoff_s=0.01, connect_retries=2)
    return URRtdeBackend(cfg, open_interfaces=lambda h, hz: (FakeControl(robot), FakeReceive(robot)),
                         sleep=lambda _s: None)


def test_setTcp_refused_is_an_error_and_disconnects() -> None:
    robot = FakeRobot(tcp_ok=False)
    with pytest.raises(HardwareError, match="did not accept the TCP offset"):
        _backend(robot).connect()
    assert robot.calls[-2:] == ["disconnect", "receive.disconnect"]


def test_a_failed_watchdog_kick_fails_the_servo_cycle() -> None:
    robot = FakeRobot()
    b = _backend(robot)
    b.connect()
    sample = b.read()
    assert b.servo(sample.T_base_tcp) is True
    robot.connected = False  # kickWatchdog returns False on a dead link, it does not raise
    assert b.servo(sample.T_base_tcp) is False
    b.disconnect()


def test_servo_stop_refused_is_reported(caplog: pytest.LogCaptureFixture) -> None:
    robot = FakeRobot(servo_stop_ok=False)
    b = _backend(robot)
    b.connect()
    with caplog.at_level(logging.WARNING):
        assert b.servo_stop() is False
    assert "servoStop was rejected" in caplog.text
    b.disconnect()


def test_reupload_refused_is_an_error_after_the_retries() -> None:
    robot = FakeRobot()
    b = _backend(robot)
    b.connect()
    robot.program_running, robot.reupload_ok = False, False
    with pytest.raises(HardwareError, match="did not restart the control script"):
        b.recover()
    assert robot.calls.count("reuploadScript") == 3  # connect_retries + 1
    b.disconnect()
