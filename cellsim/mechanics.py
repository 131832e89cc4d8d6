"""Contact mechanics of in-plane cell rotation, Eq. (1)-(4) of the paper.

Every function is numpy-vectorised (scalars or arrays broadcast) and works in SI units: metres,
pascals, newtons, radians. The world converts micrometres to metres at one place before calling
these functions.

The rotation rule (Eq. 4) compares the maximal friction force the injection pipette can exert,
F_I (Eq. 1-2), with the minimum force needed to turn the cell against the holding pipette,
F_I.min (Eq. 3). See :func:`min_rotation_force` for the reading of Eq. 3 used here.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "aspiration_force",
    "cell_rotation",
    "contact_normal_angle",
    "indentation_force",
    "lock_half_angle",
    "max_friction_force",
    "min_rotation_force",
    "optimal_contact_angle",
    "rotation_threshold_depth",
    "wrap_angle",
]

FloatArray = NDArray[np.float64]


def _out(x: FloatArray) -> FloatArray | float:
    """Return a Python float for 0-d results, the array otherwise."""
    return float(x) if np.ndim(x) == 0 else x


def wrap_angle(angle_rad: ArrayLike) -> FloatArray | float:
    """Wrap an angle to (-π, π].

    Parameters
    ----------
    angle_rad : array_like
        Angle [rad].

    Returns
    -------
    float or ndarray
        The same direction in (-π, π].
    """
    if type(angle_rad) is float:  # scalar fast path for the per-step world; same result
        w = math.remainder(angle_rad, 2.0 * math.pi)
        return math.pi if w == -math.pi else w
    a = np.asarray(angle_rad, dtype=np.float64)
    w = a - 2.0 * np.pi * np.rint(a / (2.0 * np.pi))  # IEEE remainder, like math.remainder
    w = np.where(w == -np.pi, np.pi, w)
    return _out(w)


def indentation_force(
    depth_m: ArrayLike,
    youngs_modulus_pa: ArrayLike,
    half_apex_rad: ArrayLike,
    poisson_ratio: ArrayLike = 0.5,
) -> FloatArray | float:
    """Indentation force of a conical tip, Hertz model, Eq. (1).

    F_In = (2/π) · tan λ · E / (1 − ν²) · d²

    Parameters
    ----------
    depth_m : array_like
        Indentation depth d [m]; a depth ≤ 0 (no contact) gives 0.
    youngs_modulus_pa : array_like
        Young's modulus E of the cell [Pa].
    half_apex_rad : array_like
        Half-apex angle λ of the injection pipette [rad].
    poisson_ratio : array_like, default 0.5
        Poisson's ratio ν.

    Returns
    -------
    float or ndarray
        F_In [N].
    """
    d = np.maximum(np.asarray(depth_m, dtype=np.float64), 0.0)
    e = np.asarray(youngs_modulus_pa, dtype=np.float64)
    nu = np.asarray(poisson_ratio, dtype=np.float64)
    f = (2.0 / np.pi) * np.tan(half_apex_rad) * e / (1.0 - nu**2) * d**2
    return _out(f)


def max_friction_force(
    indentation_force_n: ArrayLike, mu_injection: ArrayLike
) -> FloatArray | float:
    """Maximal force of the injection pipette on the cell, Eq. (2).

    F_I = F_In / cos β with β = arctan μ_I: the resultant of the normal force F_In and the largest
    friction force μ_I·F_In, i.e. F_I = F_In·sqrt(1 + μ_I²).

    Parameters
    ----------
    indentation_force_n : array_like
        F_In [N].
    mu_injection : array_like
        Friction coefficient μ_I between the injection pipette and the cell.

    Returns
    -------
    float or ndarray
        F_I [N].
    """
    beta = np.arctan(np.asarray(mu_injection, dtype=np.float64))
    return _out(np.asarray(indentation_force_n, dtype=np.float64) / np.cos(beta))


def aspiration_force(inner_radius_m: ArrayLike, pressure_pa: ArrayLike) -> FloatArray | float:
    """Holding force of the aspirating pipette, F_H = π · R_H.in² · P_H (Section II-A).

    Parameters
    ----------
    inner_radius_m : array_like
        Lumen radius R_H.in of the holding pipette [m].
    pressure_pa : array_like
        Aspiration pressure magnitude P_H [Pa].

    Returns
    -------
    float or ndarray
        F_H [N].
    """
    r = np.asarray(inner_radius_m, dtype=np.float64)
    return _out(np.pi * r**2 * np.asarray(pressure_pa, dtype=np.float64))


def contact_normal_angle(
    gamma_rad: ArrayLike, a: ArrayLike, b: ArrayLike, theta_rad: ArrayLike
) -> FloatArray | float:
    """Direction α of the outward normal of the ellipse at a contact point (Section II-A).

    α = arctan(a²/b² · tan γ) + θ, evaluated in the quadrant-correct form
    α = atan2(a² sin γ, b² cos γ) + θ and wrapped to (-π, π].

    Parameters
    ----------
    gamma_rad : array_like
        Angle γ between the line centre→contact point and the ellipse's major axis [rad].
    a, b : array_like
        Semi-major and semi-minor axes (any common length unit).
    theta_rad : array_like
        Angle θ of the major axis from the +x axis [rad].

    Returns
    -------
    float or ndarray
        α [rad] in (-π, π], counter-clockwise from +x (three o'clock).
    """
    if all(type(v) is float for v in (gamma_rad, a, b, theta_rad)):  # scalar fast path
        return wrap_angle(
            math.atan2(a * a * math.sin(gamma_rad), b * b * math.cos(gamma_rad)) + theta_rad
        )
    g = np.asarray(gamma_rad, dtype=np.float64)
    a2 = np.asarray(a, dtype=np.float64) ** 2
    b2 = np.asarray(b, dtype=np.float64) ** 2
    return wrap_angle(np.arctan2(a2 * np.sin(g), b2 * np.cos(g)) + theta_rad)


def lock_half_angle(mu_holding: ArrayLike, mu_injection: ArrayLike) -> FloatArray | float:
    """Half-width of the self-locking zone around three o'clock: arctan μ_I + arctan μ_H [rad]."""
    return _out(
        np.arctan(np.asarray(mu_injection, float)) + np.arctan(np.asarray(mu_holding, float))
    )


def optimal_contact_angle(mu_holding: ArrayLike, mu_injection: ArrayLike) -> FloatArray | float:
    """Contact angle |α| at which F_I.min is smallest: 90° + arctan μ_H + arctan μ_I [rad]."""
    return _out(np.pi / 2 + np.asarray(lock_half_angle(mu_holding, mu_injection)))


def min_rotation_force(
    alpha_rad: ArrayLike, mu_holding: ArrayLike, mu_injection: ArrayLike, holding_force_n: ArrayLike
) -> FloatArray | float:
    """Minimum injection force that rotates the cell, Eq. (3) in its force-triangle reading.

    F_I.min = μ_H·F_H / ( sqrt(1 + μ_H²) · sin(|α| − arctan μ_I − arctan μ_H) )

    and F_I.min = +inf where the sine is ≤ 0 (self-locking contact).

    **Reading of Eq. 3.** As typeset, the paper puts the sine inside the square root,
    μ_H F_H / sqrt(1 + μ_H² sin(·)); that expression is bounded for every α, which contradicts the
    paper's own observation (Section III-B) that poking near three o'clock cannot rotate the cell.
    At the onset of rotation three forces hold the cell in equilibrium: the aspiration force F_H
    along −x, the holding-rim reaction on the edge of its friction cone (angle arctan μ_H), and
    the injection force on the edge of its cone (arctan μ_I about the contact normal α). Closing
    that force triangle with the law of sines gives the expression above; it diverges as the
    contact approaches the self-locking zone |α| ≤ arctan μ_I + arctan μ_H around three o'clock,
    and its minimum μ_H F_H / sqrt(1 + μ_H²) lies at |α| = 90° + arctan μ_H + arctan μ_I. The model
    is mirror-symmetric about the x axis, hence |α|.

    Parameters
    ----------
    alpha_rad : array_like
        Direction α of the outward contact normal [rad]; wrapped to [-π, π] internally.
    mu_holding : array_like
        Friction coefficient μ_H between the cell and the holding pipette.
    mu_injection : array_like
        Friction coefficient μ_I between the cell and the injection pipette.
    holding_force_n : array_like
        Aspiration force F_H [N].

    Returns
    -------
    float or ndarray
        F_I.min [N], +inf inside the self-locking zone.
    """
    if all(type(v) is float for v in (alpha_rad, mu_holding, mu_injection, holding_force_n)):
        # scalar fast path for the per-step world: the same operations in the same order as
        # below (near |α| = π the sine's argument cancels, so the order shows in the last digits)
        s = math.sin(abs(wrap_angle(alpha_rad)) - (math.atan(mu_injection) + math.atan(mu_holding)))
        if s <= 0.0:
            return math.inf
        return mu_holding * holding_force_n / (math.sqrt(1.0 + mu_holding**2) * s)
    mu_h = np.asarray(mu_holding, dtype=np.float64)
    alpha = np.abs(np.asarray(wrap_angle(alpha_rad), dtype=np.float64))
    s = np.sin(alpha - np.asarray(lock_half_angle(mu_holding, mu_injection)))
    num = mu_h * np.asarray(holding_force_n, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(s > 0.0, num / (np.sqrt(1.0 + mu_h**2) * s), np.inf)
    return _out(f)


def cell_rotation(
    delta_phi_in_rad: ArrayLike, max_friction_n: ArrayLike, min_rotation_n: ArrayLike
) -> FloatArray | float:
    """Rotation of the cell for one pipette move, Eq. (4).

    Δφ_cell = Δφ_in if F_I ≥ F_I.min, else 0.

    Parameters
    ----------
    delta_phi_in_rad : array_like
        Δφ_in, the change of the polar angle (about the cell centre) of the pipette's contact
        point over the move [rad].
    max_friction_n : array_like
        F_I [N] (Eq. 2).
    min_rotation_n : array_like
        F_I.min [N] (Eq. 3).

    Returns
    -------
    float or ndarray
        Δφ_cell [rad].
    """
    d = np.asarray(delta_phi_in_rad, dtype=np.float64)
    return _out(np.where(np.asarray(max_friction_n) >= np.asarray(min_rotation_n), d, 0.0))


def rotation_threshold_depth(
    alpha_rad: ArrayLike,
    youngs_modulus_pa: ArrayLike,
    half_apex_rad: ArrayLike,
    poisson_ratio: ArrayLike,
    mu_holding: ArrayLike,
    mu_injection: ArrayLike,
    holding_force_n: ArrayLike,
) -> FloatArray | float:
    """Indentation depth at which the cell starts to rotate, the inverse of Eq. (1)-(3).

    Solves F_I(d) = F_I.min(α) for d:
    d = sqrt( F_I.min · cos β / ((2/π) · tan λ · E / (1 − ν²)) ).

    Parameters
    ----------
    alpha_rad : array_like
        Contact normal direction α [rad].
    youngs_modulus_pa, half_apex_rad, poisson_ratio : array_like
        Hertz parameters of Eq. (1).
    mu_holding, mu_injection : array_like
        Friction coefficients μ_H and μ_I.
    holding_force_n : array_like
        Aspiration force F_H [N].

    Returns
    -------
    float or ndarray
        Threshold depth [m]; +inf inside the self-locking zone.
    """
    f_min = np.asarray(min_rotation_force(alpha_rad, mu_holding, mu_injection, holding_force_n))
    f_in = f_min * np.cos(np.arctan(np.asarray(mu_injection, dtype=np.float64)))
    stiffness = np.asarray(indentation_force(1.0, youngs_modulus_pa, half_apex_rad, poisson_ratio))
    return _out(np.sqrt(f_in / stiffness))
