"""Identification of the mechanical parameters from a manipulation log.

A manipulation log records, per step, the injection-pipette tip position and the observed cell
(polar-body) angle, from the simulator or from a tracked video (``cellsim calibrate detect`` on a
video gives the per-frame CSV). Each step in contact is a *rotate* or *no-rotate* event of Eq. 4.

**What the data identify.** With K = (2/π)·tan λ·E/(1 − ν²) the Hertz stiffness of Eq. 1 and
L = arctan μ_I + arctan μ_H the self-locking half angle, Eq. 1-4 say the cell turns exactly when

    K·d²·sqrt(1 + μ_I²) ≥ μ_H·F_H / ( sqrt(1 + μ_H²) · sin(|α| − L) ),

i.e. when the *event coordinate* x = d²·sin(|α| − L) reaches the threshold

    C = μ_H·F_H / ( K · sqrt(1 + μ_I²) · sqrt(1 + μ_H²) )   [m², reported as µm²].

Rotate/no-rotate events therefore determine only C, the ratio of the holding friction μ_H·F_H to
the stiffness E·tan λ/(1 − ν²) (up to the factors sqrt(1 + μ²) ≈ 1.01): not E, λ, μ_H or P_H
alone. Doubling E and doubling μ_H·F_H gives the same events. The friction coefficients enter a
second time, through L, but only weakly (they shift the contact angles at which the threshold is
reached); they are fixed from priors. This module fits C, reported as

* ``threshold_depth_um`` = sqrt(C): the indentation that starts a rotation at the best contact
  angle (|α| = 90° + L);
* ``stiffness_over_holding_per_um2`` = K / (μ_H·F_H) = 1 / (C·sqrt(1 + μ_I²)·sqrt(1 + μ_H²));

with a 95% interval, and then converts it to the one parameter the user leaves free (by default
``youngs_modulus_pa``), every other parameter fixed from the priors (the porcine preset) or from the
values the user gives.

**Estimator.** Without noise the events are separable: C lies between the largest x of a
no-rotate event and the smallest x of a rotate event, and the estimate is the geometric middle of
that bracket. With noise (tracked video) the bracket may be inverted; then C is the maximum-
likelihood threshold of a logistic model in log x. The 95% interval comes from a bootstrap over
events (and contains the bracket).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellsim import mechanics
from cellsim.errors import CellsimError
from cellsim.params import SimParams
from cellsim.scene import Scene

__all__ = [
    "LOG_FORMAT",
    "Event",
    "FitResult",
    "ManipulationLog",
    "contact_geometry",
    "events_from_log",
    "fit_log",
    "fit_threshold",
    "identifiable_combination",
    "load_log",
    "save_log",
    "simulate_log",
]

LOG_FORMAT = "cellsim-manipulation-log/1"
"""Format tag of a JSON manipulation log."""

FREE_PARAMETERS = (
    "youngs_modulus_pa",
    "holding_pressure_pa",
    "mu_holding",
    "half_apex_deg",
    "holding_inner_radius_um",
)
"""Parameters that the fitted combination can be converted to (one at a time)."""


@dataclass(frozen=True)
class ManipulationLog:
    """A manipulation: the starting scene and the per-step observations.

    Attributes
    ----------
    scene : Scene
        Geometry at step 0 (cell shape, major-axis and polar-body angles, tip position).
    tip_um : ndarray, shape (N, 2)
        Tip position after each step (x, y) [µm], world frame.
    polar_angle_deg : ndarray, shape (N,)
        Observed polar-body angle after each step [deg].
    indentation_um : ndarray, shape (N,), optional
        Indentation at each step, when the source knows it (the simulator) [µm].
    contact_angle_deg : ndarray, shape (N,), optional
        Contact normal direction α at each step, when known [deg].
    truth : Mapping[str, float]
        Parameters the log was generated with (simulated logs), for checking.
    """

    scene: Scene
    tip_um: NDArray[np.float64]
    polar_angle_deg: NDArray[np.float64]
    indentation_um: NDArray[np.float64] | None = None
    contact_angle_deg: NDArray[np.float64] | None = None
    truth: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Event:
    """One informative step: the pipette slid along the cell in contact.

    Attributes
    ----------
    x_um2 : float
        Event coordinate d²·sin(|α| − L) [µm²].
    rotated : bool
        The cell turned at this step.
    depth_um : float
        Indentation d [µm].
    alpha_deg : float
        Contact normal direction α [deg].
    """

    x_um2: float
    rotated: bool
    depth_um: float
    alpha_deg: float


@dataclass(frozen=True)
class FitResult:
    """The identified threshold and the parameter derived from it.

    Attributes
    ----------
    threshold_um2 : float
        C = μ_H F_H / (K sqrt(1+μ_I²) sqrt(1+μ_H²)) [µm²].
    threshold_ci95_um2 : tuple of float
        95% interval of C [µm²].
    bracket_um2 : tuple of float
        Largest no-rotate and smallest rotate event coordinate [µm²].
    n_events, n_rotate : int
        Informative events and how many of them rotated.
    separable : bool
        Whether every no-rotate event lies below every rotate event.
    free_parameter : str
        The parameter solved for.
    value : float
        Its estimate (its unit is in its name).
    ci95 : tuple of float
        Its 95% interval.
    fixed : Mapping[str, float]
        The values used for every other parameter.
    """

    threshold_um2: float
    threshold_ci95_um2: tuple[float, float]
    bracket_um2: tuple[float, float]
    n_events: int
    n_rotate: int
    separable: bool
    free_parameter: str
    value: float
    ci95: tuple[float, float]
    fixed: Mapping[str, float]

    @property
    def threshold_depth_um(self) -> float:
        """sqrt(C): indentation that starts a rotation at the best contact angle [µm]."""
        return math.sqrt(self.threshold_um2)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping."""
        mu_h, mu_i = self.fixed.get("mu_holding", 0.0), self.fixed.get("mu_injection", 0.0)
        fac = math.sqrt(1 + mu_i**2) * math.sqrt(1 + mu_h**2)
        lo, hi = self.threshold_ci95_um2
        return {
            "identifiable": "C = mu_H*F_H / (K*sqrt(1+mu_I^2)*sqrt(1+mu_H^2)),"
            " K = (2/pi)*tan(lambda)*E/(1-nu^2)",
            "threshold_um2": self.threshold_um2,
            "threshold_ci95_um2": list(self.threshold_ci95_um2),
            "threshold_depth_um": self.threshold_depth_um,
            "threshold_depth_ci95_um": [math.sqrt(lo), math.sqrt(hi)],
            "stiffness_over_holding_per_um2": 1.0 / (self.threshold_um2 * fac),
            "bracket_um2": list(self.bracket_um2),
            "n_events": self.n_events,
            "n_rotate": self.n_rotate,
            "separable": self.separable,
            "free_parameter": self.free_parameter,
            self.free_parameter: self.value,
            f"{self.free_parameter}_ci95": list(self.ci95),
            "fixed": dict(self.fixed),
        }


def identifiable_combination(params: SimParams) -> float:
    """The threshold C that rotate/no-rotate events determine, for given parameters [µm²].

    Parameters
    ----------
    params : SimParams
        Mechanical parameters.

    Returns
    -------
    float
        C = μ_H F_H / (K sqrt(1+μ_I²) sqrt(1+μ_H²)) in µm², K the Hertz stiffness of Eq. 1.
    """
    k = float(
        mechanics.indentation_force(
            1.0,
            params.cell.youngs_modulus_pa,
            params.pipettes.half_apex_rad,
            params.cell.poisson_ratio,
        )
    )
    mu_h, mu_i = params.contact.mu_holding, params.contact.mu_injection
    c_m2 = mu_h * params.holding_force_n / (k * math.sqrt(1 + mu_i**2) * math.sqrt(1 + mu_h**2))
    return c_m2 * 1e12


# --------------------------------------------------------------------------------------------
# geometry of a contact (for logs without indentation, e.g. tracked videos)


def contact_geometry(
    tip_um: tuple[float, float],
    params: SimParams,
    major_axis_angle_rad: float,
    n_samples: int = 720,
) -> tuple[float, float, tuple[float, float] | None]:
    """Indentation and contact-normal direction of the injection pipette on the cell.

    The pipette is the simulator's trapezoid (tip at the lower-left vertex, horizontal lower
    edge, bevel at the apex angle 2λ); the cell is the ellipse of ``params`` centred at the origin.
    The indentation is the larger of the depth of a pipette vertex inside the ellipse and the
    depth of the ellipse inside the pipette.

    Parameters
    ----------
    tip_um : tuple of float
        Tip position (x, y) [µm].
    params : SimParams
        Cell and pipette geometry.
    major_axis_angle_rad : float
        Current direction of the cell's major axis [rad].
    n_samples : int, default 720
        Points on the ellipse.

    Returns
    -------
    depth_um : float
        Indentation [µm] (0 without contact).
    alpha_rad : float
        Outward normal direction at the contact [rad] (NaN without contact).
    contact_um : tuple of float or None
        Contact point on the pipette side [µm].
    """
    a, b = params.cell.semi_major_um, params.cell.semi_minor_um
    th = major_axis_angle_rad
    d = params.pipettes.injection_outer_diameter_um
    tx, ty = tip_um
    if tx > a or ty > a or ty + d < -a or tx + 1000.0 < -a:  # bounding boxes apart
        return 0.0, math.nan, None
    poly = _pipette_polygon(tip_um, params)
    t = np.linspace(0.0, 2 * math.pi, n_samples, endpoint=False)
    c, s = math.cos(th), math.sin(th)
    ex = a * np.cos(t) * c - b * np.sin(t) * s
    ey = a * np.cos(t) * s + b * np.sin(t) * c
    best_depth, best_pt, best_cell = _ellipse_inside_pipette(poly, ex, ey)
    for vx, vy in (poly[0], poly[3]):
        xr = vx * c + vy * s
        yr = -vx * s + vy * c
        rho = math.hypot(xr / a, yr / b)
        if rho < 1.0:
            k = int(np.argmin(np.hypot(ex - vx, ey - vy)))
            dep = float(math.hypot(ex[k] - vx, ey[k] - vy))
            if dep > best_depth:
                best_depth, best_pt, best_cell = dep, (float(vx), float(vy)), (ex[k], ey[k])
    if best_cell is None or best_depth <= 0.0:
        return 0.0, math.nan, None
    gamma = math.atan2(best_cell[1], best_cell[0]) - th
    alpha = float(mechanics.contact_normal_angle(gamma, a, b, th))
    return best_depth, alpha, best_pt


def _pipette_polygon(tip_um: tuple[float, float], params: SimParams) -> NDArray[np.float64]:
    """The simulator's pipette trapezoid at ``tip_um``, counter-clockwise, tip first [µm]."""
    d = params.pipettes.injection_outer_diameter_um
    bevel = d / math.tan(2.0 * params.pipettes.half_apex_rad)
    tx, ty = tip_um
    far = 1000.0
    return np.array([[tx, ty], [tx + far, ty], [tx + far, ty + d], [tx + bevel, ty + d]])


def _ellipse_inside_pipette(
    poly: NDArray[np.float64], ex: NDArray[np.float64], ey: NDArray[np.float64]
) -> tuple[float, tuple[float, float] | None, tuple[float, float] | None]:
    """The ellipse point deepest inside the pipette polygon.

    Returns
    -------
    depth_um : float
        Its distance to the nearest polygon edge [µm] (0 when no point is inside).
    pipette_point_um, cell_point_um : tuple of float or None
        Its projection on that edge and the point itself (None when no point is inside).
    """
    # signed distances to the polygon's edges (counter-clockwise: inside is left of each edge)
    p0 = poly
    p1 = np.roll(poly, -1, axis=0)
    ed = p1 - p0
    nrm = np.column_stack([ed[:, 1], -ed[:, 0]]) / np.hypot(ed[:, 0], ed[:, 1])[:, None]
    dist = (ex[:, None] - p0[None, :, 0]) * nrm[None, :, 0] + (ey[:, None] - p0[None, :, 1]) * nrm[
        None, :, 1
    ]
    inside = (dist < 0).all(axis=1)
    if not inside.any():
        return 0.0, None, None
    depth = -dist.max(axis=1)  # distance to the nearest edge
    depth = np.where(inside, depth, 0.0)
    i = int(np.argmax(depth))
    j = int(np.argmax(dist[i]))
    best_pt = (
        float(ex[i] - dist[i, j] * nrm[j, 0]),
        float(ey[i] - dist[i, j] * nrm[j, 1]),
    )
    return float(depth[i]), best_pt, (float(ex[i]), float(ey[i]))


# --------------------------------------------------------------------------------------------
# events and fit


def events_from_log(
    log: ManipulationLog,
    params: SimParams,
    *,
    angle_tol_deg: float = 0.05,
    min_slide_deg: float = 0.05,
) -> list[Event]:
    """Turn a log into rotate/no-rotate events.

    A step is an event when the pipette is in contact at a contact angle outside the locking zone
    and its contact point moves around the cell centre by at least ``min_slide_deg`` (otherwise
    the cell could not be seen to turn even if Eq. 4 allowed it). It rotated when the observed
    polar angle changed by more than ``angle_tol_deg``.

    Parameters
    ----------
    log : ManipulationLog
        The log.
    params : SimParams
        Geometry (from the log's scene) and the friction priors that set L.
    angle_tol_deg : float, default 0.05
        Smallest observed turn counted as a rotation [deg] (raise it for tracked video).
    min_slide_deg : float, default 0.05
        Smallest Δφ_in of an informative step [deg].

    Returns
    -------
    list of Event
    """
    lock = _lock_half_angle(params)
    events: list[Event] = []
    for depth, alpha, turned in _sliding_contacts(log, params, min_slide_deg):
        sine = math.sin(abs(float(mechanics.wrap_angle(alpha))) - lock)
        if sine > 0:
            events.append(
                Event(
                    x_um2=depth**2 * sine,
                    rotated=bool(turned > angle_tol_deg),
                    depth_um=depth,
                    alpha_deg=math.degrees(alpha),
                )
            )
    return events


def _lock_half_angle(params: SimParams) -> float:
    """L = arctan μ_I + arctan μ_H [rad]: contacts with |α| ≤ L never turn the cell."""
    return float(mechanics.lock_half_angle(params.contact.mu_holding, params.contact.mu_injection))


def _sliding_contacts(
    log: ManipulationLog, params: SimParams, min_slide_deg: float
) -> list[tuple[float, float, float]]:
    """The log's steps in contact whose contact point slid by at least ``min_slide_deg``.

    Returns
    -------
    list of tuple
        (indentation d [µm], contact normal α [rad], observed turn [deg]) per such step.
    """
    polar = np.asarray(log.polar_angle_deg, dtype=np.float64)
    tips = np.asarray(log.tip_um, dtype=np.float64)
    theta0 = math.radians(log.scene.major_axis_angle_deg)
    p0 = math.radians(log.scene.polar_angle_deg)
    prev_tip = np.asarray(
        log.scene.pipette_tip_um if log.scene.pipette_tip_um is not None else tips[0]
    )
    prev_polar = log.scene.polar_angle_deg
    out: list[tuple[float, float, float]] = []
    for i in range(len(tips)):
        tip = tips[i]
        move = tip - prev_tip
        theta = theta0 + math.radians(prev_polar) - p0  # cell orientation before this step
        if log.indentation_um is not None and log.contact_angle_deg is not None:
            depth = float(log.indentation_um[i])
            alpha = math.radians(float(log.contact_angle_deg[i]))
            cpt = (float(tip[0]), float(tip[1]))
        else:
            depth, alpha, cpt = contact_geometry((float(tip[0]), float(tip[1])), params, theta)
        turned = abs((polar[i] - prev_polar + 180.0) % 360.0 - 180.0)
        if depth > 0 and math.isfinite(alpha) and cpt is not None and np.any(move):
            before = math.atan2(cpt[1] - move[1], cpt[0] - move[0])
            dphi = math.degrees(float(mechanics.wrap_angle(math.atan2(cpt[1], cpt[0]) - before)))
            if abs(dphi) >= min_slide_deg:
                out.append((depth, alpha, float(turned)))
        prev_tip, prev_polar = tip, float(polar[i])
    return out


def _check_events(events: Sequence[Event], log: ManipulationLog, params: SimParams) -> None:
    """Raise a :class:`CellsimError` that says why the events cannot identify the threshold."""
    n_rotate = sum(e.rotated for e in events)
    if events and 0 < n_rotate < len(events):
        return
    slides = _sliding_contacts(log, params, 0.05)
    why = "cannot identify the rotation threshold"
    if not slides:
        raise CellsimError(
            f"{why}: none of the log's {len(log.tip_um)} steps slides the pipette along the cell"
            " in contact (poke deeper and shallower while sliding along the cell)"
        )
    if not events:
        c = params.contact
        lock = math.degrees(_lock_half_angle(params))
        raise CellsimError(
            f"{why}: all {len(slides)} sliding contacts of the log are inside the self-locking"
            f" zone |alpha| <= {lock:.1f} deg that mu_holding = {c.mu_holding:g} and"
            f" mu_injection = {c.mu_injection:g} give, where no force turns the cell"
            " (check the friction values)"
        )
    kind = "no-rotate" if n_rotate else "rotate"
    raise CellsimError(
        f"{why}: the log has {len(events)} contact events and no {kind} event (poke deeper and"
        " shallower while sliding along the cell)"
    )


def _threshold_point(
    x: NDArray[np.float64], y: NDArray[np.bool_], n_grid: int = 120
) -> tuple[float, bool]:
    """Threshold estimate from events: bracket middle if separable, else logistic ML."""
    lx = np.log(x)
    no, yes = lx[~y], lx[y]
    if len(yes) == 0:
        return float(np.exp(no.max()) * 1.5), False
    if len(no) == 0:
        return float(np.exp(yes.min()) / 1.5), False
    if no.max() < yes.min():
        return float(np.exp(0.5 * (no.max() + yes.min()))), True
    # logistic in log x, maximum likelihood on a grid of thresholds and widths
    grid_c = np.linspace(float(np.percentile(lx, 2)), float(np.percentile(lx, 98)), n_grid)
    widths = np.array([0.02, 0.05, 0.1, 0.2, 0.4])
    z = (lx[None, None, :] - grid_c[None, :, None]) / widths[:, None, None]
    ll = np.where(y, -np.logaddexp(0, -z), -np.logaddexp(0, z)).sum(axis=2)
    best = float(grid_c[np.unravel_index(int(np.argmax(ll)), ll.shape)[1]])
    return float(np.exp(best)), False


def fit_threshold(
    events: Sequence[Event], *, n_boot: int = 200, seed: int = 0
) -> tuple[float, tuple[float, float], tuple[float, float], bool]:
    """Fit the rotation threshold C to events.

    Parameters
    ----------
    events : sequence of Event
        At least one rotate and one no-rotate event.
    n_boot : int, default 200
        Bootstrap resamples for the interval.
    seed : int, default 0
        Bootstrap seed.

    Returns
    -------
    threshold_um2 : float
        C [µm²].
    ci95_um2 : tuple of float
        95% interval [µm²].
    bracket_um2 : tuple of float
        (largest no-rotate x, smallest rotate x) [µm²].
    separable : bool

    Raises
    ------
    CellsimError
        Without both kinds of events.
    """
    x = np.array([e.x_um2 for e in events], dtype=np.float64)
    y = np.array([e.rotated for e in events], dtype=bool)
    if y.all() or (~y).all() or len(x) < 2:
        kind = "no-rotate" if y.all() else "rotate"
        raise CellsimError(
            f"cannot identify the rotation threshold: the log has {len(x)} contact events and"
            f" no {kind} event (poke deeper and shallower while sliding along the cell)"
        )
    c, sep = _threshold_point(x, y)
    bracket = (float(x[~y].max()), float(x[y].min()))
    rng = np.random.default_rng(seed)
    boots = []
    for _ in range(n_boot):
        idx = rng.integers(0, len(x), len(x))
        if y[idx].all() or (~y[idx]).all():
            continue
        boots.append(_threshold_point(x[idx], y[idx], n_grid=50)[0])
    if boots:
        lo, hi = (float(v) for v in np.percentile(boots, [2.5, 97.5]))
    else:
        lo, hi = c, c
    if sep:  # the true threshold is somewhere in the bracket
        lo, hi = min(lo, bracket[0]), max(hi, bracket[1])
    return c, (min(lo, c), max(hi, c)), bracket, sep


def _solve_free(c_um2: float, base: SimParams, free: str) -> float:
    """Value of the free parameter that gives the threshold C, the others from ``base``."""
    if free not in FREE_PARAMETERS:
        raise ValueError(
            f"free parameter: expected one of {', '.join(FREE_PARAMETERS)}, got {free!r}"
        )
    c0 = identifiable_combination(base)
    ratio = c_um2 / c0  # C scales as μ_H·F_H / (E·tan λ)
    p = base.to_dict()
    if free == "youngs_modulus_pa":
        return p[free] / ratio
    if free == "holding_pressure_pa":
        return p[free] * ratio
    if free == "holding_inner_radius_um":
        return p[free] * math.sqrt(ratio)
    if free == "half_apex_deg":
        t = math.tan(math.radians(p[free])) / ratio
        return math.degrees(math.atan(t))
    # mu_holding: C ∝ μ_H / sqrt(1+μ_H²) (L held at its prior); solve by bisection
    target = c_um2
    lo, hi = 1e-6, 10.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if identifiable_combination(base.replace(mu_holding=mid)) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def fit_log(
    log: ManipulationLog,
    *,
    base: SimParams | None = None,
    fixed: Mapping[str, float] | None = None,
    free: str = "youngs_modulus_pa",
    angle_tol_deg: float = 0.05,
    n_boot: int = 200,
    seed: int = 0,
) -> FitResult:
    """Identify the rotation threshold from a log and solve it for one free parameter.

    Parameters
    ----------
    log : ManipulationLog
        The manipulation.
    base : SimParams, optional
        Priors for every parameter (default: the porcine preset's nominal values).
    fixed : Mapping[str, float], optional
        Measured values that override the priors (flat field names). It cannot hold ``free``.
    free : str, default "youngs_modulus_pa"
        Parameter solved for, one of :data:`FREE_PARAMETERS`.
    angle_tol_deg : float, default 0.05
        Smallest observed turn that counts as a rotation [deg].
    n_boot : int, default 200
        Bootstrap resamples.
    seed : int, default 0
        Bootstrap seed.

    Returns
    -------
    FitResult

    Raises
    ------
    ValueError
        If ``free`` is unknown or also fixed, or a fixed value is invalid.
    CellsimError
        If the log's events cannot identify the threshold (the message says why).
    """
    fixed = dict(fixed or {})
    if free not in FREE_PARAMETERS:
        raise ValueError(
            f"free parameter: expected one of {', '.join(FREE_PARAMETERS)}, got {free!r}"
        )
    if free in fixed:
        raise ValueError(
            f"{free} is both fixed (= {fixed[free]:g}) and the free parameter the fit solves"
            " for: fix it and solve for another one, or leave it free"
        )
    if base is None:
        from cellsim.params import load_preset

        base = load_preset("porcine").params
    params = log.scene.sim_params(base).replace(**fixed)
    events = events_from_log(log, params, angle_tol_deg=angle_tol_deg)
    _check_events(events, log, params)
    c, ci, bracket, sep = fit_threshold(events, n_boot=n_boot, seed=seed)
    value = _solve_free(c, params, free)
    # the free parameter is monotone in C: map the interval's ends
    ends = sorted(_solve_free(v, params, free) for v in ci)
    fixed_out = {k: v for k, v in params.to_dict().items() if k != free}
    return FitResult(
        threshold_um2=c,
        threshold_ci95_um2=ci,
        bracket_um2=bracket,
        n_events=len(events),
        n_rotate=int(sum(e.rotated for e in events)),
        separable=sep,
        free_parameter=free,
        value=float(value),
        ci95=(float(ends[0]), float(ends[1])),
        fixed=fixed_out,
    )


# --------------------------------------------------------------------------------------------
# simulated logs and file format


def simulate_log(
    params: SimParams,
    rng: np.random.Generator,
    *,
    n_pokes: int = 6,
    depth_step_um: float = 0.4,
    max_depth_um: float = 14.0,
    angle_noise_deg: float = 0.0,
    polar_angle_deg: float | None = None,
) -> ManipulationLog:
    """Generate a manipulation log with the simulator (a scripted approach/poke/slide sequence).

    Each poke approaches the cell from the upper right at a random height, then alternates a
    push of ``depth_step_um`` toward the cell centre and a 1 µm slide up and back, until the cell
    has turned on three slides or the indentation exceeds ``max_depth_um``; then it retracts.
    The slides at increasing indentation give no-rotate events below the threshold and rotate
    events above it.

    Parameters
    ----------
    params : SimParams
        The true parameters.
    rng : numpy.random.Generator
        Source of randomness (poke heights, polar angle, noise).
    n_pokes : int, default 6
        Number of pokes.
    depth_step_um : float, default 0.4
        Push per cycle [µm].
    max_depth_um : float, default 14
        Give up a poke beyond this indentation [µm].
    angle_noise_deg : float, default 0
        Standard deviation of noise added to the recorded polar angle [deg] (tracked video).
    polar_angle_deg : float, optional
        Initial polar-body angle (default: random).

    Returns
    -------
    ManipulationLog
        With the simulator's indentation and contact angle per step and the true parameters in
        ``truth``.
    """
    from cellsim.world import World

    pol0 = float(rng.uniform(-180, 180)) if polar_angle_deg is None else float(polar_angle_deg)
    a = params.cell.semi_major_um
    start = (a + 30.0, 20.0)
    script = _PokeScript(World(params, math.radians(pol0), start, 0.0), rng, angle_noise_deg)
    for _ in range(n_pokes):
        script.poke(depth_step_um, max_depth_um)
    scene = Scene(
        params=params.to_dict(),
        major_axis_angle_deg=0.0,
        polar_angle_deg=pol0,
        pipette_tip_um=start,
        source={"generator": "calibration.fit.simulate_log"},
    )
    return ManipulationLog(
        scene=scene,
        tip_um=np.asarray(script.tips, dtype=np.float64),
        polar_angle_deg=np.asarray(script.polar, dtype=np.float64),
        indentation_um=np.asarray(script.depths, dtype=np.float64),
        contact_angle_deg=np.asarray(script.alphas, dtype=np.float64),
        truth=params.to_dict(),
    )


class _PokeScript:
    """The scripted manipulation of :func:`simulate_log`: moves a world and records each step."""

    def __init__(self, world: Any, rng: np.random.Generator, angle_noise_deg: float) -> None:
        self.world = world
        self.rng = rng
        self.angle_noise_deg = angle_noise_deg
        self.tips: list[tuple[float, float]] = []
        self.polar: list[float] = []
        self.depths: list[float] = []
        self.alphas: list[float] = []

    def move(self, dx_um: float, dy_um: float) -> Any:
        """Move the pipette and record the step (the polar angle with its noise)."""
        r = self.world.move(dx_um, dy_um)
        self.tips.append(r.tip_um)
        self.polar.append(
            math.degrees(r.polar_angle_rad) + self.rng.normal(0.0, self.angle_noise_deg)
        )
        self.depths.append(r.indentation_um)
        self.alphas.append(math.degrees(r.contact_angle_rad) if r.in_contact else math.nan)
        return r

    def go_to(self, x: float, y: float) -> None:
        """Move in steps of at most 1 µm straight to (x, y), or until a move is blocked."""
        while True:
            tx, ty = self.world.tip_um
            dx, dy = x - tx, y - ty
            if abs(dx) < 1e-9 and abs(dy) < 1e-9:
                return
            step = min(1.0, math.hypot(dx, dy))
            n = math.hypot(dx, dy)
            if self.move(dx / n * step, dy / n * step).blocked:
                return

    def poke(self, depth_step_um: float, max_depth_um: float) -> None:
        """One poke: approach from the right, push-and-slide until it turns, retract."""
        world = self.world
        a = world.params.cell.semi_major_um
        # approach from the right at a height that gives contact angles of about 25-75°
        ang = math.radians(self.rng.uniform(25.0, 75.0))
        y = world.params.cell.semi_minor_um * math.sin(ang)
        self.go_to(a + 25.0, world.tip_um[1])
        self.go_to(a + 25.0, y)
        for _k in range(200):  # approach until contact
            if self.move(-0.5, 0.0).in_contact:
                break
        turned = 0
        depth = 0.0
        cycles = 0
        while turned < 3 and depth < max_depth_um and cycles < 3 * max_depth_um / depth_step_um:
            cycles += 1
            depth = self.move(-depth_step_um, 0.0).indentation_um
            for dy in (1.0, -1.0):
                if abs(self.move(0.0, dy).rotation_rad) > 0:
                    turned += 1
        tx, ty = world.tip_um
        self.go_to(tx + 25.0, ty)


def save_log(log: ManipulationLog, path: str | Path) -> None:
    """Write a JSON manipulation log atomically."""
    from cellsim.fileio import atomic_write_text

    steps = []
    for i in range(len(log.tip_um)):
        row: dict[str, Any] = {
            "tip_um": [float(v) for v in log.tip_um[i]],
            "polar_angle_deg": float(log.polar_angle_deg[i]),
        }
        if log.indentation_um is not None:
            row["indentation_um"] = float(log.indentation_um[i])
        if log.contact_angle_deg is not None:
            v = float(log.contact_angle_deg[i])
            row["contact_angle_deg"] = None if math.isnan(v) else v
        steps.append(row)
    data = {
        "format": LOG_FORMAT,
        "scene": log.scene.to_dict(),
        "truth": dict(log.truth),
        "steps": steps,
    }
    atomic_write_text(path, json.dumps(data) + "\n")


def load_log(path: str | Path, scene: Scene | None = None) -> ManipulationLog:
    """Read a manipulation log: JSON (:data:`LOG_FORMAT`) or CSV.

    A CSV needs the columns ``tip_x_um``, ``tip_y_um`` and ``polar_angle_deg`` (optional
    ``indentation_um`` and ``contact_angle_deg``) and a ``scene`` for the geometry; the per-frame
    CSV of ``cellsim calibrate detect VIDEO`` is such a file (rows without a polar angle or tip are
    skipped).

    Parameters
    ----------
    path : path-like
        The log file.
    scene : Scene, optional
        Geometry for a CSV log (or to override a JSON log's).

    Returns
    -------
    ManipulationLog

    Raises
    ------
    CellsimError
        If the file is missing, unreadable or malformed (the message names the problem).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CellsimError(f"log {str(p)!r} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CellsimError(f"cannot read log {str(p)!r}: {exc}") from None
    if p.suffix.lower() == ".csv":
        return _load_csv(text, p, scene)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CellsimError(f"log {str(p)!r} is not valid JSON: {exc.msg}") from None
    if not isinstance(data, dict) or data.get("format") != LOG_FORMAT:
        raise CellsimError(f"log {str(p)!r}: expected a JSON object with format {LOG_FORMAT!r}")
    steps = data.get("steps")
    if not isinstance(steps, list) or not steps:
        raise CellsimError(f"log {str(p)!r} has no steps")
    try:
        sc = scene if scene is not None else Scene.from_dict(data["scene"])
        tips = np.array([s["tip_um"] for s in steps], dtype=np.float64).reshape(-1, 2)
        pol = np.array([s["polar_angle_deg"] for s in steps], dtype=np.float64)
        dep = alp = None
        if all("indentation_um" in s and "contact_angle_deg" in s for s in steps):
            dep = np.array([s["indentation_um"] for s in steps], dtype=np.float64)
            alp = np.array(
                [
                    math.nan if s["contact_angle_deg"] is None else s["contact_angle_deg"]
                    for s in steps
                ],
                dtype=np.float64,
            )
    except (KeyError, TypeError, ValueError) as exc:
        raise CellsimError(f"log {str(p)!r}: malformed step or scene ({exc})") from None
    return ManipulationLog(sc, tips, pol, dep, alp, dict(data.get("truth", {})))


def _load_csv(text: str, p: Path, scene: Scene | None) -> ManipulationLog:
    if scene is None:
        raise CellsimError(f"log {str(p)!r} is a CSV: give the cell geometry with --scene")
    rows = list(csv.DictReader(text.splitlines()))
    need = {"tip_x_um", "tip_y_um", "polar_angle_deg"}
    if not rows or not need <= set(rows[0]):
        raise CellsimError(f"log {str(p)!r}: a CSV log needs the columns {', '.join(sorted(need))}")
    keep = [r for r in rows if all(r.get(k, "") not in ("", None) for k in need)]
    if not keep:
        raise CellsimError(f"log {str(p)!r} has no row with a tip and a polar angle")
    try:
        tips = np.array([[float(r["tip_x_um"]), float(r["tip_y_um"])] for r in keep])
        pol = np.array([float(r["polar_angle_deg"]) for r in keep])
        dep = alp = None
        if {"indentation_um", "contact_angle_deg"} <= set(keep[0]):
            dep = np.array([float(r["indentation_um"] or 0.0) for r in keep])
            alp = np.array([float(r["contact_angle_deg"] or "nan") for r in keep])
    except ValueError as exc:
        raise CellsimError(f"log {str(p)!r}: non-numeric value ({exc})") from None
    return ManipulationLog(scene, tips, pol, dep, alp, {})
