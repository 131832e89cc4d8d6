"""Reading the injection pipette's tip from an abstract frame by the pipette's known shape.

The pixel agent's state estimator (:mod:`agents.dqn.estimator`) reads the tip's position with
errors of several µm where the demonstrations seldom go, at the field of view's edges
(docs/experiments.md, "The observed guard on the estimator's readings"); a guard that keeps the
tip inside the field must know its distance to the edge to about 1 µm. Near the edges the frame
is simple enough to read that distance by template matching, as a microscope's vision system
finds a pipette of known shape:

* in a 40 µm band along the four sides (:data:`RING_UM`) there is only the background, the
  holding pipette (on the left side, whose rows are not read) and the injection pipette, so
  each pixel's grey level there is the share of it the injection pipette covers
  (:func:`injection_coverage`);
* the set-up knows the injection pipette's shape (a rod of ``injection_outer_diameter_um`` with
  a bevel of apex 2λ, the tip its lower left corner:
  :func:`cellsim.world.injection_pipette_outline_um`), and
  :meth:`cellsim.render.FrameRenderer.pipette_template` draws it alone at any position exactly
  as the frames are drawn;
* :class:`TipReader` puts the tip where that template best matches the band, which is within
  about 0.5 µm of the truth (the renderer draws on a 1 µm sub-pixel grid), and follows it from
  frame to frame by the env's 1 µm moves.

The reading uses only the frame and the pipettes' geometry, never the true state. It gives up
(None) where the band holds anything else (a cell too large for the field, a frame from another
renderer) or no pipette, and the callers fall back on the estimator: the ``observed`` field
guard (:class:`agents.dqn.checkpoint.DQNPolicy`) and, with ``tip_reader``, the agent's
observation (:func:`agents.dqn.estimator.with_tip_reading`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from cellsim.params import PipetteParams
from cellsim.render import FRAME_SIZE_PX, GREY_LEVELS, UM_PER_PX, FrameRenderer
from cellsim.task import ACTION_DELTAS_UM, FIELD_OF_VIEW_UM
from cellsim.world import injection_pipette_outline_um

__all__ = ["RING_UM", "TipReader", "TipReading", "injection_coverage", "pipettes_of"]

RING_UM = 40.0
"""Width of the band along the field of view's sides that :class:`TipReader` reads [µm]: the
cell (at most about 90 µm from its centre with the polar body, the centre 130 µm from the left
side and 160 µm from the top and bottom) and the holding pipette's face stay out of it."""

_INJ = float(GREY_LEVELS["injection"])
_FOREIGN_SLACK = 1.5  # grey levels above the injection's allowed for rounding
_MIN_AREA_UM2 = 0.5  # less covered area than this is no pipette in sight
_SEARCH_WITHIN_UM = 12.0  # a rough reading farther than this from every edge is not refined
_SMALL_AREA_UM2 = 48.0  # less of the rod in sight than this is searched for exhaustively
_MAX_MISMATCH = 0.5  # Σ (template − frame)² over the band [px²] above which no match


def _strips(size: int, pipettes: PipetteParams) -> list[tuple[slice, slice]]:
    """The band's sides as (rows, columns) of pixels.

    Right takes the full height, bottom and top the width between left and right. The left
    side is cut in two around the holding pipette: its rows (and one more on each side, for
    the anti-aliasing of its edges) are not read, the pipettes never overlapping.
    """
    _, _, _, y1 = FIELD_OF_VIEW_UM
    n = round(RING_UM / UM_PER_PX * size / FRAME_SIZE_PX)
    px = UM_PER_PX * FRAME_SIZE_PX / size
    half = 0.5 * pipettes.holding_outer_diameter_um
    first = max(math.floor((y1 - half) / px) - 1, 0)  # rows from the top
    last = min(math.ceil((y1 + half) / px) + 1, size)  # one past the last
    strips = [
        (slice(0, first), slice(0, n)),
        (slice(last, size), slice(0, n)),
        (slice(0, size), slice(size - n, size)),
        (slice(size - n, size), slice(n, size - n)),
        (slice(0, n), slice(n, size - n)),
    ]
    return [(rows, cols) for rows, cols in strips if rows.stop > rows.start]


def injection_coverage(
    frame: np.ndarray, pipettes: PipetteParams | None = None
) -> np.ndarray | None:
    """Share of each pixel of the band along the sides that the injection pipette covers.

    A pixel of grey level g in the band is covered g / 60 by the injection pipette (60): there
    is nothing but the background (0) there, the rows of the holding pipette not being read
    (:data:`RING_UM`). Pixels outside the band, and those rows, are 0.

    Parameters
    ----------
    frame : numpy.ndarray
        ``(H, W)`` uint8 abstract frame (:meth:`cellsim.render.FrameRenderer.abstract_frame`).
    pipettes : cellsim.params.PipetteParams, optional
        The set-up's pipettes (default: the nominal ones).

    Returns
    -------
    numpy.ndarray or None
        ``(H, W)`` float64 in [0, 1]; None if the band holds a grey level above the injection
        pipette's (another object there).
    """
    g = np.asarray(frame, dtype=np.float64)
    if g.ndim != 2 or g.shape[0] != g.shape[1]:
        raise ValueError(f"an abstract frame is a square (H, W) image, got shape {g.shape}")
    cover = np.zeros_like(g)
    for rows, cols in _strips(g.shape[0], pipettes or PipetteParams()):
        part = g[rows, cols]
        if np.any(part > _INJ + _FOREIGN_SLACK):
            return None
        cover[rows, cols] = np.minimum(part / _INJ, 1.0)
    return cover


def _ring_mask(size: int, pipettes: PipetteParams) -> np.ndarray:
    """``(size, size)`` bool: the pixels :func:`injection_coverage` reads."""
    mask = np.zeros((size, size), dtype=bool)
    for rows, cols in _strips(size, pipettes):
        mask[rows, cols] = True
    return mask


class TipReading(NamedTuple):
    """What :meth:`TipReader.read` sees of the tip in one frame."""

    distances_um: tuple[float, float, float, float]
    """Distances [µm] to the left, right, bottom and top edges of the field of view: within
    about 0.5 µm where ``tip_um`` is given, else lower bounds (all above 12 µm)."""
    tip_um: tuple[float, float] | None
    """Where the tip is [µm, world frame], if it is near enough an edge to be searched for."""


class TipReader:
    """Reads the injection pipette's tip from abstract frames by matching its known shape.

    The tip is placed where the pipette, drawn as the renderer draws it
    (:meth:`cellsim.render.FrameRenderer.pipette_template`), best matches the frame in the
    band along the field of view's sides (:func:`injection_coverage`): a search by whole µm
    along each axis, then on grids of 1/2 and 1/4 µm, the position being the middle of the
    equally good ones. The renderer draws on a 1 µm sub-pixel grid, so every tip within the same
    sub-pixel gives nearly the same frame: 99% of the distances read within 6 µm of an edge are
    within 0.6 µm of the truth, the worst 1.9 µm too far, near the right-hand corners with the rod
    almost out of sight (BENCHMARKS.md, "Pixel observations, the `fast` preset", "The tip reader
    on tips placed anywhere near the edges"). The search (about 5 ms) runs only where the lowest,
    leftmost pixel the pipette covers puts the tip within 12 µm of an edge; elsewhere the reading
    is that pixel's lower bounds.

    Parameters
    ----------
    pipettes : cellsim.params.PipetteParams, optional
        The set-up's pipettes (default: the nominal ones).

    Attributes
    ----------
    searches : int
        Frames that needed the search (a diagnostic).
    tracked : int
        Frames whose tip was found one move (1 µm, or none) from the last frame's, where the
        pipette drawn there matches the frame exactly: no search needed (a diagnostic).
    """

    def __init__(self, pipettes: PipetteParams | None = None) -> None:
        self.pipettes = pipettes or PipetteParams()
        self._renderer = FrameRenderer(FRAME_SIZE_PX)
        self._outline = injection_pipette_outline_um(self.pipettes)
        self._mask = _ring_mask(FRAME_SIZE_PX, self.pipettes)
        n = round(RING_UM / UM_PER_PX)
        self._right = slice(FRAME_SIZE_PX - n, FRAME_SIZE_PX)  # the right side's columns
        self._last: tuple[np.ndarray, TipReading | None] | None = None
        self._tracked: tuple[float, float] | None = None  # the tip found in the last frame
        self.searches = 0
        self.tracked = 0

    def _cost(self, cover: np.ndarray, tip: tuple[float, float]) -> float:
        """Σ over the band of (template − cover)², less the constant Σ cover²."""
        d = self.pipettes.injection_outer_diameter_um
        drawn = self._renderer.pipette_template(tip, self._outline, d)
        if drawn is None:
            return 0.0
        r0, rows = drawn
        t = rows * (self._mask[r0 : r0 + len(rows)] / _INJ)
        return float(np.sum(t * (t - 2.0 * cover[r0 : r0 + len(rows)])))

    def _grid(
        self, cover: np.ndarray, centre: tuple[float, float], dx_um: np.ndarray, dy_um: np.ndarray
    ) -> tuple[tuple[float, float], float]:
        """The middle of the best tips inside the field on a grid of offsets, and their cost.

        Tips outside the field of view are not candidates: the env ends the episode there.
        """
        x0, y0, x1, y1 = FIELD_OF_VIEW_UM
        costs = np.full((len(dy_um), len(dx_um)), np.inf)
        for i, dy in enumerate(dy_um):
            for j, dx in enumerate(dx_um):
                tip = (centre[0] + dx, centre[1] + dy)
                if x0 <= tip[0] <= x1 and y0 <= tip[1] <= y1:
                    costs[i, j] = self._cost(cover, tip)
        best = float(costs.min())
        iy, ix = np.nonzero(costs <= best + 1e-9)
        return (centre[0] + float(dx_um[ix].mean()), centre[1] + float(dy_um[iy].mean())), best

    def read(self, frame: np.ndarray) -> TipReading | None:
        """Where the tip is and how far from the field of view's edges, read from a frame.

        Parameters
        ----------
        frame : numpy.ndarray
            ``(80, 80)`` uint8 abstract frame, or a ``(stack, 80, 80)`` stack (its newest
            frame). The same frame twice in a row is read once.

        Returns
        -------
        TipReading or None
            None if no pipette is seen in the band, the band holds something else, or the
            pipette drawn at the best position does not match the frame.
        """
        frame = np.asarray(frame)
        if frame.ndim == 3:
            frame = frame[-1]
        if frame.shape != (FRAME_SIZE_PX, FRAME_SIZE_PX):
            raise ValueError(
                f"the tip reader reads {FRAME_SIZE_PX}×{FRAME_SIZE_PX} frames, got {frame.shape}"
            )
        if self._last is not None and np.array_equal(self._last[0], frame):
            return self._last[1]
        reading = self._read(frame)
        self._last = (frame.copy(), reading)
        return reading

    def _read(self, frame: np.ndarray) -> TipReading | None:
        cover = injection_coverage(frame, self.pipettes)
        if cover is None:
            return None
        area = float(cover.sum()) * UM_PER_PX**2
        if area < _MIN_AREA_UM2:
            return None
        right = self._right
        if not cover[:, : right.start].any():  # the right side's columns are the last ones
            first, last = float(cover[:, right.start].sum()), float(cover[:, right.stop - 1].sum())
            # Only the rod crossing the right side, the tip left of it, shows the rod's whole
            # diameter in every column there. Less of it is the rod cut by the top edge, with
            # the tip in the side's first column: read it below.
            whole = last * UM_PER_PX >= self.pipettes.injection_outer_diameter_um - 1.0
            if abs(first - last) < 1e-6 and whole:
                return TipReading((RING_UM,) * 4, None)
        fx0, fy0, fx1, fy1 = FIELD_OF_VIEW_UM
        ys, xs = np.nonzero(cover)
        # The lowest, leftmost covered pixel: the renderer fills every sub-pixel the rod touches,
        # so the tip is at most 5 µm right of and above its lower left corner, and not left of
        # or below it, but for the rows of the holding pipette that are not read (8 µm). If no
        # pixel of the left side is covered, the tip is at least the band's width from it.
        tip_guess = (fx0 + UM_PER_PX * xs.min(), fy1 - UM_PER_PX * (ys.max() + 1))
        rough = (
            min(tip_guess[0] - fx0, RING_UM),
            fx1 - tip_guess[0] - 5.0,
            tip_guess[1] - fy0 - 8.0,
            fy1 - tip_guess[1] - 5.0,
        )
        if min(rough) > _SEARCH_WITHIN_UM:
            self._tracked = None
            return TipReading(rough, None)
        energy = float(np.sum(cover * cover))  # Σ cover², the cost's constant
        tip, best = self._track(cover, energy)
        if tip is None:
            tip, best = self._search(cover, tip_guess, area)
        self._tracked = tip
        if best + energy > _MAX_MISMATCH:
            self._tracked = None
            return None
        return TipReading(self._distances(cover, tip), tip)

    def _track(self, cover: np.ndarray, energy: float) -> tuple[tuple[float, float] | None, float]:
        """The last frame's tip moved by one move, where the pipette drawn matches exactly.

        ``energy`` is Σ cover²: an exact match costs −``energy``.
        """
        if self._tracked is None:
            return None, math.inf
        x0, y0, x1, y1 = FIELD_OF_VIEW_UM
        exact = -energy + 1e-9
        for dx, dy in ACTION_DELTAS_UM:  # none first
            tip = (self._tracked[0] + dx, self._tracked[1] + dy)
            if x0 <= tip[0] <= x1 and y0 <= tip[1] <= y1:
                cost = self._cost(cover, tip)
                if cost <= exact:
                    self.tracked += 1
                    return tip, cost
        return None, math.inf

    def _search(
        self, cover: np.ndarray, tip: tuple[float, float], area_um2: float
    ) -> tuple[tuple[float, float], float]:
        """The best tip near the rough guess ``tip``, and its cost (``area_um2``: covered)."""
        self.searches += 1
        if area_um2 < _SMALL_AREA_UM2:  # little of the rod in sight
            grid = np.arange(-1.5, 5.25, 0.25)
            tip, best = self._grid(cover, tip, grid, grid)
        else:
            none, wide = np.zeros(1), np.arange(-8.0, 8.5, 1.0)
            for dx, dy in ((none, wide), (wide, none), (none, wide)):  # whole µm, one axis each
                tip, _ = self._grid(cover, tip, dx, dy)
            medium, fine = np.arange(-1.5, 1.75, 0.5), np.arange(-0.75, 0.875, 0.25)
            tip, _ = self._grid(cover, tip, medium, medium)
            tip, best = self._grid(cover, tip, fine, fine)
        return tip, best

    def _distances(
        self, cover: np.ndarray, tip: tuple[float, float]
    ) -> tuple[float, float, float, float]:
        """The tip's distances to the edges, the right one bounded by the area in sight."""
        fx0, fy0, fx1, fy1 = FIELD_OF_VIEW_UM
        right = self._right
        # The right side's area bounds the tip's distance W to it: the rod is drawn no smaller
        # than its outline, of area ∫ (W − bevel·s/d)⁺ ds over the height h in sight (h taken
        # 1 µm larger than read, which errs on the short side of W).
        d = self.pipettes.injection_outer_diameter_um
        bevel = self._outline[3][0]
        h = min(d, fy1 - tip[1] + 1.0)
        a_right = float(cover[:, right].sum()) * UM_PER_PX**2
        if a_right < 0.5 * bevel * h * h / d:  # the bevel only
            bound = math.sqrt(2.0 * bevel * a_right / d)
        else:
            bound = (a_right + 0.5 * bevel * h * h / d) / h
        return tip[0] - fx0, min(fx1 - tip[0], bound), tip[1] - fy0, fy1 - tip[1]


def pipettes_of(env_kwargs: dict | None) -> PipetteParams:
    """The nominal pipettes of the env a policy plays (its ``preset``'s, else the default)."""
    preset = dict(env_kwargs or {}).get("preset")
    if preset is None:
        return PipetteParams()
    from cellsim.params import load_preset

    return load_preset(preset).params.pipettes
