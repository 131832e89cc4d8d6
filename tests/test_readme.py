"""The Python examples of the README and of docs/ run as written.

Blocks fenced as ```python must be self-contained; blocks that need files made by a command
(e.g. a recorded dataset) are fenced as ```py and are not run.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SKETCHES = {"INTERFACES.md"}
"""Pages whose Python blocks are signatures for contributors, not programs."""


def _blocks(page):
    return re.findall(r"```python\n(.*?)```", page.read_text(encoding="utf-8"), flags=re.S)


def test_readme_has_python_examples():
    assert len(_blocks(ROOT / "README.md")) >= 2


@pytest.mark.parametrize(
    "page", [p for p in PAGES if _blocks(p) and p.name not in SKETCHES], ids=lambda p: p.name
)
def test_python_blocks_run(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for code in _blocks(page):
        exec(compile(code, str(page), "exec"), {"__name__": "readme"})
    if page.name == "environment.md":
        assert (tmp_path / "random.gif").stat().st_size > 10_000
