"""Slip ratio and entry angle from measured wheel load and torque, with covariance [D eqs 23–24].

W comes from a quasi-static force analysis of the rover on its measured attitude, T from the
motor current. Solving W(θ1, s) = W_m, T(θ1, s) = T_m (the forward model of
:mod:`slipctl.terramechanics`) gives (s, θ1); the linearised measurement noise gives the
covariance J⁻¹ R J⁻ᵀ with J = ∂(W, T)/∂(s, θ1) and R = diag(σ_W², σ_T²) (docs/design.md §5). Where the
torque flattens with slip (high slip) ∂T/∂s → 0 and the slip variance grows accordingly.

The inversion runs inside the estimator loop, so it never raises for bad measurements: such
wheels get ``ok=False``, a reason string, slip 0.0, θ1 0.0, sinkage 0.0, drawbar pull 0.0 and an
infinite covariance (no NaN). The exact reason strings are the module constants ``REASON_*``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from slipctl._validate import check_range
from slipctl.errors import ShapeError
from slipctl.params import SoilParams, WheelParams
from slipctl.terramechanics import (
    INDEPENDENT,
    SLIP_BOUNDS,
    ContactModel,
    SlipSolution,
    WheelForces,
    solve_slip_and_entry_angle,
    wheel_forces,
)

REASON_OK = "ok"
REASON_NON_FINITE = "non-finite input"
REASON_NEGATIVE_LOAD = "negative load"
REASON_ZERO_LOAD = "zero load"
REASON_NO_SOLUTION = "no solution in bounds"
REASON_SINGULAR = "singular jacobian"
REASON_COVARIANCE = "covariance not finite"


@dataclass(frozen=True, slots=True)
class Inversion:
    """Result of :func:`invert_load_torque`.

    For scalar inputs the fields are Python floats/bool/str and ``cov`` has shape (2, 2); for
    array inputs they are arrays of the input's broadcast shape and ``cov`` has shape
    (..., 2, 2).

    Attributes
    ----------
    slip
        Slip ratio s (with the shearing radius of the wheel) [−]; 0.0 where not ok.
    theta1_rad
        Entry angle θ1 [rad]; 0.0 where not ok.
    sinkage_m
        Sinkage z = r (1 − cos θ1) [m] [D eq 17]; 0.0 where not ok.
    drawbar_pull_N
        Predicted drawbar pull DP [N] [D eq 22]; 0.0 where not ok.
    cov
        Covariance of (s, θ1) [−², rad²], J⁻¹ R J⁻ᵀ; +inf entries where not ok.
    ok
        True where a solution inside the bounds was found.
    reason
        ``REASON_OK`` or why not (one of the ``REASON_*`` strings).
    slip_per_log_strength
        κ = ∂s/∂ε: how far the returned slip lies above the true one per unit of ε when the
        ground's shear strength is exp(ε) times the model's, to first order [−]. Where the
        torque flattens with slip, κ grows as 1/(∂T/∂s) (docs/design.md §5.6); 0.0 where not
        ok, and everywhere unless asked for (``strength_sensitivity``).
    """

    slip: Any
    theta1_rad: Any
    sinkage_m: Any
    drawbar_pull_N: Any
    cov: np.ndarray
    ok: Any
    reason: Any
    slip_per_log_strength: Any = 0.0


def _initial_arrays(initial: Any, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray] | None:
    if initial is None:
        return None
    if isinstance(initial, Inversion):
        s0, t0, ok0 = initial.slip, initial.theta1_rad, initial.ok
    else:
        s0, t0 = initial
        ok0 = True
    try:
        s0 = np.broadcast_to(np.asarray(s0, dtype=float), shape).ravel()
        t0 = np.broadcast_to(np.asarray(t0, dtype=float), shape).ravel()
        ok0 = np.broadcast_to(np.asarray(ok0, dtype=bool), shape).ravel()
    except ValueError:
        raise ShapeError(f"invert_load_torque: initial (slip, theta1) of shapes "
                         f"{np.shape(s0)}, {np.shape(t0)} do not broadcast to the measurement "
                         f"shape {shape}") from None
    # A failed earlier result carries no information: restart those wheels from the scan.
    good = ok0 & np.isfinite(s0) & np.isfinite(t0) & (t0 > 0.0)
    return (np.where(good, s0, np.nan), np.where(good, t0, np.nan))


def invert_load_torque(
    load_N: Any, torque_Nm: Any, wheel: WheelParams, soil: SoilParams, *,
    load_std_N: float, torque_std_Nm: float, initial: Any = None,
    slip_bounds: tuple[float, float] = SLIP_BOUNDS, slip_angle_rad: Any = 0.0,
    contact: ContactModel = INDEPENDENT, strength_sensitivity: bool = False,
) -> Inversion:
    """Slip ratio and entry angle of wheels from measured load and torque [D eqs 23–24].

    Parameters
    ----------
    load_N
        Measured vertical load(s) W_m [N]. Array-like; broadcasts with ``torque_Nm``.
    torque_Nm
        Measured driving torque(s) T_m [N·m] (negative when the wheel brakes/skids).
    wheel, soil
        The estimator's wheel and soil model.
    load_std_N, torque_std_Nm
        Standard deviations σ_W [N] and σ_T [N·m] of the measurement noise (> 0). An invalid
        value is a caller error and raises :class:`slipctl.errors.ConfigError`.
    initial
        Warm start: an earlier :class:`Inversion` (wheels where it failed restart cold) or a
        pair (slip, θ1 [rad]) of scalars or arrays; a shape that does not broadcast to the
        measurements is a caller error (:class:`slipctl.errors.ShapeError`).
    slip_bounds
        Slip range searched (default (−0.9, 1.0)).
    slip_angle_rad, contact
        The wheels' slip angles [rad] (broadcast with the measurements; a non-finite one makes
        the wheel's inversion fail with "non-finite input") and the contact options of the
        estimator's terramechanics. With combined slip a wheel that slips sideways makes less
        torque at the same slip ratio, so inverting its torque without its slip angle
        underestimates the slip (:func:`slipctl.terramechanics.solve_slip_and_entry_angle`).
    strength_sensitivity
        Also return :attr:`Inversion.slip_per_log_strength` (two more evaluations of the
        forward model; about a quarter more time).

    Returns
    -------
    Inversion
        Estimates with covariance; failed wheels have ``ok=False`` and ``reason`` one of
        "non-finite input", "negative load", "zero load", "no solution in bounds",
        "singular jacobian", "covariance not finite" (noise so large that J⁻¹ R J⁻ᵀ leaves the
        float range) (slip etc. 0.0, covariance +inf).
    """
    sig_w = check_range("invert_load_torque", "load_std_N", load_std_N, 0.0, None, lo_open=True)
    sig_t = check_range("invert_load_torque", "torque_std_Nm", torque_std_Nm, 0.0, None,
                        lo_open=True)
    load, torque, beta = np.broadcast_arrays(np.asarray(load_N, dtype=float),
                                             np.asarray(torque_Nm, dtype=float),
                                             np.asarray(slip_angle_rad, dtype=float))
    shape = load.shape
    load, torque, beta = load.ravel(), torque.ravel(), beta.ravel()
    m = load.shape[0]
    reason = np.full(m, REASON_OK, dtype=object)
    finite = np.isfinite(load) & np.isfinite(torque) & np.isfinite(beta)
    reason[~finite] = REASON_NON_FINITE
    reason[finite & (load < 0.0)] = REASON_NEGATIVE_LOAD
    reason[finite & (load == 0.0)] = REASON_ZERO_LOAD
    valid = finite & (load > 0.0)
    slip, th, dp, sens = np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(m)
    cov = np.full((m, 2, 2), np.inf)
    idx = np.flatnonzero(valid)
    if idx.size:
        init = _initial_arrays(initial, shape)
        s0 = t0 = None
        if init is not None:
            s0, t0 = init[0][idx], init[1][idx]
        # Absurd but finite measurements (1e300 N) overflow inside the solver; they end as
        # "no solution in bounds" and must not print NumPy warnings inside the loop.
        with np.errstate(all="ignore"):
            sol = _solve_with_restart(load[idx], torque[idx], wheel, soil, s0, t0, slip_bounds,
                                      beta[idx], contact)
        jac = sol.jacobian
        with np.errstate(all="ignore"):
            det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
            regular = sol.converged & np.isfinite(det) & (det != 0.0)
            safe = np.where(regular, det, 1.0)
            # J⁻¹ for 2×2, then J⁻¹ R J⁻ᵀ (squared as floats: σ² may overflow to inf).
            inv = np.stack([np.stack([jac[:, 1, 1], -jac[:, 0, 1]], -1),
                            np.stack([-jac[:, 1, 0], jac[:, 0, 0]], -1)], -2) / safe[:, None, None]
            r = np.diag(np.square(np.array([sig_w, sig_t])))
            c = inv @ r @ np.swapaxes(inv, -1, -2)
            good = regular & np.all(np.isfinite(c), axis=(-2, -1))
            # A ground stronger by exp(ε) makes (W, T) larger by ε ∂(W, T)/∂ε at the same
            # (s, θ1); the model's inversion reads that as (Δs, Δθ1) = J⁻¹ ε ∂(W, T)/∂ε.
            kappa = (_slip_per_log_strength(sol, inv, wheel, soil, beta[idx], contact)
                     if strength_sensitivity else np.zeros(idx.size))
        ok_idx = idx[good]
        slip[ok_idx] = sol.slip[good]
        th[ok_idx] = sol.theta1_rad[good]
        dp[ok_idx] = sol.forces.drawbar_pull_N[good]
        cov[ok_idx] = c[good]
        sens[ok_idx] = np.nan_to_num(kappa[good], nan=0.0, posinf=0.0, neginf=0.0)
        reason[idx[~sol.converged]] = REASON_NO_SOLUTION
        reason[idx[sol.converged & ~regular]] = REASON_SINGULAR
        reason[idx[regular & ~good]] = REASON_COVARIANCE
    ok = reason == REASON_OK
    z = wheel.radius_m * (1.0 - np.cos(th))
    if shape == ():
        return Inversion(slip=float(slip[0]), theta1_rad=float(th[0]), sinkage_m=float(z[0]),
                         drawbar_pull_N=float(dp[0]), cov=cov[0], ok=bool(ok[0]),
                         reason=str(reason[0]), slip_per_log_strength=float(sens[0]))
    return Inversion(slip=slip.reshape(shape), theta1_rad=th.reshape(shape),
                     sinkage_m=z.reshape(shape), drawbar_pull_N=dp.reshape(shape),
                     cov=cov.reshape(*shape, 2, 2), ok=ok.reshape(shape),
                     reason=reason.astype(str).reshape(shape),
                     slip_per_log_strength=sens.reshape(shape))


#: Relative step of the shear strength for :attr:`Inversion.slip_per_log_strength`.
_STRENGTH_STEP = 1e-4


def _slip_per_log_strength(sol: SlipSolution, j_inv: np.ndarray, wheel: WheelParams,
                           soil: SoilParams, beta: np.ndarray, contact: ContactModel
                           ) -> np.ndarray:
    """κ = (J⁻¹ ∂(W, T)/∂ε)_s at the solution, ∂/∂ε by a central difference of the forward
    model in the shear-strength factor k = exp(ε) [−]."""
    h = _STRENGTH_STEP
    th, s = sol.theta1_rad, sol.slip
    up = wheel_forces(th, s, wheel, soil, slip_angle_rad=beta, contact=contact,
                      strength=np.full(s.shape, math.exp(h)))
    dn = wheel_forces(th, s, wheel, soil, slip_angle_rad=beta, contact=contact,
                      strength=np.full(s.shape, math.exp(-h)))
    d_wt = np.stack([(up.load_N - dn.load_N) / (2 * h),
                     (up.torque_Nm - dn.torque_Nm) / (2 * h)], axis=-1)
    return np.einsum("mj,mj->m", j_inv[:, 0, :], d_wt)


def _solve_with_restart(load: np.ndarray, torque: np.ndarray, wheel: WheelParams,
                        soil: SoilParams, s0: np.ndarray | None, t0: np.ndarray | None,
                        slip_bounds: tuple[float, float], beta: np.ndarray,
                        contact: ContactModel) -> SlipSolution:
    """Solve warm where there is a start value, cold elsewhere; warm failures retry cold."""
    m = load.shape[0]
    warm = np.zeros(m, dtype=bool)
    sol: SlipSolution | None = None
    if s0 is not None and t0 is not None:
        warm = np.isfinite(s0) & np.isfinite(t0)
        if np.any(warm):
            part = solve_slip_and_entry_angle(load[warm], torque[warm], "torque", wheel, soil,
                                              slip_guess=s0[warm], theta1_guess_rad=t0[warm],
                                              slip_bounds=slip_bounds,
                                              slip_angle_rad=beta[warm], contact=contact)
            sol = part if np.all(warm) else _merge(None, part, warm)
    cold = ~warm if sol is None else ~sol.converged
    if np.any(cold):
        part = solve_slip_and_entry_angle(load[cold], torque[cold], "torque", wheel, soil,
                                          slip_bounds=slip_bounds, slip_angle_rad=beta[cold],
                                          contact=contact)
        sol = part if np.all(cold) else _merge(sol, part, cold)
    assert sol is not None
    return sol


def _merge(base: SlipSolution | None, part: SlipSolution, mask: np.ndarray) -> SlipSolution:
    """``base`` (or zeros) with the entries of ``mask`` replaced by ``part`` (solved on mask)."""

    def put(a: np.ndarray | None, b: np.ndarray) -> np.ndarray:
        out = np.zeros(mask.shape + b.shape[1:], dtype=b.dtype) if a is None else a.copy()
        out[mask] = b
        return out

    names = ("load_N", "drawbar_pull_N", "torque_Nm", "lateral_N", "sinkage_m", "theta1_rad")
    bf = None if base is None else base.forces
    forces = WheelForces(**{k: put(None if bf is None else getattr(bf, k),
                                   getattr(part.forces, k)) for k in names})
    return SlipSolution(
        slip=put(None if base is None else base.slip, part.slip),
        theta1_rad=put(None if base is None else base.theta1_rad, part.theta1_rad),
        forces=forces,
        jacobian=put(None if base is None else base.jacobian, part.jacobian),
        converged=put(None if base is None else base.converged, part.converged))


__all__ = ["Inversion", "invert_load_torque", "REASON_OK", "REASON_NON_FINITE",
           "REASON_NEGATIVE_LOAD", "REASON_ZERO_LOAD", "REASON_NO_SOLUTION", "REASON_SINGULAR",
           "REASON_COVARIANCE"]
