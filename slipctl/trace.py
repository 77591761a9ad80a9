"""Lug-point kinematics of a lugged wheel and the spacing of its trace units [T eqs 14–15].

The simulator renders imprints from these relations and the trace-imprint estimator inverts
them; both import them from here so each relation is written once.

Frame of [T Fig. 10]: x along the wheel's velocity v_w (the track direction), y across it,
z up, origin on the undisturbed surface below the wheel centre at φ = 0. The wheel heading
deviates from x by the side-slip angle β.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def lug_point_position(
    phi_rad: Any,
    *,
    slip: float,
    side_slip_rad: float,
    r_m: float,
    r_s_m: float,
    h_p_m: Any,
    l_p_m: Any,
    width_m: float,
    sinkage_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position of a point P on a lug for a constant slip ratio [T eq 14].

    x_p = (1 − s) r_s φ / cos β − (r + h_p) sin φ cos β + (b_w/2 − L_p) sin β,
    y_p = (r + h_p) sin φ sin β + (b_w/2 − L_p) cos β,
    z_p = (r + h_p)(1 − cos φ) − z_0 − h_p.

    [T eq 13] prints "+h_p" in z_p; [T eqs 5 and 14] give "−h_p", which puts the lug tip
    (h_p = h) lowest at φ = 0 as the geometry requires (docs/design.md §6).

    Parameters
    ----------
    phi_rad
        Wheel rotation angle φ measured from the lug pointing straight down [rad].
    slip
        Slip ratio s (constant over the rotation) [-].
    side_slip_rad
        Side-slip angle β_s [rad].
    r_m, r_s_m
        Rim radius r and shearing radius r_s [m].
    h_p_m
        Distance of P from the rim (0 ≤ h_p ≤ h) [m].
    l_p_m
        Distance of P from the wheel's side (0 ≤ L_p ≤ b_w) [m].
    width_m
        Wheel width b_w [m].
    sinkage_m
        Sinkage z_0 of the rim bottom below the undisturbed surface [m].

    Returns
    -------
    (x_p, y_p, z_p) [m], broadcast over ``phi_rad``, ``h_p_m`` and ``l_p_m``. The lug is in
    the soil where z_p ≤ 0.
    """
    phi = np.asarray(phi_rad, dtype=float)
    rho = r_m + np.asarray(h_p_m, dtype=float)
    u = 0.5 * width_m - np.asarray(l_p_m, dtype=float)
    cb, sb = math.cos(side_slip_rad), math.sin(side_slip_rad)
    x = (1.0 - slip) * r_s_m * phi / cb - rho * np.sin(phi) * cb + u * sb
    y = rho * np.sin(phi) * sb + u * cb
    z = rho * (1.0 - np.cos(phi)) - sinkage_m - (rho - r_m)
    return x, y, z


def trace_unit_spacing(slip: Any, side_slip_rad: Any, n_lugs: int, r_s_m: float) -> Any:
    """Width of a trace unit along the track, Δx_p = 2π(1 − s) r_s / (n cos β) [T eq 15].

    Parameters
    ----------
    slip
        Mean slip ratio s̄ [-].
    side_slip_rad
        Side-slip angle β_s [rad].
    n_lugs
        Number of lugs n.
    r_s_m
        Shearing radius r_s [m].

    Returns
    -------
    Δx_p [m] (broadcast over ``slip`` and ``side_slip_rad``).
    """
    dx = 2.0 * np.pi * (1.0 - np.asarray(slip, dtype=float)) * r_s_m / (
        n_lugs * np.cos(np.asarray(side_slip_rad, dtype=float)))
    return float(dx) if dx.ndim == 0 else dx


__all__ = ["lug_point_position", "trace_unit_spacing"]
