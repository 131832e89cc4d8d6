"""Saving frame sequences as animated GIF or MP4 (imageio), written atomically."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cellsim.errors import CellsimError, require
from cellsim.fileio import atomic_path

__all__ = ["save_video"]


def save_video(frames: Sequence[np.ndarray], path: str | Path, fps: float = 30.0) -> Path:
    """Write RGB frames as an animated GIF (``.gif``) or an MP4 video (``.mp4``).

    Parameters
    ----------
    frames : sequence of ndarray, shape (H, W, 3), uint8
        The frames, all the same size.
    path : path-like
        Output file; the suffix chooses the format. MP4 needs ``imageio-ffmpeg``.
    fps : float, default 30
        Frames per second.

    Returns
    -------
    pathlib.Path
        The written file.
    """
    import imageio.v3 as iio

    out = Path(path)
    if not frames:
        raise CellsimError("no frames to save")
    suffix = out.suffix.lower()
    with atomic_path(out) as tmp:
        if suffix == ".gif":
            iio.imwrite(tmp, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
        elif suffix == ".mp4":
            require("imageio_ffmpeg", "video")
            iio.imwrite(tmp, np.stack(frames), extension=".mp4", fps=fps)
        else:
            raise CellsimError(f"{str(out)!r}: expected a .gif or .mp4 file name")
    return out
