"""Size and load time of a demonstrations file of the paper's size (≈ 50,000 transitions).

Records noisy-expert episodes (the stand-in for the paper's 200 human episodes) until at least
``--transitions`` transitions, saves them with ``agents.demos.save_demos`` (``cellsim-demos/1``,
compressed npz, frames stored once) and times ``load_demos`` (best of 3). The anchor in the same
run is reading the same frames from an uncompressed ``.npy`` file (the disk/memory copy floor);
the table reports the ratio. Goals: load < 5 s, file < 100 MB.

    python benchmarks/demos_io.py --transitions 50000
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from agents.demos import load_demos, record_demos, save_demos


def _best(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--transitions", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    episodes = max(1, round(args.transitions / 330))
    t0 = time.perf_counter()
    data = record_demos("noisy-expert", episodes, args.seed)
    while data.n_transitions < args.transitions:
        episodes += max(1, round((args.transitions - data.n_transitions) / 300))
        data = record_demos("noisy-expert", episodes, args.seed)
    t_record = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "demos.npz"
        t0 = time.perf_counter()
        save_demos(data, path)
        t_save = time.perf_counter() - t0
        size = os.path.getsize(path)
        t_load = _best(lambda: load_demos(path))
        raw = Path(tmp) / "frames.npy"
        np.save(raw, data.frames)
        t_raw = _best(lambda: np.load(raw))
        raw_size = os.path.getsize(raw)
    print(
        f"{data.n_transitions} transitions, {data.n_episodes} episodes of noisy-expert "
        f"(seed {args.seed}); frames in memory {data.frames.nbytes / 1e6:.0f} MB\n"
    )
    print("| quantity | value | goal |")
    print("|---|---|---|")
    print(f"| file size | {size / 1e6:.1f} MB | < 100 MB |")
    print(f"| load time (best of 3) | {t_load:.2f} s | < 5 s |")
    print(f"| anchor: uncompressed frames .npy ({raw_size / 1e6:.0f} MB) load | {t_raw:.2f} s | |")
    print(f"| load / anchor | {t_load / t_raw:.1f}x | |")
    print(f"| save time | {t_save:.2f} s | |")
    print(f"| record time (simulate + draw) | {t_record:.1f} s | |")


if __name__ == "__main__":
    main()
