"""Scripted policies that read the simulator's true state: expert, noisy expert, naive baseline.

These policies stand in for the skilled operators of the paper's Section III. They are allowed to
know the episode's parameters (a skilled operator learns them by feel) and read them, with the
live geometry, from ``env.unwrapped.world``; they act only through the env's five discrete actions
(0 stay, 1 up, 2 down, 3 left, 4 right; 1 µm each).

How the expert rotates a cell
-----------------------------
The injection pipette's tip is its lower-left vertex; its bottom edge is horizontal and its top
edge 20 µm higher. Pressed onto the **top** of the cell, the flat bottom edge indents the cell at
twelve o'clock (contact normal α ≈ 90°); pressed onto the **bottom**, the flat top edge indents it
at six o'clock (α ≈ −90°). Both are far from the self-locking zone around three o'clock
(|α| ≤ arctan μ_I + arctan μ_H, Eq. 3) and close to the best contact angle. Sliding the pipette
1 µm to the **left** while it indents the top turns the cell counter-clockwise by ≈ 1/r rad
(r the distance of the pipette's edge from the cell centre, ≈ 57 µm, so ≈ 1° per step); on the
bottom the same slide turns it clockwise. Since the pipette starts on the right of the cell,
sliding left continues the approach, so the expert always slides left and picks the side from the
rotation it needs:

1. **Plan** (first step of an episode): for each side, estimate the steps needed — vertical travel
   to the working height, horizontal travel, the slide of r·(rotation − 5°), and a re-placement
   when one stroke cannot reach — and choose the cheaper side.
2. **Approach** at the working height from the right, clear of the cell, without leaving the field
   of view.
3. **Indent just past the rotation threshold**: the working height is the one at which the
   indentation d of the cell's extreme vertex (the deepest point under the flat edge) is the
   smallest value ≥ d_thr(α) + margin, with d_thr from Eq. 1-3
   (F_I(d) = F_I.min(α), :func:`cellsim.mechanics.rotation_threshold_depth`). The expert presses
   or lifts by 1 µm whenever the cell's turning (an ellipse's top moves as it turns) takes d out
   of that 1 µm band.
4. **Slide** left, turning the cell, until the polar body is within 5° of three o'clock (the env
   then ends the episode) or the tip reaches the left edge of the field of view.
5. **Lift and re-place**: lift until the pipette clears the cell, move right just far enough for
   the rotation still needed, press again, and slide again.

The **naive** baseline ("push hard and slide") always works on the top of the cell at a fixed
indentation of :data:`NAIVE_DEPTH_UM` (deeper than any threshold of the paper's ranges), slides
left or right by the sign of the polar angle, and re-places the pipette the same way; it knows no
Eq. 1-3 and does not choose its side. The **noisy expert** adds a human operator's imperfections to
the expert: random actions, over-indentation and hesitation.

All per-step computation is pure-Python float arithmetic (no numpy) so that thousands of episodes
run quickly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cellsim import mechanics
from cellsim.params import PAPER_RANGES, SimParams
from cellsim.task import FIELD_OF_VIEW_UM, MAX_EPISODE_STEPS, SUCCESS_TOLERANCE_DEG
from cellsim.world import ELLIPSE_VERTICES, UM_TO_M, World

__all__ = [
    "DEFAULT_DEPTH_MARGIN_UM",
    "NAIVE_DEPTH_UM",
    "ExpertPolicy",
    "NaivePolicy",
    "NoisyExpertPolicy",
    "ProbingExpertPolicy",
    "StrokeController",
]

STAY, UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3, 4
TOP, BOTTOM = 1, -1

DEFAULT_DEPTH_MARGIN_UM = 0.05
"""How far past the rotation threshold depth the expert indents [µm] (guards against rounding)."""

NAIVE_DEPTH_UM = 8.0
"""Fixed indentation of the naive baseline [µm]: deeper than the largest rotation threshold of the
paper's parameter ranges (≈ 6.2 µm at twelve o'clock), so it always turns the cell."""

PROBE_BELIEF: dict[str, float] = {
    "youngs_modulus_pa": PAPER_RANGES["youngs_modulus_pa"][1],
    "mu_holding": PAPER_RANGES["mu_holding"][0],
    "mu_injection": PAPER_RANGES["mu_injection"][0],
    "holding_pressure_pa": PAPER_RANGES["holding_pressure_pa"][0],
}
"""What the probing expert assumes of the mechanics it cannot see: the corner of the paper's
ranges with the smallest rotation threshold (stiffest cell, least friction, weakest suction), so
that it starts below every cell's threshold and probes upwards."""

PROBE_STEP_UM = 1.0
"""How much deeper the probing expert indents after a slide that did not turn the cell [µm]."""

PROBE_TURN_RAD = 1e-4
"""A slide that turns the cell by less than this [rad] counts as not turning it."""

PROBE_MAX_UM = 15.0
"""The probing expert adds at most this much depth to its belief [µm]."""

FOV_MARGIN_UM = 0.5
"""Distance the tip keeps from the left edge of the field of view [µm]."""

CLEARANCE_UM = 0.5
"""Gap left between pipette and cell when the pipette travels past the cell lifted [µm]."""

COVER_MARGIN_UM = 0.5
"""The flat edge must reach this far past the cell's extreme vertex to indent it there [µm]."""

ROTATION_ONSET_UM = 4.0
"""How far right of the last covering position rotation typically starts while the pipette
slides in at working height (its corner already indents the cell) [µm]; used in planning."""

CORNER_MARGIN_UM = 0.15
"""Extra margin when the pipette's corner, not its flat edge, indents the cell [µm]: the
expert's estimate of a corner's indentation and contact angle is within ≈ 0.1 µm of pymunk's."""

ENTRY_ANGLES_DEG = (90.0, 70.0, 55.0, 45.0)
"""Polar angles (from three o'clock, towards the working side) at which the expert may let the
pipette's corner enter the cell [deg]: 90 is the flat approach (least force); lower entries start
turning the cell earlier at a larger threshold force, used only when the step budget needs it."""

BUDGET_FRACTION = 0.9
"""A plan is taken as fitting the step budget when its estimated steps are below this fraction
of the steps left (the estimate ignores a few presses and lifts)."""

_TOL_RAD = math.radians(SUCCESS_TOLERANCE_DEG)
_TWO_PI = 2.0 * math.pi
_STEP_ANGLES = tuple(_TWO_PI * k / ELLIPSE_VERTICES for k in range(ELLIPSE_VERTICES))


def _unwrap_env(env: Any) -> Any:
    return getattr(env, "unwrapped", env)


def _world_of(env: Any) -> World:
    """The live world of an env (wrapped or not) or of a :class:`cellsim.task.CellRotationTask`."""
    env = _unwrap_env(env)
    world = getattr(env, "world", None)
    if world is None:
        raise RuntimeError("the env has no world: call env.reset() before act()")
    return world


def _world_and_budget(env: Any) -> tuple[World, int]:
    """The live world and the steps left in the episode (from the env's task, if it has one)."""
    world = _world_of(env)
    task = getattr(_unwrap_env(env), "task", None)
    limit = int(getattr(task, "max_episode_steps", MAX_EPISODE_STEPS))
    return world, max(1, limit - int(getattr(task, "steps", world.moves)))


class _Episode:
    """Constants of one episode's world, computed once (pure floats).

    The geometry (cell axes, pipette shape, holding pipette) is the world's, as seen under the
    microscope; the mechanics (E, ν, μ_H, μ_I, P_H) are those of ``mechanics_params`` when given
    (a belief), else the world's true ones.
    """

    def __init__(self, world: World, mechanics_params: SimParams | None = None) -> None:
        p = world.params
        m = p if mechanics_params is None else mechanics_params
        self.a = p.cell.semi_major_um
        self.b = p.cell.semi_minor_um
        self.thick = p.pipettes.injection_outer_diameter_um
        self.bevel = self.thick / math.tan(2.0 * p.pipettes.half_apex_rad)
        self.mu_h = float(m.contact.mu_holding)
        self.mu_i = float(m.contact.mu_injection)
        self.f_h = float(m.holding_force_n)
        nu = m.cell.poisson_ratio
        # Eq. 1 per unit depth², expressed in N/µm², and cos β of Eq. 2.
        stiff_m = (2.0 / math.pi) * math.tan(p.pipettes.half_apex_rad)
        stiff_m *= m.cell.youngs_modulus_pa / (1.0 - nu * nu)
        self.stiffness_n_per_um2 = stiff_m * UM_TO_M * UM_TO_M
        self.cos_beta = 1.0 / math.sqrt(1.0 + self.mu_i * self.mu_i)
        _, hy0, hx1, hy1 = world.holding_rect_um
        self.holding_face = hx1
        self.holding_y = (hy0, hy1)
        self.reach = max(self.a, self.b)  # no vertex is farther from the centre

    def threshold_um(self, alpha_rad: float) -> float:
        """Eq. 1-3 inverted: indentation at which a contact of normal α turns the cell [µm]."""
        f_min = mechanics.min_rotation_force(float(alpha_rad), self.mu_h, self.mu_i, self.f_h)
        if f_min == math.inf:
            return math.inf
        return math.sqrt(f_min * self.cos_beta / self.stiffness_n_per_um2)

    def edge_radius(self, phi_body_rad: float) -> float:
        """Distance from the centre to the ellipse edge in a body-frame direction [µm]."""
        c, s = math.cos(phi_body_rad), math.sin(phi_body_rad)
        return self.a * self.b / math.sqrt((self.b * c) ** 2 + (self.a * s) ** 2)

    def point_depth(self, px: float, py: float, theta: float) -> tuple[float, float]:
        """How deep a point lies inside the cell polygon [µm] (negative outside), and α there.

        The depth is the distance to the nearest polygon edge, as pymunk measures a corner
        poking into the cell; α is the ellipse normal at the point's direction.
        """
        a, b = self.a, self.b
        c, s = math.cos(theta), math.sin(theta)
        bx, by = px * c + py * s, -px * s + py * c
        t = math.atan2(by / b, bx / a)
        k0 = math.floor(t / _TWO_PI * ELLIPSE_VERTICES)
        depth = math.inf
        for k in (k0 - 1, k0, k0 + 1):
            t1 = _STEP_ANGLES[k % ELLIPSE_VERTICES]
            t2 = _STEP_ANGLES[(k + 1) % ELLIPSE_VERTICES]
            x1, y1 = a * math.cos(t1), b * math.sin(t1)
            ex, ey = a * math.cos(t2) - x1, b * math.sin(t2) - y1
            norm = math.hypot(ex, ey)
            depth = min(depth, -((bx - x1) * ey - (by - y1) * ex) / norm)
        gamma = math.atan2(by, bx)
        alpha = math.atan2(a * a * math.sin(gamma), b * b * math.cos(gamma)) + theta
        return depth, mechanics.wrap_angle(alpha)

    def extreme_vertex(self, theta: float, side: int) -> tuple[float, float, float]:
        """The cell polygon's highest (side=TOP) or lowest vertex: (x, y, α of its normal)."""
        a, b = self.a, self.b
        c, s = math.cos(theta), math.sin(theta)
        # world y of vertex t is a·cos t·sin θ + b·sin t·cos θ; its maximum is at t* below.
        t_star = math.atan2(b * c, a * s)
        if side == BOTTOM:
            t_star += math.pi
        k0 = math.floor(t_star / _TWO_PI * ELLIPSE_VERTICES)
        best = None
        for k in (k0 - 1, k0, k0 + 1, k0 + 2):
            t = _STEP_ANGLES[k % ELLIPSE_VERTICES]
            lx, ly = a * math.cos(t), b * math.sin(t)
            y = lx * s + ly * c
            if best is None or side * y > side * best[1]:
                best = (lx * c - ly * s, y, lx, ly)
        x, y, lx, ly = best
        gamma = math.atan2(ly, lx)
        alpha = math.atan2(a * a * math.sin(gamma), b * b * math.cos(gamma)) + theta
        return x, y, mechanics.wrap_angle(alpha)


@dataclass(frozen=True)
class _Geometry:
    """Where the pipette is relative to the cell on the working side, for one step."""

    depth_um: float  # virtual indentation of the extreme vertex at the current height
    threshold_um: float  # d_thr(α) of that vertex
    covered: bool  # the flat edge reaches past the extreme vertex
    x_cover_max: float  # largest tip x at which the edge still covers the vertex
    x_min: float  # smallest tip x allowed (field of view, holding pipette)
    x_clear: float  # at tip x ≥ x_clear the pipette cannot touch the cell
    radius_um: float  # distance of the pressing edge from the cell centre


@dataclass(frozen=True)
class _Plan:
    """The side, the slide direction and the entry angle chosen for an episode."""

    side: int  # TOP or BOTTOM
    slide: int  # LEFT or RIGHT
    entry_rad: float  # polar angle where the corner enters the cell (π/2: flat approach)
    cost: float  # estimated steps


class StrokeController:
    """The stroke machine shared by the expert, the noisy expert and the naive baseline.

    Parameters
    ----------
    depth_margin_um : float
        Indentation past the threshold depth d_thr(α) aimed at [µm].
    fixed_depth_um : float or None
        If given, indent to this depth instead of d_thr + margin (the naive baseline).
    choose_side : bool
        Pick the cheapest of top and bottom and of the entry angles (expert); otherwise always
        work on the top, enter flat and slide in the direction that turns the cell the short way
        (naive).
    """

    def __init__(
        self,
        depth_margin_um: float = DEFAULT_DEPTH_MARGIN_UM,
        fixed_depth_um: float | None = None,
        choose_side: bool = True,
        probe_step_um: float | None = None,
    ) -> None:
        if not math.isfinite(depth_margin_um) or depth_margin_um < 0.0:
            raise ValueError(f"depth_margin_um = {depth_margin_um!r} must be ≥ 0")
        if fixed_depth_um is not None and not fixed_depth_um > 0.0:
            raise ValueError(f"fixed_depth_um = {fixed_depth_um!r} must be > 0")
        self.depth_margin_um = float(depth_margin_um)
        if probe_step_um is not None and not 0.0 < probe_step_um <= 5.0:
            raise ValueError(f"probe_step_um = {probe_step_um!r} must be in (0, 5] µm")
        self.fixed_depth_um = fixed_depth_um
        self.choose_side = bool(choose_side)
        self.probe_step_um = probe_step_um
        self.extra_depth_um = 0.0
        self.reset()

    def reset(self) -> None:
        """Forget the current episode; the next :meth:`action` plans afresh."""
        self._world: World | None = None
        self.plan: _Plan | None = None
        self.mode = "stroke"
        self.probe_depth_um = 0.0  # depth added by probing in this episode [µm]
        self._slide_from_rad: float | None = None  # polar angle before the last flat slide

    def skip_probe(self) -> None:
        """The action last returned was not taken: do not judge the threshold by its outcome."""
        self._slide_from_rad = None

    def _expect_turn(self, world: World) -> None:
        """When probing: the action about to be returned should turn the cell; check next step."""
        if self.probe_step_um is not None:
            self._slide_from_rad = world.polar_angle_rad

    # ------------------------------------------------------------------ geometry
    def _geometry(self, world: World, side: int) -> tuple[_Geometry, float, float]:
        ep = self._ep
        tip_x, tip_y = world.tip_um
        x_e, y_e, alpha = ep.extreme_vertex(world.major_axis_angle_rad, side)
        edge = tip_y if side == TOP else tip_y + ep.thick
        depth = side * (y_e - edge)
        thr = ep.threshold_um(alpha)
        offset = 0.0 if side == TOP else ep.bevel
        x_cover_max = x_e - offset - COVER_MARGIN_UM
        x_min = FIELD_OF_VIEW_UM[0] + FOV_MARGIN_UM
        target = self._target_depth(thr)
        lane_bottom = y_e - side * target - (0.0 if side == TOP else ep.thick)
        hy0, hy1 = ep.holding_y
        if lane_bottom < hy1 + 1.0 and lane_bottom + ep.thick > hy0 - 1.0:
            x_min = max(x_min, ep.holding_face + FOV_MARGIN_UM)
        geo = _Geometry(
            depth_um=depth,
            threshold_um=thr,
            covered=tip_x <= x_cover_max,
            x_cover_max=x_cover_max,
            x_min=x_min,
            x_clear=ep.reach + CLEARANCE_UM,
            radius_um=abs(y_e - side * target),
        )
        return geo, tip_x, tip_y

    def _target_depth(self, threshold_um: float) -> float:
        if self.fixed_depth_um is not None:
            return self.fixed_depth_um + self.extra_depth_um
        return threshold_um + self.depth_margin_um + self.extra_depth_um + self.probe_depth_um

    def _corner(self, tip_x: float, tip_y: float, side: int) -> tuple[float, float]:
        """The pipette corner that pokes the cell on this side: the tip, or the bevel's top."""
        if side == TOP:
            return tip_x, tip_y
        return tip_x + self._ep.bevel, tip_y + self._ep.thick

    @staticmethod
    def _needed_rad(polar: float, direction: int) -> float:
        """Rotation still needed [rad] turning counter-clockwise (+1) or clockwise (-1)."""
        return (-direction * polar) % _TWO_PI

    # ------------------------------------------------------------------ planning
    def _plan(self, world: World, budget_steps: int) -> None:
        self._world = world
        belief = None
        if self.probe_step_um is not None:
            belief = world.params.replace(**PROBE_BELIEF)
        self._ep = _Episode(world, belief)
        self.mode = "stroke"
        polar = world.polar_angle_rad
        if not self.choose_side:
            slide = LEFT if polar < 0.0 else RIGHT
            self.plan = _Plan(TOP, slide, math.pi / 2, math.nan)
            # Sliding right needs the pipette placed on the left of the cell first.
            self.mode = "stroke" if slide == LEFT else "place"
            return
        plans = [
            self._cost(world, side, math.radians(entry_deg))
            for side in (TOP, BOTTOM)
            for entry_deg in ENTRY_ANGLES_DEG
        ]
        # The flat entry at twelve/six o'clock needs the least force; poke the corner in
        # lower (earlier, at a larger threshold) only when the step budget requires it.
        fits = [p for p in plans if p.cost <= BUDGET_FRACTION * budget_steps]
        if fits:
            self.plan = min(fits, key=lambda p: (-p.entry_rad, p.cost, -p.side))
        else:
            self.plan = min(plans, key=lambda p: (p.cost, -p.entry_rad, -p.side))

    def _cost(self, world: World, side: int, entry_rad: float) -> _Plan:
        """Estimated steps of a plan: travel, slides and re-placements (all left slides)."""
        ep = self._ep
        geo, tip_x, tip_y = self._geometry(world, side)
        target = self._target_depth(geo.threshold_um)
        rotation = max(0.0, self._needed_rad(world.polar_angle_rad, side) - _TOL_RAD)
        reach = max(1.0, geo.x_cover_max - geo.x_min)
        if entry_rad >= math.pi / 2 - 1e-9:
            travel = abs(geo.depth_um - target) + max(0.0, tip_x - geo.x_cover_max)
            travel -= min(ROTATION_ONSET_UM, max(0.0, tip_x - geo.x_cover_max))
            reach += ROTATION_ONSET_UM
        else:
            theta = world.major_axis_angle_rad
            psi = side * entry_rad
            d = self._target_depth(ep.threshold_um(psi)) + CORNER_MARGIN_UM
            rho = ep.edge_radius(psi - theta) - d
            cx, cy = self._corner(tip_x, tip_y, side)
            ex, ey = rho * math.cos(psi), rho * math.sin(psi)
            arc_turn = math.pi / 2 - entry_rad
            arc_steps = rho * (math.cos(entry_rad) + 1.0 - math.sin(entry_rad))
            if rotation < arc_turn:  # the arc alone finishes the job
                arc_steps *= rotation / arc_turn
                arc_turn = rotation
            travel = abs(cy - ey) + max(0.0, cx - ex) + arc_steps
            rotation -= arc_turn
        slide = geo.radius_um * rotation
        cost = travel + slide
        if slide > reach:  # lift, move back right, press and slide again
            extra = slide - reach
            strokes = math.ceil(extra / reach)
            cost += extra + strokes * 2.0 * (target + CLEARANCE_UM + 1.0)
        return _Plan(side, LEFT, entry_rad, cost)

    # ------------------------------------------------------------------ acting
    def action(self, world: World, budget_steps: int = MAX_EPISODE_STEPS) -> int:
        """The next action (one of the five) for the current world.

        Parameters
        ----------
        world : World
            The live world; a new world object starts a new plan.
        budget_steps : int
            Steps the episode may still take (used when planning).
        """
        if world is not self._world or self.plan is None:
            self._plan(world, budget_steps)
            self.probe_depth_um = 0.0
            self._slide_from_rad = None
        self._update_probe(world)
        plan = self.plan
        side = plan.side
        toward, away = (DOWN, UP) if side == TOP else (UP, DOWN)
        geo, tip_x, _ = self._geometry(world, side)
        target = self._target_depth(geo.threshold_um)
        start, at_end, in_place = self._stroke_window(world, plan, geo, tip_x)
        ready = in_place and not at_end and (geo.covered or tip_x >= geo.x_clear)
        if self.mode == "place" and ready:
            self.mode = "stroke"
        if self.mode == "stroke":
            if not at_end:
                return self._stroke_action(world, plan, geo, tip_x, target, (toward, away))
            self.mode = "place"
        # "place": lift clear of the cell, move to the next stroke's start, then press (stroke).
        if geo.depth_um > -CLEARANCE_UM:
            if tip_x >= geo.x_clear or geo.depth_um < target + 3.0:
                return away
            return RIGHT  # inside the cell's height range beside it: get out sideways first
        return RIGHT if tip_x < start else LEFT

    def _update_probe(self, world: World) -> None:
        """Probing: after a flat slide that did not turn the cell, press deeper from now on."""
        if self._slide_from_rad is None:
            return
        # the indentation was below this cell's threshold: press deeper for the rest of the
        # episode
        turned = abs(mechanics.wrap_angle(world.polar_angle_rad - self._slide_from_rad))
        if turned < PROBE_TURN_RAD and self.probe_depth_um < PROBE_MAX_UM:
            self.probe_depth_um += self.probe_step_um
        self._slide_from_rad = None

    def _stroke_window(
        self, world: World, plan: _Plan, geo: Any, tip_x: float
    ) -> tuple[float, bool, bool]:
        """Where the next stroke starts, whether the tip is past its end, whether it is in place."""
        side = plan.side
        needed = self._needed_rad(world.polar_angle_rad, side if plan.slide == LEFT else -side)
        slide_um = geo.radius_um * max(0.0, needed - _TOL_RAD) + 1.0
        if plan.slide == LEFT:
            at_end = tip_x - 1.0 < geo.x_min
            start = min(geo.x_cover_max, geo.x_min + max(slide_um, 2.0))
            return start, at_end, tip_x >= start - 0.5
        at_end = tip_x + 1.0 > geo.x_cover_max
        start = max(geo.x_min, geo.x_cover_max - max(slide_um, 2.0))
        return start, at_end, tip_x <= start + 0.5

    def _stroke_action(
        self,
        world: World,
        plan: _Plan,
        geo: Any,
        tip_x: float,
        target: float,
        moves: tuple[int, int],
    ) -> int:
        """During a stroke: reach the corner, hold the target depth, and slide."""
        toward, away = moves
        if plan.slide == LEFT and not geo.covered:
            if tip_x >= geo.x_clear and plan.entry_rad < math.pi / 2 - 1e-9:
                return self._approach_corner(world, plan, toward, away)
            if tip_x < geo.x_clear:
                return self._corner_slide(world, plan.side, away, target, geo)
        if geo.depth_um < target:
            return toward
        if geo.depth_um >= target + 1.0:
            return away
        if geo.covered:
            self._expect_turn(world)
        return plan.slide

    def _approach_corner(self, world: World, plan: _Plan, toward: int, away: int) -> int:
        """Beside the cell: move to the height where the corner will enter at the entry angle."""
        ep, side = self._ep, plan.side
        psi = side * plan.entry_rad
        d = self._target_depth(ep.threshold_um(psi)) + CORNER_MARGIN_UM
        height = (ep.edge_radius(psi - world.major_axis_angle_rad) - d) * math.sin(psi)
        _, cy = self._corner(*world.tip_um, side)
        if cy - height > 0.5:
            return DOWN
        if height - cy > 0.5:
            return UP
        return LEFT

    def _corner_slide(
        self, world: World, side: int, away: int, target: float, geo: _Geometry
    ) -> int:
        """Near the cell, before the flat edge covers its extreme point: the corner indents it.

        Moving left or away from the cell both turn it the planned way here; choose the move
        that keeps the corner's indentation just past its threshold (the corner then follows an
        arc around the cell), or move left to reach the cell.
        """
        ep = self._ep
        theta = world.major_axis_angle_rad
        cx, cy = self._corner(*world.tip_um, side)
        d_left, a_left = ep.point_depth(cx - 1.0, cy, theta)
        d_away, a_away = ep.point_depth(cx, cy + side, theta)
        need_left = self._target_depth(ep.threshold_um(a_left)) + CORNER_MARGIN_UM
        need_away = self._target_depth(ep.threshold_um(a_away)) + CORNER_MARGIN_UM
        if need_left <= d_left < need_left + 1.0:
            self._expect_turn(world)
            return LEFT
        if d_away >= need_away and d_away > 0.0:
            self._expect_turn(world)
            return away
        return LEFT


class ExpertPolicy:
    """The mechanics-aware scripted expert (reads the true state; see the module docstring).

    Parameters
    ----------
    depth_margin_um : float, default 0.05
        How far past the rotation threshold depth of Eq. 1-3 it indents [µm].

    Examples
    --------
    >>> import cellsim
    >>> env = cellsim.make_env(stack=1, obs_mode="state")
    >>> policy = ExpertPolicy()
    >>> obs, info = env.reset(seed=3)
    >>> policy.reset(np.random.default_rng(3))
    >>> done = False
    >>> while not done:
    ...     obs, r, term, trunc, info = env.step(policy.act(obs, env.unwrapped))
    ...     done = term or trunc
    >>> info["is_success"]
    True
    """

    name = "expert"
    obs_mode = "state"
    stack = 1

    def __init__(self, depth_margin_um: float = DEFAULT_DEPTH_MARGIN_UM) -> None:
        self._ctl = StrokeController(depth_margin_um=depth_margin_um, choose_side=True)

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode (the plan is made on the first :meth:`act` of the new world)."""
        self._ctl.reset()

    def act(self, obs: np.ndarray, env: Any) -> int:
        """The next action; ``obs`` is ignored, the state is read from ``env.unwrapped.world``."""
        return self._ctl.action(*_world_and_budget(env))


class ProbingExpertPolicy:
    """The expert without the hidden mechanics: it finds each cell's threshold by feel.

    It sees what the microscope shows (the cell's outline and orientation, the pipettes, the
    polar body) but not E, μ_H, μ_I or P_H. It plans and indents as the expert would for the
    cell of the paper's ranges with the smallest rotation threshold (:data:`PROBE_BELIEF`), and
    whenever a slide with the pipette's flat edge on the cell leaves the polar body where it
    was, it indents :data:`PROBE_STEP_UM` deeper for the rest of the episode. Its decisions
    depend only on what a stack of observations shows, so unlike the expert's they can be
    imitated by an agent that does not see the mechanics either.

    Parameters
    ----------
    probe_step_um : float, default 1.0
        Extra indentation after a slide that did not turn the cell [µm], in (0, 5].
    """

    name = "probing-expert"
    obs_mode = "state"
    stack = 1

    def __init__(self, probe_step_um: float = PROBE_STEP_UM) -> None:
        self._ctl = StrokeController(choose_side=True, probe_step_um=float(probe_step_um))

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode (the belief about the mechanics starts afresh)."""
        self._ctl.reset()

    def act(self, obs: np.ndarray, env: Any) -> int:
        """The next action; ``obs`` is ignored, the geometry is read from the world."""
        return self._ctl.action(*_world_and_budget(env))


class NoisyExpertPolicy:
    """An expert with a human operator's imperfections, a stand-in for human demonstrations.

    At every step, with probability ``hesitation`` the operator waits (action 0, stay); otherwise
    with probability ``action_noise`` presses a random one of the five keys; otherwise does what
    the underlying expert would. The operator indents ``over_indent_um`` deeper than that expert
    on average: the extra depth of each episode is drawn uniformly from [0, 2·over_indent_um].
    Like a person at the microscope, by default it does not know the cell's mechanics and finds
    the threshold by feel (:class:`ProbingExpertPolicy`); ``probing=False`` gives it the
    all-knowing :class:`ExpertPolicy`'s knowledge instead.

    Parameters
    ----------
    action_noise : float, default 0.05
        Probability of a uniformly random action, in [0, 1].
    over_indent_um : float, default 1.0
        Mean extra indentation past the expert's [µm], ≥ 0.
    hesitation : float, default 0.05
        Probability of staying still, in [0, 1].
    probing : bool, default True
        Build on the probing expert (mechanics unknown) rather than the expert.
    """

    name = "noisy-expert"
    obs_mode = "state"
    stack = 1

    def __init__(
        self,
        action_noise: float = 0.05,
        over_indent_um: float = 1.0,
        hesitation: float = 0.05,
        probing: bool = True,
    ) -> None:
        for label, value in (("action_noise", action_noise), ("hesitation", hesitation)):
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"{label} = {value!r} must be in [0, 1]")
        if not 0.0 <= float(over_indent_um) < 20.0:
            raise ValueError(f"over_indent_um = {over_indent_um!r} must be in [0, 20) µm")
        self.action_noise = float(action_noise)
        self.over_indent_um = float(over_indent_um)
        self.hesitation = float(hesitation)
        self.probing = bool(probing)
        probe = PROBE_STEP_UM if self.probing else None
        self._ctl = StrokeController(choose_side=True, probe_step_um=probe)
        self._rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode; ``rng`` drives the imperfections."""
        self._rng = rng
        self._ctl.reset()
        self._ctl.extra_depth_um = float(rng.uniform(0.0, 2.0 * self.over_indent_um))

    def act(self, obs: np.ndarray, env: Any) -> int:
        """The expert's action, perturbed; ``obs`` is ignored."""
        action = self._ctl.action(*_world_and_budget(env))
        u = self._rng.random()
        if u < self.hesitation:
            taken = STAY
        elif u < self.hesitation + self.action_noise:
            taken = int(self._rng.integers(5))
        else:
            return action
        if taken != action:
            self._ctl.skip_probe()  # the slide it would judge the cell by did not happen
        return taken


class NaivePolicy:
    """The naive "push hard and slide" baseline.

    Works on the top of the cell only, indents a fixed :data:`NAIVE_DEPTH_UM` (8 µm) regardless
    of the cell's mechanics, slides left when the polar body is below three o'clock and right
    when it is above, and lifts and re-places the pipette when a stroke runs out. It reads the
    true geometry like the expert, but uses neither Eq. 1-3 nor a choice of side.

    Parameters
    ----------
    depth_um : float, default 8.0
        Fixed indentation [µm].
    """

    name = "naive"
    obs_mode = "state"
    stack = 1

    def __init__(self, depth_um: float = NAIVE_DEPTH_UM) -> None:
        self._ctl = StrokeController(fixed_depth_um=float(depth_um), choose_side=False)

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode."""
        self._ctl.reset()

    def act(self, obs: np.ndarray, env: Any) -> int:
        """The next action; ``obs`` is ignored."""
        return self._ctl.action(*_world_and_budget(env))
