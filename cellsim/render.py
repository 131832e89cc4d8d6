"""Drawing of the simulator's scene with OpenCV: the abstract frames of Fig. 3(q) and a colour view.

:class:`FrameRenderer` turns a :class:`cellsim.world.World` into

* the **abstract frame** the agent sees (``abstract_frame``): 80×80 uint8, black background, the
  holding pipette, the cell ellipse, the polar body and the injection pipette as flat grey shapes.
  Each pixel's grey level is the area-weighted mix of the shapes covering it (supersampled ×4
  with 1/16-subpixel vertex precision), so that a 1 µm move (¼ pixel at the default scale)
  always changes the frame, and an indentation shows as the pipette overlapping the cell;
* a **colour view** for people (``rgb_frame``, 400×400 by default) with a small overlay of force,
  indentation and polar angle.

The pixel grid covers :data:`cellsim.task.FIELD_OF_VIEW_UM`; image rows go downwards, world y up.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import cv2
import numpy as np

from cellsim.task import FIELD_OF_VIEW_UM
from cellsim.world import World

__all__ = ["FRAME_SIZE_PX", "GREY_LEVELS", "UM_PER_PX", "FrameRenderer", "caption", "put_text"]

FRAME_SIZE_PX = 80
"""Side of the agent's square abstract frame [px] (the paper's 80×80)."""

UM_PER_PX = (FIELD_OF_VIEW_UM[2] - FIELD_OF_VIEW_UM[0]) / FRAME_SIZE_PX
"""Scale of the abstract frame [µm per px]: 320 µm / 80 px = 4 µm."""

GREY_LEVELS: Mapping[str, int] = {
    "background": 0,
    "holding": 100,
    "cell": 160,
    "polar_body": 240,
    "injection": 60,
}
"""Grey level of each object in the abstract frame; the injection pipette is drawn last."""

_COLOURS = {  # RGB for the colour view
    "background": (28, 30, 38),
    "holding": (120, 150, 190),
    "cell": (214, 190, 150),
    "polar_body": (240, 90, 80),
    "injection": (150, 220, 210),
    "target": (90, 200, 90),
    "text": (235, 235, 235),
}

SUPERSAMPLE = 4
"""Supersampling factor of the abstract frame: shapes are drawn at 4× and area-averaged."""

_SHIFT = 4  # sub-pixel bits for cv2 drawing: coordinates in 1/16 px
_SCALE = float(1 << _SHIFT)


class FrameRenderer:
    """Render worlds into frames of a fixed size over the field of view.

    Parameters
    ----------
    size_px : int, default 80
        Side of the square frame [px].
    """

    def __init__(self, size_px: int = FRAME_SIZE_PX) -> None:
        if int(size_px) < 8:
            raise ValueError(f"size_px = {size_px!r} must be at least 8")
        self.size_px = int(size_px)
        x0, _, x1, y1 = FIELD_OF_VIEW_UM
        self._x0, self._y1 = x0, y1
        self._px_per_um = self.size_px / (x1 - x0)
        self._origin_px = np.array(
            [(-x0 * self._px_per_um - 0.5) * _SCALE, (y1 * self._px_per_um - 0.5) * _SCALE]
        )
        self._origin_px_xy = (float(self._origin_px[0]), float(self._origin_px[1]))
        self._layers: dict[str, tuple[World, float, np.ndarray]] = {}

    # -------------------------------------------------------------- coordinates
    def to_px(self, xy_um: np.ndarray) -> np.ndarray:
        """World µm → fixed-point pixel coordinates (int32, 1/16 px) for cv2 drawing.

        Parameters
        ----------
        xy_um : ndarray, shape (..., 2)
            Points in the world frame [µm].

        Returns
        -------
        ndarray of int32, shape (..., 2)
            Column, row in units of 1/16 pixel (pixel centres at integer coordinates).
        """
        xy = np.asarray(xy_um, dtype=np.float64)
        col = (xy[..., 0] - self._x0) * self._px_per_um - 0.5
        row = (self._y1 - xy[..., 1]) * self._px_per_um - 0.5
        return np.rint(np.stack([col, row], axis=-1) * _SCALE).astype(np.int32)

    def _poly_px(self, xy_um: np.ndarray) -> np.ndarray:
        """Like :meth:`to_px` for an (N, 2) float array, with less overhead (hot path)."""
        k = self._px_per_um * _SCALE
        out = np.empty(xy_um.shape, dtype=np.float64)
        np.multiply(xy_um[:, 0], k, out=out[:, 0])
        np.multiply(xy_um[:, 1], -k, out=out[:, 1])
        out += self._origin_px
        return np.rint(out, out=out).astype(np.int32)

    def _cell_layer(self, world: World, colours: Mapping[str, object], key: str) -> np.ndarray:
        """Background, holding pipette, cell and polar body; cached until the cell turns."""
        # A world's holding pipette and cell shape never change; only its angle does. The world
        # itself is kept in the cache (compared by identity) so its id cannot be reused.
        angle = world.major_axis_angle_rad
        cached = self._layers.get(key)
        if cached is not None and cached[0] is world and cached[1] == angle:
            return cached[2]
        grey = key.startswith("grey")
        shape = (self.size_px, self.size_px) if grey else (self.size_px, self.size_px, 3)
        img = np.empty(shape, dtype=np.uint8)
        img[:] = colours["background"]
        aa = cv2.LINE_AA
        x0, y0, x1, y1 = world.holding_rect_um
        holding = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)
        cv2.fillPoly(img, [self._poly_px(holding)], colours["holding"], aa, _SHIFT)
        th = world.major_axis_angle_rad
        c, s = math.cos(th), math.sin(th)
        body = np.asarray(world.cell_vertices_body_um, dtype=np.float64)
        cell = body @ np.array([[c, s], [-s, c]])
        cv2.fillPoly(img, [self._poly_px(cell)], colours["cell"], aa, _SHIFT)
        centre = self.to_px(np.array(world.polar_body_center_um))
        radius = round(world.polar_body_radius_um * self._px_per_um * _SCALE)
        cv2.circle(
            img, (int(centre[0]), int(centre[1])), radius, colours["polar_body"], -1, aa, _SHIFT
        )
        self._layers[key] = (world, angle, img)
        return img

    def _draw(self, img: np.ndarray, world: World, colours: Mapping[str, object], key: str) -> None:
        np.copyto(img, self._cell_layer(world, colours, key))
        k = self._px_per_um * _SCALE
        ox, oy = self._origin_px_xy
        pip = [(round(x * k + ox), round(oy - y * k)) for x, y in world.pipette_vertices_um()]
        cv2.fillPoly(
            img, [np.array(pip, dtype=np.int32)], colours["injection"], cv2.LINE_AA, _SHIFT
        )

    def _static_grey(self, world: World) -> tuple[np.ndarray, np.ndarray]:
        """Grey scene without the injection pipette: (frame, ×4 supersampled); cached."""
        angle = world.major_axis_angle_rad
        cached = self._layers.get("grey")
        if cached is not None and cached[0] is world and cached[1] == angle:
            return cached[2]
        big = FrameRenderer(self.size_px * SUPERSAMPLE)
        hi = big._cell_layer(world, GREY_LEVELS, "grey-hi")
        img = cv2.resize(hi, (self.size_px, self.size_px), interpolation=cv2.INTER_AREA)
        self._layers["grey"] = (world, angle, (img, hi))
        return img, hi

    def _pipette_band(self, img: np.ndarray, hi: np.ndarray, world: World) -> None:
        """Draw the injection pipette with exact area coverage (1/16-px resolution).

        Only the rows the pipette spans are redrawn: the pipette is filled into those rows of the
        ×4 supersampled scene, which are then area-averaged into the frame, so a 1 µm move (a
        quarter pixel) always changes the grey level along its edges.
        """
        d = world.params.pipettes.injection_outer_diameter_um
        drawn = self._fill_pipette(hi, world.pipette_vertices_um(), world.tip_um[1], d)
        if drawn is not None:
            img[drawn[0] : drawn[0] + len(drawn[1])] = drawn[1]

    def _fill_pipette(
        self,
        hi: np.ndarray | None,
        vertices_um: list[tuple[float, float]],
        tip_y_um: float,
        diameter_um: float,
    ) -> tuple[int, np.ndarray] | None:
        """The frame's rows the pipette spans, with it filled over ``hi`` (None: background)."""
        k = self._px_per_um
        r0 = max(math.floor((self._y1 - (tip_y_um + diameter_um)) * k), 0)
        r1 = min(math.ceil((self._y1 - tip_y_um) * k), self.size_px)
        if r1 <= r0:
            return None
        s = SUPERSAMPLE
        ks = k * s * _SCALE
        ox = -self._x0 * k * s * _SCALE - 0.5 * _SCALE
        oy = (self._y1 * k - r0) * s * _SCALE - 0.5 * _SCALE
        pts = [(round(x * ks + ox), round(oy - y * ks)) for x, y in vertices_um]
        if hi is None:
            band = np.zeros(((r1 - r0) * s, self.size_px * s), dtype=np.uint8)
        else:
            band = hi[r0 * s : r1 * s].copy()
        cv2.fillPoly(
            band, [np.array(pts, dtype=np.int32)], GREY_LEVELS["injection"], cv2.LINE_8, _SHIFT
        )
        return r0, cv2.resize(band, (self.size_px, r1 - r0), interpolation=cv2.INTER_AREA)

    def pipette_template(
        self,
        tip_um: tuple[float, float],
        outline_um: tuple[tuple[float, float], ...],
        diameter_um: float,
    ) -> tuple[int, np.ndarray] | None:
        """The injection pipette alone, drawn exactly as :meth:`abstract_frame` draws it.

        A template for reading the tip's position back from a frame
        (:class:`agents.dqn.tip_reader.TipReader`).

        Parameters
        ----------
        tip_um : tuple of float
            Where the tip is [µm, world frame].
        outline_um : tuple of (float, float)
            The pipette's outline relative to its tip
            (:func:`cellsim.world.injection_pipette_outline_um`).
        diameter_um : float
            Its outer diameter [µm] (the rows it spans above the tip).

        Returns
        -------
        tuple of (int, ndarray) or None
            The first row the pipette spans and those rows of the frame (uint8, the pipette's
            grey level on a black background); None if it spans no row of the frame.
        """
        tx, ty = tip_um
        vertices = [(tx + x, ty + y) for x, y in outline_um]
        return self._fill_pipette(None, vertices, ty, diameter_um)

    def abstract_frame(self, world: World) -> np.ndarray:
        """The agent's abstract frame of Fig. 3(q).

        Parameters
        ----------
        world : World
            The scene to draw.

        Returns
        -------
        ndarray of uint8, shape (size_px, size_px)
            Grey levels from :data:`GREY_LEVELS`.
        """
        low, hi = self._static_grey(world)
        img = low.copy()
        self._pipette_band(img, hi, world)
        return img

    def rgb_frame(self, world: World, overlay: Mapping[str, float] | None = None) -> np.ndarray:
        """A colour view for people, with the target direction and an optional text overlay.

        Parameters
        ----------
        world : World
            The scene to draw.
        overlay : mapping of str to float, optional
            Lines of text ``"name: value"`` drawn in the top-left corner (e.g. force, indentation,
            polar angle).

        Returns
        -------
        ndarray of uint8, shape (size_px, size_px, 3)
            RGB image.
        """
        img = np.empty((self.size_px, self.size_px, 3), dtype=np.uint8)
        self._draw(img, world, _COLOURS, "rgb")
        # Target: a tick at three o'clock just outside the cell edge.
        a = world.params.cell.semi_major_um
        tick = self.to_px(np.array([[a + 4.0, 0.0], [a + 14.0, 0.0]]))
        cv2.line(
            img,
            tuple(int(v) for v in tick[0]),
            tuple(int(v) for v in tick[1]),
            _COLOURS["target"],
            max(1, self.size_px // 200),
            cv2.LINE_AA,
            _SHIFT,
        )
        if overlay:
            scale = self.size_px / 800.0
            for k, (name, value) in enumerate(overlay.items()):
                text = f"{name}: {value}" if isinstance(value, str) else f"{name}: {value:.3g}"
                org = (int(8 * scale * 2), int((22 + 20 * k) * scale * 2))
                put_text(img, text, org, scale, _COLOURS["text"])
        return img


def put_text(
    img: np.ndarray,
    text: str,
    org: tuple[int, int],
    scale: float,
    colour: tuple[int, int, int],
) -> int:
    """Draw one line of text with OpenCV's Hershey font, µ included.

    The Hershey fonts have no µ; it is drawn as a "u" whose left stem runs down below the
    baseline, the way the Greek letter is written.

    Parameters
    ----------
    img : ndarray, shape (H, W, 3), uint8
        The image, drawn on in place.
    text : str
        The line (ASCII and µ).
    org : tuple of int
        Left end of its baseline [px].
    scale : float
        Size relative to a 800 px view (the font is 1.0 × ``scale`` high).
    colour : tuple of int
        RGB.

    Returns
    -------
    int
        The x just right of the text [px].
    """
    font, size = cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale * 2
    x, y = org
    for k, part in enumerate(text.split("µ")):
        if k:  # a µ before this part
            (w, h), _ = cv2.getTextSize("u", font, size, 1)
            cv2.putText(img, "u", (x, y), font, size, colour, 1, cv2.LINE_AA)
            stem = x + max(1, round(0.1 * w))
            cv2.line(img, (stem, y - h // 2), (stem, y + round(0.35 * h)), colour, 1, cv2.LINE_AA)
            x += w
        if part:
            cv2.putText(img, part, (x, y), font, size, colour, 1, cv2.LINE_AA)
            x += cv2.getTextSize(part, font, size, 1)[0][0]
    return x


def caption(frame: np.ndarray, text: str) -> np.ndarray:
    """A copy of a colour view with ``text`` on a dark band along its bottom edge.

    Parameters
    ----------
    frame : ndarray, shape (H, W, 3), uint8
        A frame of :meth:`FrameRenderer.rgb_frame`.
    text : str
        One line, e.g. an episode's outcome and return.

    Returns
    -------
    ndarray, shape (H, W, 3), uint8
    """
    out = frame.copy()
    scale = out.shape[1] / 800.0
    band = max(12, round(44 * scale))
    out[-band:] = (out[-band:] * 0.25).astype(np.uint8)
    put_text(
        out, text, (round(16 * scale), out.shape[0] - round(14 * scale)), scale, (255, 255, 255)
    )
    return out
