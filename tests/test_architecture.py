"""The packages' floors hold: import-linter checks the contracts of pyproject.toml's [tool.importlinter].

The contracts (docs/architecture.md draws them): handover above sim and calibration, above perception
and control, above core; no module imports a sibling that imports it back; no library module
imports tests or benchmarks, no benchmark imports tests. An import that breaks one fails here with
import-linter's report of the offending lines.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

try:
    import tomllib
except ImportError:  # Python 3.10: import-linter brings tomli
    import tomli as tomllib  # type: ignore[no-redef]

ROOT = Path(__file__).resolve().parent.parent

LINT = ("import sys; from importlinter.cli import lint_imports; "
        "sys.exit(lint_imports(config_filename='pyproject.toml', no_cache=True, no_logo=True))")


def _env() -> dict[str, str]:
    # This checkout's packages first on the path: grimp reads the modules the interpreter would import,
    # and an editable install elsewhere must not be the tree that is checked.
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


def _contracts() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]


def test_the_import_contracts_are_kept() -> None:
    out = subprocess.run([sys.executable, "-c", LINT], cwd=ROOT, env=_env(), capture_output=True, text=True,
                         timeout=240)
    report = out.stdout + out.stderr
    assert out.returncode == 0, f"an import breaks the packages' floors (docs/architecture.md):\n{report}"
    assert "broken" not in report.lower().replace("0 broken", "")
    assert f"Contracts: {len(_contracts()['contracts'])} kept, 0 broken." in report


def test_every_package_of_the_repository_is_under_the_contracts() -> None:
    """A new top-level package must join the floors, or nothing would check its imports."""
    packages = {p.parent.name for p in ROOT.glob("*/__init__.py")} | {"benchmarks"}
    cfg = _contracts()
    assert set(cfg["root_packages"]) == packages
    (layers,) = [c["layers"] for c in cfg["contracts"] if c["type"] == "layers"]
    layered = {name.strip() for layer in layers for name in layer.split("|")}
    assert layered == packages - {"tests", "benchmarks"}
    installed = {p.rstrip("*") for p in tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"]["find"]["include"]}
    assert installed == layered


def test_the_simulators_cameras_reach_the_factory_through_its_world() -> None:
    """perception imports no sim: ``cameras.type: scripted`` needs the world the application builds
    (``handover.cell.make_world``), which the factory is handed."""
    probe = ("from core.errors import NotAvailableError\n"
             "from perception.cameras.factory import make_cameras\n"
             "from perception.config import ScriptedCamerasConfig\n"
             "import sys\n"
             "cfg = ScriptedCamerasConfig()\n"
             "try:\n"
             "    make_cameras(cfg)\n"
             "except NotAvailableError as exc:\n"
             "    print('no world:', exc)\n"
             "print('sim loaded:', any(m == 'sim' or m.startswith('sim.') for m in sys.modules))\n"
             "from handover.config import load_config\n"
             "from handover.cell import make_world\n"
             "world = make_world(load_config(None, ['cameras.type=scripted', 'perception.type=scripted']))\n"
             "print('world:', sorted(type(c).__name__ for c in make_cameras(cfg, world=world)), len(cfg.views))\n")
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("no world: cameras.type scripted renders a simulated world")
    assert lines[1] == "sim loaded: False"
    names, views = lines[2].removeprefix("world: ").rsplit(" ", 1)
    assert names == str(["ScriptedCamera"] * int(views)) and int(views) >= 1
