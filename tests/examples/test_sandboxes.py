"""The physics sandbox scripts (docs/model.md) run and print the physics they claim."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run(script, *args):
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), *args],
        capture_output=True, text=True, check=True, timeout=120,
    )  # fmt: skip
    return out.stdout


def test_poke_map_shows_the_lock_zone_and_matches_the_world():
    text = run("sandbox_poke_map.py")
    rows = dict(re.findall(r"^\s*(-?\d+\.\d)\s+(inf|\d+\.\d+)", text, flags=re.M))
    assert rows["0.0"] == "inf" and rows["10.0"] == "inf" and rows["-10.0"] == "inf"
    assert float(rows["90.0"]) < float(rows["30.0"]) < float(rows["20.0"])
    predicted = float(re.search(r"α = 90°: (\d+\.\d+) µm", text).group(1))
    measured = float(re.search(r"starts at (\d+\.\d+) µm", text).group(1))
    assert predicted <= measured < predicted + 1.0  # within one 1 µm step


def test_rotate_script_reaches_three_oclock():
    text = run("sandbox_rotate.py", "--quiet")
    m = re.search(r"success after (\d+) steps: polar body at (-?\d+\.\d+)°", text)
    assert m, text
    assert int(m.group(1)) < 500 and abs(float(m.group(2))) <= 5.0
