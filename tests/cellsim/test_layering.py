"""The physics core imports neither gymnasium, torch nor OpenCV (layers know only those below)."""

import ast
from pathlib import Path

import pytest

CORE = ["params", "mechanics", "world", "task", "scene", "errors", "fileio"]
FORBIDDEN = {"gymnasium", "gym", "torch", "cv2", "agents", "calibration", "pygame"}


@pytest.mark.parametrize("module", CORE)
def test_core_module_imports(module):
    path = Path(__file__).resolve().parents[2] / "cellsim" / f"{module}.py"
    tree = ast.parse(path.read_text(encoding="utf-8"))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module.split(".")[0])
    assert not imported & FORBIDDEN
