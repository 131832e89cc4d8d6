"""The pymunk world of in-plane cell rotation: holding pipette, cell, polar body, injection pipette.

World frame: origin at the cell centre (the cell is pinned there and only rotates), +x to three
o'clock, +y to twelve o'clock, lengths in micrometres, angles in radians counter-clockwise from +x.

Bodies and shapes
-----------------
* **Holding pipette** — static rectangle on the left, ``holding_outer_diameter_um`` tall
  (y in [-D/2, D/2]); its right face touches the cell's leftmost point at the start (tangent).
  The cell is held by aspiration, so the cell and the holding pipette do not collide in pymunk:
  the holding pipette only blocks the injection pipette.
* **Cell** — dynamic body pinned at the origin by a ``PivotJoint``; its shape is a 64-vertex
  polygon inscribed in the ellipse with semi-axes a (major, along the body's x axis) and b.
* **Polar body** — a circle on the same body, inside the cell edge: its centre lies at distance
  r_edge − r_pb from the cell centre in the polar body's direction. It is a sensor (it is drawn and
  turns with the cell, but the pipette pokes the zona pellucida, not the polar body).
* **Injection pipette** — kinematic right-angled trapezoid pointing left. Its tip, the point
  :attr:`World.tip_um`, is the lower-left vertex; the bottom edge runs horizontally to the right,
  the top edge is ``injection_outer_diameter_um`` higher, and the bevel rises from the tip to
  (tip_x + D / tan 2λ, tip_y + D), so the tip's apex angle is 2λ.

Contact and rotation (Eq. 1-4)
------------------------------
Each :meth:`World.move` translates the pipette and steps the space once. A collision handler
between the pipette and the cell reads pymunk's contact points: the deepest penetration is the
indentation d, the cell-side contact point gives the contact normal direction α (the ellipse
normal, ``contact_normal_angle``). From d the handler computes F_In (Eq. 1) and F_I (Eq. 2), from
α and the aspiration force F_H the minimum rotation force F_I.min (Eq. 3), and applies Eq. 4: the
cell body's angle is turned by Δφ_in, the change of the polar angle about the centre of the
pipette's contact point over this move, when F_I ≥ F_I.min, and not at all otherwise. The
collision itself is not resolved by pymunk's solver (``process_collision = False``): the cell
deforms (the pipette indents it) instead of being pushed away.

Ctrl-C
------
pymunk calls this module's Python code (the collision handler, the shape queries) through cffi
callbacks, and cffi prints and drops an exception raised in one ("Exception ignored from cffi
callback"), so a ``KeyboardInterrupt`` that lands there would be lost, or worse, a query would
silently miss a hit. When SIGINT interrupts the main thread inside one of pymunk's callbacks,
the world's SIGINT handler therefore only notes it, and :meth:`World.move` raises
``KeyboardInterrupt`` once the move is complete. The handler is installed when a world is built
in the main thread and SIGINT still has Python's default handler; anywhere else it behaves
exactly like that default. (A Ctrl-C noted in a callback of a bare ``world.space.step()`` is
raised by the next move.)

A move that would make the injection pipette overlap the holding pipette is refused: the pipette
stays where it was and the result says ``blocked``. A world cannot start with the injection
pipette overlapping either the holding pipette or the cell (its zona's outer edge, the polygon
the contacts are read on): the first move would otherwise report an indentation, and a turn,
that no approach produced.
"""

from __future__ import annotations

import math
import signal
import threading
from dataclasses import dataclass
from typing import Any, NamedTuple

import pymunk
import pymunk._callbacks

from cellsim import mechanics
from cellsim.params import PipetteParams, SimParams

__all__ = [
    "ELLIPSE_VERTICES",
    "MoveResult",
    "StartOverlapError",
    "World",
    "WorldState",
    "injection_pipette_outline_um",
]

ELLIPSE_VERTICES = 64
"""Vertices of the polygon that approximates the cell ellipse (area within 0.2 %)."""

PIPETTE_LENGTH_UM = 1000.0
"""Length of the injection pipette's modelled part [µm]; it reaches past any field of view."""

HOLDING_LENGTH_UM = 1000.0
"""Length of the holding pipette's modelled part [µm]."""

STEP_DT_S = 1.0 / 60.0
"""Time step of the pymunk space per move [s]. The cell is quasi-static (Section II-A), so the
value only matters to pymunk's bookkeeping, not to the result."""

UM_TO_M = 1e-6
"""The one place where the world converts its micrometres to the mechanics' metres."""

_CAT_CELL, _CAT_POLAR, _CAT_HOLDING, _CAT_PIPETTE = 1, 2, 4, 8
_TYPE_CELL, _TYPE_HOLDING, _TYPE_PIPETTE = 1, 2, 3


class StartOverlapError(ValueError):
    """A world would start with the injection pipette inside the cell or the holding pipette."""


class _InterruptGuard:
    """Defers SIGINT that lands in a pymunk callback (see "Ctrl-C" in the module docstring)."""

    def __init__(self) -> None:
        self.pending = False

    def handle(self, signum: int, frame: Any) -> None:
        """The SIGINT handler: note the interrupt inside a pymunk callback, raise it elsewhere.

        ``frame`` is the main thread's frame that the signal interrupted; a frame of pymunk's
        callback module below it means that cffi would drop the exception.
        """
        f = frame
        while f is not None:
            if f.f_code.co_filename == _PYMUNK_CALLBACKS:
                self.pending = True
                return
            f = f.f_back
        signal.default_int_handler(signum, frame)

    def raise_pending(self) -> None:
        """Raise the ``KeyboardInterrupt`` noted inside a callback, if any."""
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt

    def install(self) -> None:
        """Replace Python's default SIGINT handler by :meth:`handle` (main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            return
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            signal.signal(signal.SIGINT, self.handle)


_PYMUNK_CALLBACKS = pymunk._callbacks.__file__
"""The module whose functions cffi calls back from pymunk's C code."""
_GUARD = _InterruptGuard()


def injection_pipette_outline_um(
    pipettes: PipetteParams,
) -> tuple[tuple[float, float], ...]:
    """The injection pipette's outline relative to its tip [µm]: a bevelled rod, tip first.

    The tip is the lower left corner; the rod, ``injection_outer_diameter_um`` thick, runs
    :data:`PIPETTE_LENGTH_UM` along +x, and its upper edge starts ``d / tan 2λ`` further on
    (the bevel of the full apex angle 2λ, ``half_apex_deg``). Counter-clockwise.
    """
    d = pipettes.injection_outer_diameter_um
    bevel = d / math.tan(2.0 * pipettes.half_apex_rad)
    return ((0.0, 0.0), (PIPETTE_LENGTH_UM, 0.0), (PIPETTE_LENGTH_UM, d), (bevel, d))


class MoveResult(NamedTuple):
    """What happened during one :meth:`World.move` (an immutable record).

    Contact quantities are measured after the pipette's translation and before this move's
    rotation, i.e. at the configuration where Eq. 4 is decided. A named tuple rather than a
    frozen dataclass because one is made every step (it is several times cheaper to build).

    Attributes
    ----------
    tip_um : tuple of float
        Pipette tip position (x, y) after the move [µm].
    blocked : bool
        The move was refused because the pipette would have entered the holding pipette.
    in_contact : bool
        The pipette touches (indents) the cell.
    contact_point_um : tuple of float or None
        Contact point on the cell surface [µm], None without contact.
    indentation_um : float
        Indentation depth d [µm] (0 without contact).
    indentation_force_n : float
        F_In, Eq. 1 [N].
    force_n : float
        F_I, the maximal injection force, Eq. 2 [N].
    min_force_n : float
        F_I.min, Eq. 3 [N]; +inf when self-locking or without contact.
    contact_angle_rad : float
        α, direction of the outward contact normal [rad]; NaN without contact.
    delta_phi_in_rad : float
        Δφ_in, polar-angle change of the pipette's contact point over the move [rad].
    rotation_rad : float
        Δφ_cell applied to the cell this move (Eq. 4) [rad].
    polar_angle_rad : float
        Direction of the polar body from the cell centre after the move [rad], in (-π, π].
    """

    tip_um: tuple[float, float]
    blocked: bool
    in_contact: bool
    contact_point_um: tuple[float, float] | None
    indentation_um: float
    indentation_force_n: float
    force_n: float
    min_force_n: float
    contact_angle_rad: float
    delta_phi_in_rad: float
    rotation_rad: float
    polar_angle_rad: float


@dataclass(frozen=True)
class WorldState:
    """Everything needed to rebuild a :class:`World` exactly (a snapshot).

    Attributes
    ----------
    params : SimParams
        The episode's parameters.
    tip_um : tuple of float
        Pipette tip position [µm].
    cell_angle_rad : float
        Rotation of the cell body [rad] (its major-axis direction).
    polar_offset_rad : float
        Polar body direction in the cell body's frame [rad].
    moves : int
        Number of moves made so far.
    """

    params: SimParams
    tip_um: tuple[float, float]
    cell_angle_rad: float
    polar_offset_rad: float
    moves: int


class World:
    """A pymunk space holding the two pipettes and the cell.

    Parameters
    ----------
    params : SimParams
        Cell, pipette and contact parameters.
    polar_angle_rad : float
        Initial direction of the polar body from the cell centre [rad].
    tip_um : tuple of float
        Initial pipette tip position (x, y) [µm]. The pipette must overlap neither the holding
        pipette nor the cell (a :class:`StartOverlapError`, a ``ValueError``, says which).
    major_axis_angle_rad : float, default 0
        Initial direction of the cell's major axis [rad].

    Examples
    --------
    >>> from cellsim.params import PipetteParams, SimParams
    >>> w = World(SimParams(), polar_angle_rad=math.pi / 2, tip_um=(150.0, 0.0))
    >>> r = w.move(-1.0, 0.0)
    >>> r.tip_um, r.in_contact
    ((149.0, 0.0), False)
    """

    def __init__(
        self,
        params: SimParams,
        polar_angle_rad: float,
        tip_um: tuple[float, float],
        major_axis_angle_rad: float = 0.0,
    ) -> None:
        for name, value in (
            ("polar_angle_rad", polar_angle_rad),
            ("major_axis_angle_rad", major_axis_angle_rad),
            ("tip_um[0]", tip_um[0]),
            ("tip_um[1]", tip_um[1]),
        ):
            if not math.isfinite(value):
                raise ValueError(f"World {name}: expected a finite number, got {value!r}")
        self._build(
            WorldState(
                params=params,
                tip_um=(float(tip_um[0]), float(tip_um[1])),
                cell_angle_rad=float(major_axis_angle_rad),
                polar_offset_rad=float(polar_angle_rad) - float(major_axis_angle_rad),
                moves=0,
            )
        )
        inside_holding = self._overlaps_holding()
        depth = self._cell_overlap_um()
        if _GUARD.pending:
            _GUARD.raise_pending()
        if inside_holding:
            raise StartOverlapError(
                f"World tip_um = {tip_um!r} puts the pipette inside the holding pipette"
            )
        if depth > 0.0:
            raise StartOverlapError(
                f"World tip_um = {tip_um!r} puts the pipette inside the cell ({depth:.2g} µm into"
                " the zona); start it clear of the cell"
            )

    # ------------------------------------------------------------------ construction
    def _build(self, state: WorldState) -> None:
        _GUARD.install()
        self._params = p = state.params
        self._moves = state.moves
        self._polar_offset_rad = state.polar_offset_rad
        a, b = p.cell.semi_major_um, p.cell.semi_minor_um
        self._a_um, self._b_um = a, b
        self._holding_force_n = p.holding_force_n
        # Derived mechanics constants, computed once per episode.
        self._hertz_n_per_m2 = float(
            mechanics.indentation_force(
                1.0, p.cell.youngs_modulus_pa, p.pipettes.half_apex_rad, p.cell.poisson_ratio
            )
        )
        self._friction_factor = math.sqrt(1.0 + p.contact.mu_injection**2)  # 1 / cos β, Eq. 2

        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        self._space = space
        self._add_holding_pipette(state)
        self._add_cell(state)
        self._add_injection_pipette(state)
        self._contact: dict[str, Any] | None = None
        self._last_move_um = (0.0, 0.0)  # a bare space.step() by a user sees a zero move
        self._callback_error: BaseException | None = None
        space.on_collision(_TYPE_PIPETTE, _TYPE_CELL, pre_solve=self._on_cell_contact)
        space.on_collision(_TYPE_PIPETTE, _TYPE_HOLDING, pre_solve=_ignore_collision)

    def _add_holding_pipette(self, state: WorldState) -> None:
        p = state.params
        a, b = self._a_um, self._b_um
        # Tangent at the start: the face touches the cell's leftmost point for the initial
        # orientation (the cell is aspirated against it; it does not collide afterwards).
        c, s = math.cos(state.cell_angle_rad), math.sin(state.cell_angle_rad)
        # The holding face depends on the orientation the cell had when it was placed, which a
        # snapshot keeps through holding_face_um.
        face = getattr(self, "_holding_face_um", None)
        if face is None:
            face = -math.sqrt((a * c) ** 2 + (b * s) ** 2)
        self._holding_face_um = face
        half = 0.5 * p.pipettes.holding_outer_diameter_um
        self._holding_rect_um = (face - HOLDING_LENGTH_UM, -half, face, half)
        shape = pymunk.Poly(
            self._space.static_body,
            [
                (face - HOLDING_LENGTH_UM, -half),
                (face, -half),
                (face, half),
                (face - HOLDING_LENGTH_UM, half),
            ],
        )
        shape.collision_type = _TYPE_HOLDING
        shape.filter = pymunk.ShapeFilter(categories=_CAT_HOLDING, mask=_CAT_PIPETTE)
        self._space.add(shape)
        self._holding_shape = shape

    def _add_cell(self, state: WorldState) -> None:
        p = state.params
        a, b = self._a_um, self._b_um
        verts = [
            (
                a * math.cos(2 * math.pi * k / ELLIPSE_VERTICES),
                b * math.sin(2 * math.pi * k / ELLIPSE_VERTICES),
            )
            for k in range(ELLIPSE_VERTICES)
        ]
        self._cell_vertices_body_um = tuple(verts)
        body = pymunk.Body(1.0, pymunk.moment_for_poly(1.0, verts))
        body.position = (0.0, 0.0)
        body.angle = state.cell_angle_rad
        self._set_angle_cache(state.cell_angle_rad)
        shape = pymunk.Poly(body, verts)
        shape.collision_type = _TYPE_CELL
        shape.filter = pymunk.ShapeFilter(categories=_CAT_CELL, mask=_CAT_PIPETTE)
        r_pb = p.cell.polar_body_radius_um
        off = state.polar_offset_rad
        r_edge = self._edge_radius_body(off)
        polar = pymunk.Circle(
            body, r_pb, offset=((r_edge - r_pb) * math.cos(off), (r_edge - r_pb) * math.sin(off))
        )
        polar.sensor = True
        polar.filter = pymunk.ShapeFilter(categories=_CAT_POLAR, mask=0)
        pin = pymunk.PivotJoint(self._space.static_body, body, (0.0, 0.0))
        self._space.add(body, shape, polar, pin)
        self._cell_body, self._cell_shape, self._polar_shape = body, shape, polar

    def _add_injection_pipette(self, state: WorldState) -> None:
        self._pipette_local_um = injection_pipette_outline_um(state.params.pipettes)
        body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        body.position = state.tip_um
        shape = pymunk.Poly(body, self._pipette_local_um)
        shape.collision_type = _TYPE_PIPETTE
        shape.filter = pymunk.ShapeFilter(categories=_CAT_PIPETTE, mask=_CAT_CELL | _CAT_HOLDING)
        self._space.add(body, shape)
        self._pipette_body, self._pipette_shape = body, shape
        self._tip_um = state.tip_um

    def _set_angle_cache(self, angle_rad: float) -> None:
        # Mirrors of the cell body's angle, read every step without crossing into pymunk.
        self._angle = float(angle_rad)
        self._polar = float(mechanics.wrap_angle(self._angle + self._polar_offset_rad))

    def _edge_radius_body(self, phi_body_rad: float) -> float:
        """Distance from the centre to the ellipse edge in a body-frame direction [µm]."""
        a, b = self._a_um, self._b_um
        c, s = math.cos(phi_body_rad), math.sin(phi_body_rad)
        return a * b / math.sqrt((b * c) ** 2 + (a * s) ** 2)

    # ------------------------------------------------------------------ snapshot / pickle
    def snapshot(self) -> WorldState:
        """Return the state from which :meth:`from_state` rebuilds this world exactly."""
        return WorldState(
            params=self._params,
            tip_um=self._tip_um,
            cell_angle_rad=self._angle,
            polar_offset_rad=self._polar_offset_rad,
            moves=self._moves,
        )

    @classmethod
    def from_state(cls, state: WorldState, holding_face_um: float | None = None) -> World:
        """Rebuild a world from a :class:`WorldState`."""
        world = cls.__new__(cls)
        if holding_face_um is not None:
            world._holding_face_um = holding_face_um
        world._build(state)
        return world

    def copy(self) -> World:
        """An independent world in the same state."""
        return World.from_state(self.snapshot(), self._holding_face_um)

    def __getstate__(self) -> dict[str, Any]:
        return {"state": self.snapshot(), "holding_face_um": self._holding_face_um}

    def __setstate__(self, data: dict[str, Any]) -> None:
        self._holding_face_um = data["holding_face_um"]
        self._build(data["state"])

    # ------------------------------------------------------------------ queries
    @property
    def params(self) -> SimParams:
        """The world's parameters."""
        return self._params

    @property
    def space(self) -> pymunk.Space:
        """The underlying pymunk space (for inspection and drawing; do not edit)."""
        return self._space

    @property
    def moves(self) -> int:
        """Number of :meth:`move` calls so far."""
        return self._moves

    @property
    def tip_um(self) -> tuple[float, float]:
        """Pipette tip position (x, y) [µm]."""
        return self._tip_um

    @property
    def major_axis_angle_rad(self) -> float:
        """Direction of the cell's major axis [rad] (the cell body's angle, unwrapped)."""
        return self._angle

    @property
    def polar_angle_rad(self) -> float:
        """Direction of the polar body from the cell centre [rad], in (-π, π]."""
        return self._polar

    @property
    def polar_body_center_um(self) -> tuple[float, float]:
        """Centre of the polar body in the world frame [µm]."""
        x, y = self._cell_body.local_to_world(self._polar_shape.offset)
        return (float(x), float(y))

    @property
    def polar_body_radius_um(self) -> float:
        """Radius of the polar body [µm]."""
        return self._params.cell.polar_body_radius_um

    @property
    def holding_rect_um(self) -> tuple[float, float, float, float]:
        """Holding pipette rectangle (x0, y0, x1, y1) [µm]; x1 is its face at the cell."""
        return self._holding_rect_um

    @property
    def cell_vertices_body_um(self) -> tuple[tuple[float, float], ...]:
        """Vertices of the cell polygon in the cell body's frame [µm] (major axis along x)."""
        return self._cell_vertices_body_um

    def cell_vertices_um(self) -> list[tuple[float, float]]:
        """Vertices of the cell polygon in the world frame [µm]."""
        body = self._cell_body
        return [tuple(body.local_to_world(v)) for v in self._cell_shape.get_vertices()]

    def pipette_vertices_um(self) -> list[tuple[float, float]]:
        """Vertices of the injection pipette trapezoid in the world frame [µm] (tip first)."""
        x0, y0 = self._tip_um
        return [(x0 + x, y0 + y) for x, y in self._pipette_local_um]

    def threshold_depth_um(self, alpha_rad: float) -> float:
        """Indentation at which a contact with normal direction α rotates the cell [µm]."""
        p = self._params
        d_m = mechanics.rotation_threshold_depth(
            alpha_rad,
            p.cell.youngs_modulus_pa,
            p.pipettes.half_apex_rad,
            p.cell.poisson_ratio,
            p.contact.mu_holding,
            p.contact.mu_injection,
            self._holding_force_n,
        )
        return float(d_m) / UM_TO_M

    # ------------------------------------------------------------------ dynamics
    def _overlaps_holding(self) -> bool:
        # Broad phase on the bounding boxes; pymunk decides whenever they intersect.
        _, y0, x1, y1 = self._holding_rect_um
        tx, ty = self._pipette_body.position
        d = self._pipette_local_um[2][1]
        if tx >= x1 or ty >= y1 or ty + d <= y0:
            return False
        self._space.reindex_shapes_for_body(self._pipette_body)
        return any(
            q.shape is self._holding_shape for q in self._space.shape_query(self._pipette_shape)
        )

    def _cell_overlap_um(self) -> float:
        """How deep the injection pipette's outline is inside the cell polygon [µm] (0: clear).

        The cell polygon is the zona's outer edge, the surface the pipette indents; touching it
        is not an overlap.
        """
        self._space.reindex_shapes_for_body(self._pipette_body)
        depth = 0.0
        for q in self._space.shape_query(self._pipette_shape):
            if q.shape is self._cell_shape:
                for point in q.contact_point_set.points:
                    depth = max(depth, -point.distance)
        return depth

    def _on_cell_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        """Collision callback: measure the indentation and apply Eq. 1-4."""
        try:
            self._apply_contact(arbiter)
        except BaseException as exc:  # pymunk's cffi layer would print and swallow it
            self._callback_error = exc

    def _apply_contact(self, arbiter: pymunk.Arbiter) -> None:
        arbiter.process_collision = False  # the cell deforms; pymunk must not push it away
        best = None
        for point in arbiter.contact_point_set.points:
            depth = -point.distance
            if best is None or depth > best[0]:
                best = (depth, point.point_a, point.point_b)
        if best is None or best[0] <= 0.0:
            return
        depth_um, on_pipette, on_cell = best
        theta = self._angle
        gamma = math.atan2(on_cell.y, on_cell.x) - theta
        alpha = float(mechanics.contact_normal_angle(gamma, self._a_um, self._b_um, theta))
        f_in = self._hertz_n_per_m2 * (depth_um * UM_TO_M) ** 2  # Eq. 1
        f_i = f_in * self._friction_factor  # Eq. 2
        c = self._params.contact
        f_min = float(
            mechanics.min_rotation_force(alpha, c.mu_holding, c.mu_injection, self._holding_force_n)
        )  # Eq. 3
        dx, dy = self._last_move_um
        before = math.atan2(on_pipette.y - dy, on_pipette.x - dx)
        delta_phi_in = float(mechanics.wrap_angle(math.atan2(on_pipette.y, on_pipette.x) - before))
        rotation = delta_phi_in if f_i >= f_min else 0.0  # Eq. 4
        if rotation:
            self._cell_body.angle = self._angle + rotation
            self._set_angle_cache(self._angle + rotation)
        self._contact = {
            "contact_point_um": (float(on_cell.x), float(on_cell.y)),
            "indentation_um": float(depth_um),
            "indentation_force_n": f_in,
            "force_n": f_i,
            "min_force_n": f_min,
            "contact_angle_rad": alpha,
            "delta_phi_in_rad": delta_phi_in,
            "rotation_rad": rotation,
        }

    def move(self, dx_um: float, dy_um: float) -> MoveResult:
        """Translate the injection pipette by (dx, dy) µm and apply the contact rules.

        Parameters
        ----------
        dx_um, dy_um : float
            Displacement of the pipette [µm] (an action of the env is ±1 µm along one axis).

        Returns
        -------
        MoveResult
            Contact, forces and rotation of this move.
        """
        old = self._tip_um
        new = (old[0] + float(dx_um), old[1] + float(dy_um))
        self._contact = None
        self._callback_error = None
        self._pipette_body.position = new
        blocked = self._overlaps_holding()
        if blocked:
            self._pipette_body.position = old
            self._space.reindex_shapes_for_body(self._pipette_body)
            new = old
        self._tip_um = new
        self._last_move_um = (new[0] - old[0], new[1] - old[1])
        self._space.step(STEP_DT_S)
        if self._callback_error is not None:
            raise self._callback_error
        # No force acts on the cell (collisions are not resolved), so it stays at rest.
        self._moves += 1
        polar = self.polar_angle_rad
        contact = self._contact
        if contact is None:
            result = MoveResult(
                tip_um=new,
                blocked=blocked,
                in_contact=False,
                contact_point_um=None,
                indentation_um=0.0,
                indentation_force_n=0.0,
                force_n=0.0,
                min_force_n=math.inf,
                contact_angle_rad=math.nan,
                delta_phi_in_rad=0.0,
                rotation_rad=0.0,
                polar_angle_rad=polar,
            )
        else:
            result = MoveResult(
                tip_um=new, blocked=blocked, in_contact=True, polar_angle_rad=polar, **contact
            )
        if _GUARD.pending:  # a Ctrl-C in a callback of this move, raised now that it is complete
            _GUARD.raise_pending()
        return result


def _ignore_collision(arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
    """Holding-pipette contacts are prevented by :meth:`World.move`; never resolve them."""
    arbiter.process_collision = False
