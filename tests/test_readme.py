"""The README's Python examples run as written.

Blocks fenced as ```python must be self-contained; blocks that need files made by a command
(e.g. a recorded dataset) are fenced as ```py and are not run.
"""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_blocks_run(tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)
    assert len(blocks) >= 2
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        exec(compile(code, str(README), "exec"), {"__name__": "readme"})
    assert (tmp_path / "random.gif").stat().st_size > 10_000
