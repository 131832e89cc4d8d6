"""Every module of the three packages sits in one layer and imports only the layers below it.

The layers, lowest first (the table is ``docs/design.md``'s):

- ``core``: the physics and the task (``cellsim.params``, ``mechanics``, ``world``, ``task``, ...):
  no gymnasium, torch, OpenCV, pygame, Ray or matplotlib;
- ``env``: the gymnasium env, its renderer (pygame only for ``render_mode="human"``) and the
  package root that registers the env;
- ``agents`` and ``calibration``: peers above the env, neither imports the other;
- ``app``: the CLI and the parameter sweeps, which may import everything.

A module that is in no layer fails the test, so a new module has to be placed.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cellsim", "agents", "calibration")

CORE = {
    f"cellsim.{m}" for m in ("params", "mechanics", "world", "task", "scene", "errors", "fileio")
}
ENV = {"cellsim", "cellsim.env", "cellsim.render", "cellsim.video"}
APP_PREFIXES = ("cellsim.cli", "cellsim.commands", "cellsim.sweep")

RANK = {"core": 0, "env": 1, "agents": 2, "calibration": 2, "app": 3}
THIRD_PARTY_BANNED = {
    "core": {"gymnasium", "gym", "torch", "cv2", "pygame", "ray", "matplotlib"},
    "env": {"torch", "ray", "matplotlib"},
}


def layer_of(module: str) -> str | None:
    """The layer of a dotted module name of the three packages, or None if it has none."""
    if module in CORE:
        return "core"
    if module in ENV:
        return "env"
    if any(module == p or module.startswith(p + ".") for p in APP_PREFIXES):
        return "app"
    top = module.split(".")[0]
    if top in ("agents", "calibration"):
        return top
    return None


def all_modules() -> dict[str, Path]:
    modules = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def imported_names(path: Path) -> set[str]:
    """Every name a file imports, at the top or in a function (``from a import b`` gives a.b)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names |= {f"{node.module}.{alias.name}" for alias in node.names}
    return names


def project_layer(name: str, modules: dict[str, Path]) -> str | None:
    """The layer of an imported name if it is one of the project's modules (or a name in one)."""
    while name:
        if name in modules:
            return layer_of(name)
        name = name.rpartition(".")[0]
    return None


MODULES = all_modules()


def violations(module: str, path: Path) -> list[str]:
    """What the file of ``module`` imports that its layer may not."""
    layer = layer_of(module)
    if layer is None:
        return [f"{module} is in no layer: add it to tests/test_layering.py"]
    imported = imported_names(path)
    banned = THIRD_PARTY_BANNED.get(layer, set())
    found = [f"{module} ({layer}) imports {n}" for n in imported if n.split(".")[0] in banned]
    for name in sorted(imported):
        other = project_layer(name, MODULES)
        if other is not None and other != layer and RANK[other] >= RANK[layer]:
            found.append(f"{module} ({layer}) imports {name} ({other})")
    return found


@pytest.mark.parametrize("module", sorted(MODULES))
def test_module_imports_only_layers_below(module):
    assert violations(module, MODULES[module]) == []


@pytest.mark.parametrize(
    ("module", "source", "culprit"),
    [
        (
            "cellsim.world",
            "def f():\n    from agents.evaluate import evaluate\n",
            "agents.evaluate",
        ),
        ("cellsim.task", "import cv2\n", "cv2"),
        ("cellsim.env", "from cellsim.sweep import run_sweep\n", "cellsim.sweep"),
        ("agents.evaluate", "from calibration.loop import MicrographWrapper\n", "calibration"),
        ("cellsim.newthing", "import numpy\n", "no layer"),
    ],
)
def test_the_rule_catches(tmp_path, module, source, culprit):
    path = tmp_path / "module.py"
    path.write_text(source, encoding="utf-8")
    found = violations(module, path)
    assert len(found) == 1 and culprit in found[0]
