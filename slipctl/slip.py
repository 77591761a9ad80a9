"""Slip-ratio definitions of smooth and lugged wheels, and wheel velocity on slopes [D eqs 1–14].

Every function works on NumPy arrays (broadcasting) and on CasADi symbols.
"""

from __future__ import annotations

from typing import Any

from slipctl._backend import clip, ops, sign_nonneg

# Below this circumferential or travel speed [m/s] a wheel counts as standing still.
_TINY_SPEED = 1e-9


def shearing_radius(r_m: Any, lug_height_m: Any, lam: Any) -> Any:
    """Shearing radius of a lugged wheel, r_s = r + λ_s h [D eq 2].

    Parameters
    ----------
    r_m
        Rim radius r [m].
    lug_height_m
        Lug height h [m].
    lam
        Lug shearing coefficient λ_s ∈ [0, 1] (s1: 0, s2: 1, s4: 1/2 [D eqs 3–6]).
    """
    return r_m + lam * lug_height_m


def slip_ratio(v_mps: Any, omega_radps: Any, r_s_m: Any) -> Any:
    """Longitudinal slip ratio with both branches of [D eq 1] ([I eq 15] with v = v_ix).

    s = (r_s ω − v)/(r_s ω) when r_s ω ≥ v (driving, 0 ≤ s ≤ 1) and s = (r_s ω − v)/v when
    r_s ω < v (skidding, −1 ≤ s < 0).

    A wheel turning backwards (ω < 0) is treated by symmetry: s(v, ω) = s(−v, −ω), so reversing
    with 20 % slip also gives s = 0.2. A wheel that turns while the vehicle moves against it
    saturates at s = 1; a wheel and vehicle both at rest give s = 0.

    Parameters
    ----------
    v_mps
        Longitudinal travel velocity of the wheel centre v [m/s].
    omega_radps
        Wheel angular velocity ω [rad/s].
    r_s_m
        Shearing radius r_s [m] (the rim radius for a smooth wheel).

    Returns
    -------
    Slip ratio s ∈ [−1, 1] (array or CasADi expression).
    """
    o = ops(v_mps, omega_radps, r_s_m)
    sgn = sign_nonneg(o, omega_radps)
    v = sgn * v_mps
    rw = sgn * (r_s_m * omega_radps)  # ≥ 0
    # Both branches divide by the larger of r_s ω and v: (rw − v)/rw ∈ [0, 1] when driving (1 when
    # the wheel moves against its rotation), (rw − v)/v ∈ [−1, 0) when skidding.
    return clip(o, (rw - v) / o.fmax(o.fmax(rw, v), _TINY_SPEED), -1.0, 1.0)


def travel_velocity(omega_radps: Any, slip: Any, r_s_m: Any) -> Any:
    """Longitudinal velocity of a wheel turning at ω with slip ratio s (inverse of [D eq 1]).

    v = r_s ω (1 − s) for s ≥ 0 and v = r_s ω / (1 + s) for s < 0 [D eq 7].
    """
    o = ops(omega_radps, slip, r_s_m)
    rw = r_s_m * omega_radps
    return o.where(slip >= 0, rw * (1.0 - slip), rw / o.fmax(1.0 + slip, _TINY_SPEED))


def convert_slip_ratio(s: Any, r_s_from_m: Any, r_s_to_m: Any) -> Any:
    """Convert a slip ratio between two shearing radii [D eqs 7–9].

    Goes through the velocity ratio v/ω = r'_s (1 − s') or r'_s/(1 + s') [D eq 7] and applies
    [D eq 1] with the new radius. Unlike the closed forms [D eqs 8–9] this picks the branch of
    the *result* correctly when the sign of the slip changes between definitions.

    Parameters
    ----------
    s
        Slip ratio s' computed with the shearing radius ``r_s_from_m``.
    r_s_from_m, r_s_to_m
        Shearing radii r'_s and r_s [m].
    """
    v_per_omega = travel_velocity(1.0, s, r_s_from_m)
    return slip_ratio(v_per_omega, 1.0, r_s_to_m)


def longitudinal_velocity(
    v_ah_mps: Any, slip_angle_rad: Any, slope_rad: Any, travel_angle_rad: Any
) -> Any:
    """Longitudinal wheel velocity from the horizontal axle speed on a slope [D eqs 10–14].

    v = v_ah cos β / cos α_cl with α_cl = asin(sin α sin α') [D eqs 12, 14].

    Parameters
    ----------
    v_ah_mps
        Horizontal component of the axle velocity v_ah [m/s].
    slip_angle_rad
        Wheel slip angle β [rad].
    slope_rad
        Slope angle α [rad].
    travel_angle_rad
        α': angle between the direction of travel and the slope's horizontal (contour) line
        [rad]; α' = 90° climbs straight up or down, α' = 0 crosses the slope.
    """
    o = ops(v_ah_mps, slip_angle_rad, slope_rad, travel_angle_rad)
    sin_cl = o.sin(slope_rad) * o.sin(travel_angle_rad)
    return v_ah_mps * o.cos(slip_angle_rad) / o.sqrt(1.0 - sin_cl * sin_cl)


def climb_angle(slope_rad: Any, travel_angle_rad: Any) -> Any:
    """Angle of climbing up/down the slope, α_cl = asin(sin α sin α') [D eq 12]."""
    o = ops(slope_rad, travel_angle_rad)
    return o.asin(o.sin(slope_rad) * o.sin(travel_angle_rad))


def cross_angle(slope_rad: Any, travel_angle_rad: Any) -> Any:
    """Angle of climbing across the slope, α_cr = asin(sin α cos α') [D eq 13]."""
    o = ops(slope_rad, travel_angle_rad)
    return o.asin(o.sin(slope_rad) * o.cos(travel_angle_rad))
