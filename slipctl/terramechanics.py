"""Wheel–soil interaction of a rigid lugged wheel on loose soil [D eqs 16–22], plus lateral shear.

The forward model maps the entry angle θ1, the slip ratio s and the wheel slip angle β to the
vertical load W, drawbar pull DP, driving torque T, lateral force F_y and sinkage z of one wheel.
Everything is vectorised NumPy: inputs broadcast against each other and the integrals over the
contact patch use fixed Gauss–Legendre quadrature on two panels split at the maximum-stress angle
θm, where the normal stress has a kink (docs/design.md §5).

Conventions (wheel frame: x heading, y left, z up):

- ``drawbar_pull_N``: soil force on the wheel along +x (positive = traction).
- ``lateral_N``: soil force on the wheel along +y. The slip angle is β = atan(v_lat / v_long) in
  the wheel frame, so a wheel sliding to its left (β > 0) gets ``lateral_N`` < 0 (resisting).
- ``torque_Nm``: driving torque the motor must apply about the axle (positive when driving).
- ``load_N``: vertical load the soil carries, W (positive up on the wheel).
- ``sinkage_m``: z = r (1 − cos θ1) [D eq 17].

Model choices where [D] is open (docs/design.md §5):

- R_j = r + h (lug-tip radius) in θ1' = acos((r − z)/R_j) [D eq 17]; c3, c1, c2 from
  :class:`~slipctl.params.SoilParams` (θ2 = c3 θ1, θm = (c1 + c2 s) θ1 [D eqs 18–19]).
- Slip-sinkage exponent N = n0 + n1·max(s, 0) [D eq 16]: the fit of [D] is for driving; for a
  skidding wheel the exponent is held at n0 (with Ding's soils n0 − n1 < 0, so the linear law
  would give a meaningless negative exponent).
- Shear displacement [D eq 21] with the shearing radius r_s = r + λ_s h and the velocity ratio
  ρ = v/(r_s ω) = 1 − s for s ≥ 0 and 1/(1 + s) for s < 0 (the skid branch of [D eq 1]):
  j(θ) = r_s[(θ1' − θ) − ρ (sin θ1' − sin θ)]. The shear stress takes the sign of j, so a
  skidding wheel feels braking shear near the exit: τ = (c + σ tan φ)(1 − exp(−|j|/K)) sign j.
- Lateral shear (Ishigami's model, docs/design.md §5): j_y(θ) = r_s ρ (θ1 − θ) tan β (the lateral
  travel of a soil element while it is under the wheel), τ_y = (c + σ tan φ)
  (1 − exp(−|j_y|/K_y)) sign j_y and F_y = −b ∫ r_s τ_y dθ. The shear acts on the same shearing
  surface (radius r_s) as the longitudinal shear in [D eq 22]; for a smooth wheel r_s = r, which
  is the formula of docs/design.md §5.
- Options (:class:`ContactModel`, off by default): *combined slip* — one shear stress from the
  resultant of the two shear displacements, so that the slip angle reduces W, DP and T and the
  longitudinal slip reduces F_y (the friction circle is shared); *side-wall bulldozing* on the
  lateral force (Ishigami et al. 2007). Per-element modifiers: a shear-strength factor k on
  τ_max (patchy soil) and a separate slip s_z in the sinkage exponent (the slip–sinkage
  transient, docs/design.md §8).

Solvers built on the forward model :func:`wheel_forces`:

- :func:`entry_angle_for_load` / :func:`forces_at_load`: θ1 with W(θ1, s) = W_m (W rises
  monotonically with θ1, tested), bracketed Newton, warm-startable; a load ≤ 0 is a lifted wheel
  (zero forces and sinkage).
- :func:`solve_slip_and_entry_angle`: (s, θ1) with W = W_m and T = T_m (or DP = DP_m) [D eqs
  23–24], bounded 2-D Newton; the core of ``estimation.terramechanics.invert_load_torque``.
- :func:`slip_for_forces`: slip ratio and slip angle that deliver a required DP and F_y.

:func:`stresses` gives the stress profile at any angle and :func:`wheel_forces_quad` the
adaptive-quadrature reference (slow; for validation only). :mod:`slipctl.force_map` tabulates
the model for fast and CasADi use.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from slipctl.params import SoilParams, WheelParams
from slipctl.slip import travel_velocity

# Gauss–Legendre nodes per panel (two panels split at θm). 16 keeps the quadrature error well
# below 1e-4 relative for the slip range of interest (tested against scipy.integrate.quad).
N_NODES = 16

# Largest entry angle the load solver considers [rad]: sinkage equal to the rim radius.
THETA1_MAX_RAD = 0.5 * math.pi


@dataclass(frozen=True, slots=True)
class WheelForces:
    """Forces and sinkage of one or many wheels (arrays of a common broadcast shape).

    Attributes
    ----------
    load_N
        Vertical load carried by the soil, W [N] [D eq 22].
    drawbar_pull_N
        Soil force along the wheel's +x axis, DP [N] (positive = traction) [D eq 22].
    torque_Nm
        Driving torque the motor applies, T [N·m] (positive when driving) [D eq 22].
    lateral_N
        Soil force along the wheel's +y (left) axis, F_y [N]; negative for β > 0.
    sinkage_m
        Sinkage z = r (1 − cos θ1) [m] [D eq 17].
    theta1_rad
        Entry angle θ1 [rad].
    """

    load_N: np.ndarray
    drawbar_pull_N: np.ndarray
    torque_Nm: np.ndarray
    lateral_N: np.ndarray
    sinkage_m: np.ndarray
    theta1_rad: np.ndarray


@functools.lru_cache(maxsize=8)
def _gauss(n: int, c3: float) -> tuple[np.ndarray, ...]:
    """Node and weight vectors of the two-panel rule, memoised (computing them costs more than
    a force evaluation). All read-only, length 2n (lower panel θ2..θm, then upper θm..θ1).

    With θ2 = c3 θ1 and θm = a θ1, a = c1 + c2 s [D eqs 18–19], the Gauss–Legendre node at
    u ∈ [0, 1] of the lower panel sits at θ1 (c3 + (a − c3) u) and of the upper panel at
    θ1 (a + (1 − a) u); its weight is θ1 (a − c3) w or θ1 (1 − a) w. So node/θ1 = p + a q and
    weight/θ1 = pw + a qw with the constant vectors returned here: ``(u, p, q, pw, qw)``
    (``u`` on the upper panel only, length n).
    """
    x, wx = np.polynomial.legendre.leggauss(n)
    u = 0.5 * (x + 1.0)
    w = 0.5 * wx
    p = np.concatenate([c3 * (1.0 - u), u])
    q = np.concatenate([u, 1.0 - u])
    pw = np.concatenate([-c3 * w, w])
    qw = np.concatenate([w, -w])
    out = (u, p, q, pw, qw)
    for a in out:
        a.setflags(write=False)
    return out


def _exponent(slip: Any, soil: SoilParams) -> Any:
    """Slip-sinkage exponent N = n0 + n1·max(s, 0) [D eq 16] (held at n0 when skidding)."""
    return soil.n0 + soil.n1 * np.maximum(slip, 0.0)


def _stress_coefficient(n_exp: Any, wheel: WheelParams, soil: SoilParams) -> Any:
    """(k_c/b + k_φ) r^N of [D eq 20] [Pa]."""
    return (soil.k_c / wheel.width_m + soil.k_phi) * np.power(wheel.radius_m, n_exp)


def _normal_stress(theta_eq: Any, cos_t1: Any, n_exp: Any, coef: Any) -> Any:
    """σ = (k_c/b + k_φ) r^N (cos θ_eq − cos θ1)^N [D eq 20], θ_eq the (mapped) angle."""
    return coef * np.power(np.maximum(np.cos(theta_eq) - cos_t1, 0.0), n_exp)


def _entry_angle_lug_tip(cos_t1: Any, wheel: WheelParams) -> Any:
    """θ1' = acos((r − z)/R_j) with z = r(1 − cos θ1) and R_j = r + h [D eq 17]."""
    return np.arccos(wheel.radius_m / wheel.lug_tip_radius_m * cos_t1)


def _shear_displacement(theta: Any, sin_theta: Any, t1p: Any, rho: Any) -> Any:
    """j / r_s = (θ1' − θ) − ρ (sin θ1' − sin θ) [D eq 21] with ρ = v/(r_s ω)."""
    return (t1p - theta) - rho * (np.sin(t1p) - sin_theta)


def _janosi(tau_max: Any, j_over_rs: Any, rs: float, modulus_m: float) -> Any:
    """τ = τ_max (1 − exp(−|j|/K)) sign j [D eq 21], j = r_s · ``j_over_rs``."""
    return tau_max * np.copysign(-np.expm1(np.abs(j_over_rs) * (-rs / modulus_m)), j_over_rs)


def _velocity_ratio(slip: Any) -> Any:
    """ρ = v/(r_s ω): 1 − s driving, 1/(1 + s) skidding [D eqs 1, 7]."""
    return travel_velocity(1.0, slip, 1.0)


@dataclass(frozen=True, slots=True, kw_only=True)
class ContactModel:
    """Options of the wheel–soil contact beyond [D] (docs/design.md §5).

    Attributes
    ----------
    combined_slip
        ``False`` (the default, the model as it was): longitudinal and lateral shear from their own
        displacements j_x, j_y, each through its own Janosi law, so the slip angle changes only
        F_y. ``True``: one shear stress from the combined (resultant) shear displacement, directed
        along it (Wong, *Theory of Ground Vehicles*, the resultant-displacement treatment of
        combined slip; Jia, Smith and Peng, ICRA 2011 for rigid wheels):
        ĵ = √((j_x/K_x)² + (j_y/K_y)²), τ = τ_max (1 − e^(−ĵ)),
        (τ_x, τ_y) = τ (j_x/K_x, j_y/K_y)/ĵ. The friction circle |τ| ≤ τ_max is then shared: the
        lateral force falls as the longitudinal slip grows and the drawbar pull, torque and
        sinkage fall as the slip angle grows. At β = 0 it is the model of [D] exactly.
    bulldozing
        Add the side-wall bulldozing resistance of Ishigami et al. (J. Field Robotics 24(3), 2007,
        after Hegedus) to the lateral force: per unit angle R_b(h)(r − h cos θ) with
        h = r(cos θ − cos θ1), R_b = D1 (c h + D2 γ h²/2), D1 = cot X_c + tan(X_c + φ),
        D2 = cot X_c + cot² X_c / cot φ, X_c = π/4 − φ/2, γ the soil's unit weight. It opposes the
        lateral slide and is mobilised with the lateral displacement like the shear,
        (1 − e^(−|j_y|/K_y)) sign j_y, so it vanishes continuously at β = 0 (the printed form
        switches sign with β, a step the force balance cannot solve through).
    """

    combined_slip: bool = False
    bulldozing: bool = False


#: The contact of [D] with independent lateral shear (the model before combined slip).
INDEPENDENT = ContactModel()


class _Mods(NamedTuple):
    """Per-element modifiers of the stresses (flat or broadcastable arrays, or None)."""

    contact: ContactModel
    strength: np.ndarray | None   # shear-strength factor k on τ_max
    sinkage_slip: np.ndarray | None  # slip s_z of the sinkage exponent N = n0 + n1 max(s_z, 0)


_NO_MODS = _Mods(INDEPENDENT, None, None)


def _bulldozing_coefficients(soil: SoilParams) -> tuple[float, float]:
    """(D1, D2) of the side-wall bulldozing resistance (Ishigami et al. 2007, after Hegedus)."""
    phi = soil.friction_angle_rad
    xc = 0.25 * math.pi - 0.5 * phi
    cot = 1.0 / math.tan(xc)
    d1 = cot + math.tan(xc + phi)
    d2 = cot + cot * cot * math.tan(phi)
    return d1, d2


def _shear_pair(tau_max: Any, jx_over_rs: Any, jy_over_rs: Any, rs: float, soil: SoilParams,
                combined: bool) -> tuple[Any, Any]:
    """(τ_x, τ_y): independent Janosi laws, or one law on the combined displacement."""
    if not combined:
        return (_janosi(tau_max, jx_over_rs, rs, soil.shear_modulus_m),
                _janosi(tau_max, jy_over_rs, rs, soil.lateral_shear_modulus))
    u = jx_over_rs * (rs / soil.shear_modulus_m)
    v = jy_over_rs * (rs / soil.lateral_shear_modulus)
    jn = np.hypot(u, v)
    # (1 − e^(−ĵ)) / ĵ → 1 as ĵ → 0.
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(jn > 1e-12, -np.expm1(-jn) / jn, 1.0)
    t = tau_max * ratio
    return t * u, t * v


def _sidewall(sig_geom_h: Any, cos_th: Any, jy_over_rs: Any, rs: float, wheel: WheelParams,
              soil: SoilParams) -> Any:
    """Side-wall bulldozing per unit angle, mobilised and signed like the lateral shear [N]."""
    d1, d2 = _bulldozing_coefficients(soil)
    h = sig_geom_h
    rb = d1 * (soil.cohesion_Pa * h + 0.5 * d2 * soil.unit_weight_N_m3 * h * h)
    mob = np.copysign(-np.expm1(np.abs(jy_over_rs) * (-rs / soil.lateral_shear_modulus)),
                      jy_over_rs)
    return rb * (wheel.radius_m - h * cos_th) * mob


def stresses(theta_rad: Any, theta1_rad: Any, slip: Any, wheel: WheelParams, soil: SoilParams,
             slip_angle_rad: Any = 0.0, *, contact: ContactModel = INDEPENDENT,
             strength: Any = None, sinkage_slip: Any = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normal, shear and lateral shear stress at angle θ of the contact patch [D eqs 16–21].

    Parameters
    ----------
    theta_rad
        Angle θ from the vertical, θ2 ≤ θ ≤ θ1 [rad] (zero stress outside).
    theta1_rad, slip, slip_angle_rad
        Entry angle θ1 [rad], slip ratio s, slip angle β [rad]. All inputs broadcast.
    wheel, soil
        Wheel and soil parameters.
    contact
        Contact options (:class:`ContactModel`; bulldozing is not a stress and is left out).
    strength
        Shear-strength factor k: τ_max = k (c + σ tan φ) (default 1).
    sinkage_slip
        Slip s_z in the sinkage exponent N = n0 + n1 max(s_z, 0) (default: ``slip``).

    Returns
    -------
    sigma_Pa, tau_Pa, tau_y_Pa
        σ(θ) [D eq 20], τ(θ) [D eq 21] (positive: drives the wheel forward) and the lateral
        shear τ_y(θ) (positive along the wheel's +y axis for β > 0; it acts on the wheel as
        −τ_y), in Pa.
    """
    th, t1, s, beta, k, sz = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (
        theta_rad, theta1_rad, slip, slip_angle_rad, 1.0 if strength is None else strength,
        slip if sinkage_slip is None else sinkage_slip)))
    n_exp = _exponent(sz, soil)
    t2 = soil.c3 * t1
    tm = (soil.c1 + soil.c2 * s) * t1
    cos_t1 = np.cos(t1)
    inside = (th >= t2) & (th <= t1)
    # Below θm, [D eq 20] maps θ ∈ [θ2, θm] linearly onto [θm, θ1] (reversed).
    with np.errstate(invalid="ignore", divide="ignore"):
        mapped = t1 - (th - t2) / (tm - t2) * (t1 - tm)
    th_eq = np.where(th >= tm, th, np.where(tm > t2, mapped, t1))
    coef = _stress_coefficient(n_exp, wheel, soil)
    sig = np.where(inside, _normal_stress(th_eq, cos_t1, n_exp, coef), 0.0)
    rho = _velocity_ratio(s)
    rs = wheel.shearing_radius_m
    j = _shear_displacement(th, np.sin(th), _entry_angle_lug_tip(cos_t1, wheel), rho)
    tau_max = k * (soil.cohesion_Pa + math.tan(soil.friction_angle_rad) * sig)
    jy = (t1 - th) * rho * np.tan(beta)
    tau, tau_y = _shear_pair(tau_max, j, jy, rs, soil, contact.combined_slip)
    return sig, np.where(inside, tau, 0.0), np.where(inside, tau_y, 0.0)


class _SlipTerms(NamedTuple):
    """Per-element quantities that depend on the slip only (reused across solver iterations)."""

    n_exp: np.ndarray   # N [D eq 16], shape (..., 1)
    coef: np.ndarray    # (k_c/b + k_φ) r^N [D eq 20], shape (..., 1)
    rho: np.ndarray     # v/(r_s ω), shape (..., 1)
    node: np.ndarray    # θ/θ1 at the quadrature nodes, shape (..., 2n)
    weight: np.ndarray  # quadrature weight / θ1, shape (..., 2n)


def _slip_terms(slip: np.ndarray, wheel: WheelParams, soil: SoilParams,
                n_nodes: int, sinkage_slip: np.ndarray | None = None) -> _SlipTerms:
    """Nodes and weights (as fractions of θ1), exponent, stress coefficient and ρ for a slip.

    ``sinkage_slip`` (default: ``slip``) is the slip in the exponent N [D eq 16].
    """
    _, p, q, pw, qw = _gauss(n_nodes, soil.c3)
    s = slip[..., None]
    a = soil.c1 + soil.c2 * s
    n_exp = _exponent(s if sinkage_slip is None else sinkage_slip[..., None], soil)
    return _SlipTerms(n_exp=n_exp, coef=_stress_coefficient(n_exp, wheel, soil),
                      rho=_velocity_ratio(s), node=p + a * q, weight=pw + a * qw)


def _integrate(theta1: np.ndarray, terms: _SlipTerms, tan_beta: np.ndarray | None,
               wheel: WheelParams, soil: SoilParams, n_nodes: int, load_only: bool,
               mods: _Mods = _NO_MODS) -> tuple[np.ndarray, ...]:
    """Quadrature of [D eq 22] (and the lateral force) on broadcast arrays.

    Returns (W,) if ``load_only`` else (W, DP, T, F_y). Written for few NumPy calls: at the
    sizes of a rover (4–32 wheels) the cost is per call, not per element. With combined slip the
    slip angle enters W, so ``tan_beta`` is used even when ``load_only``.
    """
    n = n_nodes
    r = wheel.radius_m
    rs = wheel.shearing_radius_m
    b = wheel.width_m
    t1 = theta1[..., None]
    n_exp, rho = terms.n_exp, terms.rho
    th = t1 * terms.node
    wq = t1 * terms.weight
    cos_t1 = np.cos(t1)
    # σ on the upper panel [D eq 20]; on the lower panel [D eq 20] maps θ linearly onto
    # θ1 − u (θ1 − θm), i.e. the upper-panel node with u → 1 − u. The Gauss nodes are symmetric,
    # so the lower panel's stress is the upper panel's read in reverse order.
    sig_up = _normal_stress(th[..., n:], cos_t1, n_exp, terms.coef)
    sig = np.concatenate([sig_up[..., ::-1], sig_up], axis=-1)
    t1p = _entry_angle_lug_tip(cos_t1, wheel)
    sin_th = np.sin(th)
    cos_th = np.cos(th)
    j = _shear_displacement(th, sin_th, t1p, rho)
    # Quadrature weights folded into the stresses once.
    tau_max = (soil.cohesion_Pa + math.tan(soil.friction_angle_rad) * sig) * wq
    if mods.strength is not None:
        tau_max = tau_max * mods.strength[..., None]
    combined = mods.contact.combined_slip and tan_beta is not None
    jy = None if tan_beta is None else (t1 - th) * (rho * tan_beta[..., None])  # j_y / r_s
    if combined:
        tau, tau_y = _shear_pair(tau_max, j, jy, rs, soil, True)
    else:
        tau = _janosi(tau_max, j, rs, soil.shear_modulus_m)
    sig = sig * wq
    load = b * (r * np.vecdot(sig, cos_th) + rs * np.vecdot(tau, sin_th))
    if load_only:
        return (load,)
    dp = b * (rs * np.vecdot(tau, cos_th) - r * np.vecdot(sig, sin_th))
    torque = (rs * rs * b) * np.sum(tau, axis=-1)
    if jy is None:
        lat = np.zeros_like(load)
    else:
        if not combined:
            tau_y = _janosi(tau_max, jy, rs, soil.lateral_shear_modulus)
        lat = (-b * rs) * np.sum(tau_y, axis=-1)
        if mods.contact.bulldozing:
            h = r * (cos_th - cos_t1)
            lat = lat - np.vecdot(_sidewall(h, cos_th, jy, rs, wheel, soil), wq)
    return load, dp, torque, lat


def wheel_forces_quad(theta1_rad: float, slip: float, wheel: WheelParams, soil: SoilParams,
                      slip_angle_rad: float = 0.0, *, epsrel: float = 1e-10,
                      contact: ContactModel = INDEPENDENT, strength: float = 1.0,
                      sinkage_slip: float | None = None) -> tuple[float, float, float, float]:
    """Reference (W, DP, T, F_y) of one wheel by adaptive ``scipy.integrate.quad`` [D eq 22].

    Slow (milliseconds); for validation and as the benchmark baseline, never in a loop. Uses
    :func:`stresses` and breaks the integral at θm; the options as in :func:`wheel_forces`.
    """
    from scipy.integrate import quad  # only this reference needs scipy.integrate

    r, rs, b = wheel.radius_m, wheel.shearing_radius_m, wheel.width_m
    t2 = soil.c3 * theta1_rad
    tm = (soil.c1 + soil.c2 * slip) * theta1_rad

    def integral(fn: Any) -> float:
        def g(th: float) -> float:
            sig, tau, tau_y = stresses(th, theta1_rad, slip, wheel, soil, slip_angle_rad,
                                       contact=contact, strength=strength,
                                       sinkage_slip=sinkage_slip)
            return float(fn(th, sig, tau, tau_y))
        return quad(g, t2, theta1_rad, points=[tm], epsabs=0.0, epsrel=epsrel, limit=200)[0]

    w = b * integral(lambda th, sg, ta, ty: r * sg * math.cos(th) + rs * ta * math.sin(th))
    dp = b * integral(lambda th, sg, ta, ty: rs * ta * math.cos(th) - r * sg * math.sin(th))
    torque = rs * rs * b * integral(lambda th, sg, ta, ty: ta)
    fy = -b * rs * integral(lambda th, sg, ta, ty: ty)
    if contact.bulldozing and slip_angle_rad != 0.0:
        rho = _velocity_ratio(slip)
        tb = math.tan(slip_angle_rad)
        ct1 = math.cos(theta1_rad)
        fy -= integral(lambda th, sg, ta, ty: float(_sidewall(
            r * (math.cos(th) - ct1), math.cos(th), (theta1_rad - th) * rho * tb, rs, wheel, soil)))
    return w, dp, torque, fy


def _broadcast(arrays: tuple[Any, ...], strength: Any,
               sinkage_slip: Any) -> tuple[np.ndarray, ...]:
    """The inputs as float arrays broadcast against each other and the modifiers."""
    arrs = [np.asarray(a, dtype=float) for a in arrays]
    extra = [np.shape(x) for x in (strength, sinkage_slip) if x is not None]
    shape = np.broadcast_shapes(*(a.shape for a in arrs), *extra)
    return tuple(np.broadcast_to(a, shape) for a in arrs)


def _modifiers(shape: tuple[int, ...], contact: ContactModel, strength: Any,
               sinkage_slip: Any) -> _Mods:
    """Modifier arrays broadcast to ``shape`` (None where not given)."""
    k = None if strength is None else np.broadcast_to(np.asarray(strength, float), shape)
    sz = None if sinkage_slip is None else np.broadcast_to(np.asarray(sinkage_slip, float), shape)
    return _Mods(contact, k, sz)


def wheel_forces(theta1_rad: Any, slip: Any, wheel: WheelParams, soil: SoilParams,
                 slip_angle_rad: Any = 0.0, *, n_nodes: int = N_NODES,
                 contact: ContactModel = INDEPENDENT, strength: Any = None,
                 sinkage_slip: Any = None) -> WheelForces:
    """Load, drawbar pull, torque, lateral force and sinkage at a given entry angle [D eqs 16–22].

    Parameters
    ----------
    theta1_rad
        Entry angle θ1 [rad], ≥ 0 (0 gives zero forces). Array-like.
    slip
        Longitudinal slip ratio s ∈ [−1, 1] with the shearing radius r_s of ``wheel``
        (s < 0: skidding, [D eq 1]). Array-like.
    wheel, soil
        Wheel and soil parameters.
    slip_angle_rad
        Wheel slip angle β = atan(v_lat / v_long) [rad], |β| < π/2. Array-like.
    n_nodes
        Gauss–Legendre nodes per panel (two panels split at θm).
    contact
        Contact options: combined slip, side-wall bulldozing (:class:`ContactModel`; the
        default is the model of [D] with independent lateral shear).
    strength
        Shear-strength factor k ≥ 0 of the soil under the wheel, τ_max = k (c + σ tan φ)
        (default 1). Array-like.
    sinkage_slip
        Slip s_z in the sinkage exponent N = n0 + n1 max(s_z, 0) [D eq 16] (default: ``slip``,
        the steady slip-sinkage of [D]; a lagging s_z models the sinkage transient,
        docs/design.md §8). Array-like.

    Returns
    -------
    WheelForces
        Arrays of the broadcast shape of the inputs. Sign conventions in the module docstring.
    """
    t1, s, beta = _broadcast((theta1_rad, slip, slip_angle_rad), strength, sinkage_slip)
    mods = _modifiers(t1.shape, contact, strength, sinkage_slip)
    tan_b = np.tan(beta) if np.any(beta != 0.0) else None
    load, dp, torque, lat = _integrate(t1, _slip_terms(s, wheel, soil, n_nodes, mods.sinkage_slip),
                                       tan_b, wheel, soil, n_nodes, False, mods)
    z = wheel.radius_m * (1.0 - np.cos(t1))
    return WheelForces(load_N=load, drawbar_pull_N=dp, torque_Nm=torque, lateral_N=lat,
                       sinkage_m=z, theta1_rad=t1.copy())


def _initial_theta1(load: np.ndarray, terms: _SlipTerms, wheel: WheelParams, n_nodes: int
                    ) -> np.ndarray:
    """Start value of θ1 from the shallow-sinkage power law of the normal stress alone.

    With cos θ − cos θ1 ≈ (θ1² − θ²)/2 and cos θ ≈ 1, W ≈ b r (k_c/b + k_φ) r^N 2^−N θ1^(2N+1) S
    with S = ∫ (1 − (θ_eq/θ1)²)^N d(θ/θ1) over the patch, evaluated on the quadrature nodes
    (the lower panel repeats the upper panel's values, scaled by its width). Neglecting the
    shear's share of W makes θ1 a few per cent too large, which Newton's method then removes.
    """
    n = n_nodes
    v = terms.node[..., n:]
    w_up = terms.weight[..., n:]
    s_up = np.vecdot(w_up, np.power(np.maximum(1.0 - v * v, 0.0), terms.n_exp))
    widen = np.sum(terms.weight, axis=-1) / np.sum(w_up, axis=-1)
    n_exp = terms.n_exp[..., 0]
    c = wheel.width_m * wheel.radius_m * terms.coef[..., 0] * np.power(0.5, n_exp) * s_up * widen
    return np.minimum(np.power(load / c, 1.0 / (2.0 * n_exp + 1.0)), THETA1_MAX_RAD)


def _solve(load: np.ndarray, slip: np.ndarray, tan_beta: np.ndarray | None, wheel: WheelParams,
           soil: SoilParams, guess: np.ndarray | None, n_nodes: int, full: bool,
           close_rtol: float = 1e-4, max_iter: int = 30, mods: _Mods = _NO_MODS
           ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """θ1 with W(θ1, s) = load for load > 0 (1-D arrays), and the outputs there.

    Newton's method on θ1 with the derivative from a forward difference evaluated in the same
    vectorised call, inside a bracket [lo, hi] ⊂ [0, θ1_max] that bisection keeps valid (W grows
    monotonically with θ1, tested). Once |W/load − 1| < ``close_rtol`` the last Newton step is
    not re-evaluated: the outputs are carried to the new θ1 by the same forward-difference
    slopes, which leaves an error of second order in the step (≲ 1e-8 relative for the default
    1e-4). If W(θ1_max) < load the wheel is buried: θ1_max is returned with the outputs there.

    Returns ``(theta1, outputs)`` with outputs (W, DP, T, F_y) if ``full`` else (W,). ``mods``
    holds 1-D modifier arrays of the length of ``load`` (or None).
    """
    m = load.shape[0]
    s2 = np.concatenate([slip, slip])

    def twice(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.concatenate([a, a])

    mods2 = _Mods(mods.contact, twice(mods.strength), twice(mods.sinkage_slip))
    terms2 = _slip_terms(s2, wheel, soil, n_nodes, mods2.sinkage_slip)
    # With combined slip the slip angle enters W: the load solve needs it.
    beta_in_w = mods.contact.combined_slip and tan_beta is not None
    if guess is None:
        terms = _SlipTerms(*(a[:m] for a in terms2))
        theta = _initial_theta1(load, terms, wheel, n_nodes)
    else:
        theta = np.clip(guess, 1e-4, THETA1_MAX_RAD)
    lo = np.zeros(m)
    hi = np.full(m, THETA1_MAX_RAD)
    eps = 1e-6
    tb2 = None if tan_beta is None else np.concatenate([tan_beta, tan_beta])
    outs: tuple[np.ndarray, ...] = ()
    # The full set of outputs is only evaluated once the load error is small enough for the
    # next Newton step to land within close_rtol (quadratic convergence); before that, W alone.
    err_max = 1.0 if guess is None else 0.0
    for _ in range(max_iter):
        h = eps * theta
        with_all = full and err_max < 1e-2
        res = _integrate(np.concatenate([theta, theta + h]), terms2,
                         tb2 if (with_all or beta_in_w) else None, wheel, soil, n_nodes,
                         not with_all, mods2)
        w2 = res[0]
        w_now = w2[:m]
        dw = (w2[m:] - w_now) / h
        err = np.abs(w_now - load)
        close = err <= close_rtol * load
        new = theta + (load - w_now) / dw
        below = w_now < load
        buried = (theta >= THETA1_MAX_RAD) & below
        if np.all(close | buried):
            if not full or with_all:
                step = np.where(buried, 0.0, new - theta)
                outs = tuple(q[:m] + (q[m:] - q[:m]) * (step / h) for q in res)
                return theta + step, outs
            err_max = 0.0  # converged on W alone: one more step with every output
        else:
            err_max = float(np.max(err / load))
        lo = np.where(below, np.maximum(lo, theta), lo)
        hi = np.where(below, hi, np.minimum(hi, theta))
        # A Newton step that leaves the bracket is replaced by bisection, except when already
        # close (the bracket may then be degenerate at θ itself).
        ok_step = close | ((new >= lo) & (new <= hi) & (dw > 0.0))
        theta = np.where(buried, THETA1_MAX_RAD, np.where(ok_step, new, 0.5 * (lo + hi)))
    if full:
        # Not converged within max_iter (not seen in tests): report the outputs at the last θ1.
        res = _integrate(theta, _SlipTerms(*(a[:m] for a in terms2)), tan_beta, wheel, soil,
                         n_nodes, False, mods)
        return theta, res
    return theta, tuple(q[:m] for q in res)
def entry_angle_for_load(load_N: Any, slip: Any, wheel: WheelParams, soil: SoilParams,
                         slip_angle_rad: Any = 0.0, *, theta1_guess_rad: Any = None,
                         n_nodes: int = N_NODES, contact: ContactModel = INDEPENDENT,
                         strength: Any = None, sinkage_slip: Any = None) -> np.ndarray:
    """Entry angle θ1 [rad] at which the wheel carries ``load_N`` at slip ``slip`` [D eq 22].

    Solves W(θ1, s) = W_m element-wise (W is monotone in θ1). The slip angle enters W only with
    combined slip (``contact``); the options as in :func:`wheel_forces`.

    Parameters
    ----------
    load_N
        Vertical load [N]. Loads ≤ 0 give θ1 = 0 (a lifted wheel); a load beyond
        W(θ1_max = π/2) gives θ1_max (the wheel is buried; check the returned load).
    slip
        Slip ratio s ∈ [−1, 1].
    wheel, soil
        Wheel and soil parameters.
    slip_angle_rad
        Slip angle β [rad] (enters W only with combined slip).
    theta1_guess_rad
        Optional warm start (e.g. the previous step's θ1).

    Returns
    -------
    numpy.ndarray
        θ1 [rad], broadcast shape of the inputs.
    """
    load, s, beta = _broadcast((load_N, slip, slip_angle_rad), strength, sinkage_slip)
    shape = load.shape
    load = load.ravel()
    s = s.ravel()
    mods = _modifiers(shape, contact, strength, sinkage_slip)
    out = np.zeros_like(load)
    pos = load > 0.0
    if np.any(pos):
        guess = None
        if theta1_guess_rad is not None:
            guess = np.broadcast_to(np.asarray(theta1_guess_rad, dtype=float), shape).ravel()[pos]
        b = beta.ravel()[pos]
        tan_b = np.tan(b) if contact.combined_slip and np.any(b) else None
        out[pos] = _solve(load[pos], s[pos], tan_b, wheel, soil, guess, n_nodes, False,
                          close_rtol=1e-8, mods=_flat_mods(mods, pos))[0]
    return out.reshape(shape)


def _flat_mods(mods: _Mods, pos: np.ndarray | None) -> _Mods:
    """The modifiers raveled (and restricted to ``pos`` if given)."""
    def f(a: np.ndarray | None) -> np.ndarray | None:
        if a is None:
            return None
        a = a.ravel()
        return a if pos is None else a[pos]
    return _Mods(mods.contact, f(mods.strength), f(mods.sinkage_slip))


def forces_at_load(load_N: Any, slip: Any, slip_angle_rad: Any, wheel: WheelParams,
                   soil: SoilParams, *, theta1_guess_rad: Any = None,
                   n_nodes: int = N_NODES, contact: ContactModel = INDEPENDENT,
                   strength: Any = None, sinkage_slip: Any = None) -> WheelForces:
    """Forces of wheels carrying given loads: θ1 solved for the load, then [D eq 22].

    Parameters
    ----------
    load_N
        Vertical load [N]; ≤ 0 means a lifted wheel: zero forces, zero sinkage, θ1 = 0.
    slip, slip_angle_rad
        Slip ratio s ∈ [−1, 1] and slip angle β [rad].
    wheel, soil
        Wheel and soil parameters.
    theta1_guess_rad
        Optional warm start for θ1 (e.g. ``previous.theta1_rad``).
    contact, strength, sinkage_slip
        Contact options, shear-strength factor and sinkage slip, as in :func:`wheel_forces`.

    Returns
    -------
    WheelForces
        Arrays of the broadcast input shape, equal to ``wheel_forces`` at the exact root to
        ≲ 1e-8 relative. ``load_N`` is the model load at the solved θ1 (the input, unless the
        wheel is buried at θ1_max = π/2, where it is smaller).
    """
    load, s, beta = _broadcast((load_N, slip, slip_angle_rad), strength, sinkage_slip)
    shape = load.shape
    load, s, beta = load.ravel(), s.ravel(), beta.ravel()
    mods = _flat_mods(_modifiers(shape, contact, strength, sinkage_slip), None)
    pos = load > 0.0
    all_pos = bool(np.all(pos))
    if all_pos or np.any(pos):
        guess = None
        if theta1_guess_rad is not None:
            guess = np.broadcast_to(np.asarray(theta1_guess_rad, dtype=float), shape).ravel()
        if not all_pos:
            load, s, beta = load[pos], s[pos], beta[pos]
            guess = None if guess is None else guess[pos]
            mods = _flat_mods(mods, pos)
        tan_b = np.tan(beta) if np.any(beta) else None
        t1, outs = _solve(load, s, tan_b, wheel, soil, guess, n_nodes, True, mods=mods)
        res = (*outs, t1)  # W, DP, T, F_y, θ1
        if not all_pos:
            full_res = [np.zeros(pos.shape) for _ in range(5)]
            for dst, src in zip(full_res, res, strict=True):
                dst[pos] = src
            res = tuple(full_res)
    else:
        res = tuple(np.zeros(pos.shape) for _ in range(5))
    load_o, dp, torque, lat, t1 = (a.reshape(shape) for a in res)
    return WheelForces(load_N=load_o, drawbar_pull_N=dp, torque_Nm=torque, lateral_N=lat,
                       sinkage_m=wheel.radius_m * (1.0 - np.cos(t1)), theta1_rad=t1)


# Slip range of the solvers [−]: skidding down to −0.9 (ρ = 1/(1+s) grows without bound at −1),
# driving up to full slip.
SLIP_BOUNDS = (-0.9, 1.0)

# Smallest entry angle the 2-D solver considers [rad] (W and T vanish at θ1 = 0).
_THETA1_MIN_RAD = 1e-4

# Slips of the cold-start scan of the 2-D solver.
_SCAN_SLIPS = np.array([-0.9, -0.6, -0.35, -0.15, 0.0, 0.08, 0.16, 0.25, 0.35, 0.5, 0.7, 1.0])


@dataclass(frozen=True, slots=True)
class SlipSolution:
    """Result of :func:`solve_slip_and_entry_angle` (1-D arrays, one entry per wheel).

    Attributes
    ----------
    slip, theta1_rad
        Solution (s, θ1) (the last iterate where not converged).
    forces
        :class:`WheelForces` at (s, θ1).
    jacobian
        ∂(W, X)/∂(s, θ1) at the solution, shape (m, 2, 2) (X = T or DP) [N, N/rad; N·m or N].
    converged
        True where both equations hold to the tolerance.
    """

    slip: np.ndarray
    theta1_rad: np.ndarray
    forces: WheelForces
    jacobian: np.ndarray
    converged: np.ndarray


def _pick(f: WheelForces, quantity: str) -> np.ndarray:
    return f.torque_Nm if quantity == "torque" else f.drawbar_pull_N


def _scan_start(load: np.ndarray, target: np.ndarray, quantity: str, wheel: WheelParams,
                soil: SoilParams, slip_bounds: tuple[float, float], n_nodes: int,
                beta: np.ndarray, contact: ContactModel) -> tuple[np.ndarray, np.ndarray]:
    """Cold start: X along the load curve W = load at a few slips; first crossing, interpolated.

    Taking the first crossing from low slip picks the stable (rising) branch of DP(s), which
    falls again past its peak at high loads.
    """
    slips = np.clip(_SCAN_SLIPS, *slip_bounds)
    m, k = load.shape[0], slips.shape[0]
    f = forces_at_load(np.repeat(load, k), np.tile(slips, m), np.repeat(beta, k), wheel, soil,
                       n_nodes=n_nodes, contact=contact)
    x = _pick(f, quantity).reshape(m, k)
    th = f.theta1_rad.reshape(m, k)
    up = (x[:, :-1] <= target[:, None]) & (x[:, 1:] > target[:, None])
    has = up.any(axis=1)
    i = np.where(has, np.argmax(up, axis=1), np.where(target[:, None] < x[:, :1], 0, k - 2)[:, 0])
    rows = np.arange(m)
    x0, x1 = x[rows, i], x[rows, i + 1]
    a = np.clip((target - x0) / np.where(x1 != x0, x1 - x0, 1.0), 0.0, 1.0)
    # Off the scanned range: start at the nearer end.
    a = np.where(has, a, np.where(target < x[:, 0], 0.0, 1.0))
    s0 = slips[i] + a * (slips[i + 1] - slips[i])
    t0 = th[rows, i] + a * (th[rows, i + 1] - th[rows, i])
    return s0, t0


def solve_slip_and_entry_angle(
    load_N: Any, target: Any, quantity: str, wheel: WheelParams, soil: SoilParams, *,
    slip_guess: Any = None, theta1_guess_rad: Any = None,
    slip_bounds: tuple[float, float] = SLIP_BOUNDS, tol: float = 1e-10, max_iter: int = 40,
    n_nodes: int = N_NODES, slip_angle_rad: Any = 0.0, contact: ContactModel = INDEPENDENT,
) -> SlipSolution:
    """Solve W(θ1, s) = load and X(θ1, s) = target for (s, θ1), X = T or DP [D eqs 23–24].

    Bounded 2-D Newton method: the Jacobian comes from forward differences evaluated in the same
    vectorised call as the residual; steps are clipped to the box ``slip_bounds`` ×
    [1e-4, π/2] rad, and a step that increases the scaled residual is halved back towards the
    previous point. Residuals are scaled by the load (W, DP) and by load·r (T), and convergence
    means a scaled residual norm ≤ ``tol``. Without a guess the start comes from a scan of X along
    the load curve (first crossing from low slip, i.e. the rising branch of DP).

    This is the numerical core of the torque inversion in ``estimation.terramechanics`` and of
    :func:`slip_for_forces`. It expects valid input: load > 0, finite target (callers check).

    Parameters
    ----------
    load_N
        Vertical load(s) W [N], > 0; 1-D array-like (scalars are promoted).
    target
        Torque T [N·m] or drawbar pull DP [N] to match, same length.
    quantity
        ``"torque"`` or ``"drawbar_pull"``.
    wheel, soil
        Wheel and soil parameters.
    slip_guess, theta1_guess_rad
        Optional warm start (both or neither).
    slip_bounds
        Search range of the slip ratio.
    slip_angle_rad, contact
        The wheel's slip angle β [rad] (scalar or one per wheel) and the contact options of
        :func:`wheel_forces`. They matter with ``contact.combined_slip``: the lateral shear
        then takes part of the shear strength, and a wheel slipping sideways makes less
        torque at the same slip ratio (at β = −11° about 0.02 of slip at s = 0.2 on the test
        bed; docs/design.md §5.6). With the independent contact of [D] (the default) β does not
        change W, T or DP.

    Returns
    -------
    SlipSolution
    """
    if quantity not in ("torque", "drawbar_pull"):
        raise ValueError(f"quantity = {quantity!r} must be 'torque' or 'drawbar_pull'")
    load = np.atleast_1d(np.asarray(load_N, dtype=float)).ravel()
    tgt = np.broadcast_to(np.asarray(target, dtype=float), load.shape).astype(float)
    m = load.shape[0]
    beta = np.broadcast_to(np.asarray(slip_angle_rad, dtype=float), load.shape).astype(float)
    lo_s, hi_s = slip_bounds
    if slip_guess is None or theta1_guess_rad is None:
        s, th = _scan_start(load, tgt, quantity, wheel, soil, slip_bounds, n_nodes, beta,
                            contact)
    else:
        s = np.broadcast_to(np.asarray(slip_guess, dtype=float), load.shape).astype(float)
        th = np.broadcast_to(np.asarray(theta1_guess_rad, dtype=float), load.shape).astype(float)
    s = np.clip(np.nan_to_num(s, nan=0.1), lo_s, hi_s)
    th = np.clip(np.nan_to_num(th, nan=0.3), _THETA1_MIN_RAD, THETA1_MAX_RAD)
    sc_x = load * wheel.radius_m if quantity == "torque" else load
    out_w, out_dp, out_t, out_fy, out_th, out_s = (np.zeros(m) for _ in range(6))
    jac = np.zeros((m, 2, 2))
    conv = np.zeros(m, dtype=bool)
    prev_s, prev_th, prev_merit = s.copy(), th.copy(), np.full(m, np.inf)
    act = np.arange(m)
    for _ in range(max_iter):
        sa, ta = s[act], th[act]
        n = act.shape[0]
        hs = np.where(sa + 1e-6 <= hi_s, 1e-6, -1e-6)
        ht = 1e-6 * ta
        ba = beta[act]
        f = wheel_forces(np.concatenate([ta, ta, ta + ht]), np.concatenate([sa, sa + hs, sa]),
                         wheel, soil, np.concatenate([ba, ba, ba]), n_nodes=n_nodes,
                         contact=contact)
        w3, x3 = f.load_N, _pick(f, quantity)
        fw = (w3[:n] - load[act]) / load[act]
        fx = (x3[:n] - tgt[act]) / sc_x[act]
        merit = np.hypot(fw, fx)
        j11 = (w3[n:2 * n] - w3[:n]) / hs / load[act]
        j12 = (w3[2 * n:] - w3[:n]) / ht / load[act]
        j21 = (x3[n:2 * n] - x3[:n]) / hs / sc_x[act]
        j22 = (x3[2 * n:] - x3[:n]) / ht / sc_x[act]
        # Record the state at this iterate (final for the converged ones).
        out_w[act], out_t[act], out_fy[act] = f.load_N[:n], f.torque_Nm[:n], f.lateral_N[:n]
        out_dp[act], out_th[act], out_s[act] = f.drawbar_pull_N[:n], ta, sa
        jac[act] = np.stack([np.stack([j11 * load[act], j12 * load[act]], -1),
                             np.stack([j21 * sc_x[act], j22 * sc_x[act]], -1)], -2)
        done = merit <= tol
        conv[act] = done
        worse = merit > prev_merit[act]
        # Newton step, clipped to the box.
        det = j11 * j22 - j12 * j21
        safe = np.where(det != 0.0, det, 1.0)
        ds = -(j22 * fw - j12 * fx) / safe
        dt = -(-j21 * fw + j11 * fx) / safe
        ns = np.clip(sa + ds, lo_s, hi_s)
        nt = np.clip(ta + dt, _THETA1_MIN_RAD, THETA1_MAX_RAD)
        # Worse than the previous accepted point: go halfway back instead.
        ps, pt = prev_s[act], prev_th[act]
        ns = np.where(worse, 0.5 * (sa + ps), ns)
        nt = np.where(worse, 0.5 * (ta + pt), nt)
        acc = ~worse
        prev_s[act] = np.where(acc, sa, ps)
        prev_th[act] = np.where(acc, ta, pt)
        prev_merit[act] = np.where(acc, merit, prev_merit[act])
        stuck = (np.abs(ns - sa) < 1e-13) & (np.abs(nt - ta) < 1e-13 * ta)
        s[act] = np.where(done, sa, ns)
        th[act] = np.where(done, ta, nt)
        act = act[~(done | stuck)]
        if act.size == 0:
            break
    forces = WheelForces(load_N=out_w, drawbar_pull_N=out_dp, torque_Nm=out_t,
                         lateral_N=out_fy, sinkage_m=wheel.radius_m * (1 - np.cos(out_th)),
                         theta1_rad=out_th)
    return SlipSolution(slip=out_s, theta1_rad=out_th, forces=forces,
                        jacobian=jac, converged=conv)


# Slip-angle range of :func:`slip_for_forces` [rad] (and the default of the force map).
SLIP_ANGLE_MAX_RAD = math.radians(60.0)


def _slip_angle_for_lateral(theta1: np.ndarray, slip: np.ndarray, lateral: np.ndarray,
                            wheel: WheelParams, soil: SoilParams, n_nodes: int,
                            max_iter: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """β with F_y(θ1, s, β) = lateral (1-D arrays); F_y falls monotonically with β.

    Bracketed Newton on β ∈ [−β_max, β_max] with a forward-difference slope from the same
    vectorised call. Returns (β, inside) where ``inside`` is False if the target lies beyond
    F_y(∓β_max) (β is then the bound).
    """
    m = theta1.shape[0]
    lo = np.full(m, -SLIP_ANGLE_MAX_RAD)
    hi = np.full(m, SLIP_ANGLE_MAX_RAD)
    ends = wheel_forces(np.concatenate([theta1, theta1]), np.concatenate([slip, slip]), wheel,
                        soil, np.concatenate([lo, hi]), n_nodes=n_nodes).lateral_N
    f_lo, f_hi = ends[:m], ends[m:]  # f_lo > 0 > f_hi
    inside = (lateral <= f_lo) & (lateral >= f_hi)
    beta = np.where(lateral > f_lo, lo, np.where(lateral < f_hi, hi, 0.0))
    # Start from the linear (small-angle) estimate.
    beta = np.where(inside, np.clip(lateral / np.where(f_hi < 0, f_hi, -1.0) * hi, lo, hi), beta)
    act = np.flatnonzero(inside & (lateral != 0.0))
    beta[inside & (lateral == 0.0)] = 0.0
    scale = np.maximum(np.abs(f_lo), 1e-9)
    for _ in range(max_iter):
        if act.size == 0:
            break
        b, n = beta[act], act.size
        h = 1e-7
        f = wheel_forces(np.concatenate([theta1[act]] * 2), np.concatenate([slip[act]] * 2),
                         wheel, soil, np.concatenate([b, b + h]), n_nodes=n_nodes).lateral_N
        g = f[:n] - lateral[act]
        dg = (f[n:] - f[:n]) / h
        lo[act] = np.where(g > 0.0, np.maximum(lo[act], b), lo[act])
        hi[act] = np.where(g > 0.0, hi[act], np.minimum(hi[act], b))
        done = np.abs(g) <= 1e-10 * scale[act]
        new = b - g / np.where(dg < 0.0, dg, -1.0)
        good = (dg < 0.0) & (new >= lo[act]) & (new <= hi[act])
        new = np.where(good, new, 0.5 * (lo[act] + hi[act]))
        beta[act] = np.where(done, b, new)
        act = act[~done]
    return beta, inside


def slip_for_forces(load_N: Any, drawbar_pull_N: Any, wheel: WheelParams, soil: SoilParams,
                    lateral_N: Any = 0.0, *, n_nodes: int = N_NODES
                    ) -> tuple[Any, Any, Any]:
    """Slip ratio and slip angle at which a wheel under a load delivers given DP and F_y.

    Solves W(θ1, s) = load, DP(θ1, s) = DP_req for (s, θ1) with
    :func:`solve_slip_and_entry_angle` (the rising branch of DP(s): DP peaks and falls again at
    high slip under heavy loads, and the lower slip is returned), then F_y(θ1, s, β) = F_y,req
    for β ∈ [−60°, 60°] (in this model the slip angle does not change W, DP or T).

    Parameters
    ----------
    load_N
        Vertical load [N]. Array-like; broadcasts with the forces.
    drawbar_pull_N
        Required drawbar pull along the wheel's +x axis [N] (negative: braking).
    wheel, soil
        Wheel and soil parameters.
    lateral_N
        Required lateral force along the wheel's +y axis [N] (β < 0 gives F_y > 0).

    Returns
    -------
    slip, slip_angle_rad, ok
        Floats/bool for scalar input, else arrays. ``ok`` is False where the load is not
        positive or an input is not finite (slip and β are then 0.0), or where the demand lies
        beyond what the wheel can deliver inside s ∈ [−0.9, 1], |β| ≤ 60° (the slip is then the
        solver's last iterate and β the bound nearest the demand).
    """
    load, dp, lat = np.broadcast_arrays(np.asarray(load_N, dtype=float),
                                        np.asarray(drawbar_pull_N, dtype=float),
                                        np.asarray(lateral_N, dtype=float))
    shape = load.shape
    load, dp, lat = load.ravel(), dp.ravel(), lat.ravel()
    m = load.shape[0]
    slip, beta, ok = np.zeros(m), np.zeros(m), np.zeros(m, dtype=bool)
    valid = np.isfinite(load) & np.isfinite(dp) & np.isfinite(lat) & (load > 0.0)
    idx = np.flatnonzero(valid)
    if idx.size:
        sol = solve_slip_and_entry_angle(load[idx], dp[idx], "drawbar_pull", wheel, soil,
                                         n_nodes=n_nodes)
        b, inside = _slip_angle_for_lateral(sol.theta1_rad, sol.slip, lat[idx], wheel, soil,
                                            n_nodes)
        slip[idx], beta[idx], ok[idx] = sol.slip, b, sol.converged & inside
    if shape == ():
        return float(slip[0]), float(beta[0]), bool(ok[0])
    return slip.reshape(shape), beta.reshape(shape), ok.reshape(shape)


__all__ = ["WheelForces", "ContactModel", "INDEPENDENT", "wheel_forces", "stresses", "wheel_forces_quad",
           "entry_angle_for_load", "forces_at_load", "SlipSolution", "solve_slip_and_entry_angle",
           "slip_for_forces", "N_NODES", "THETA1_MAX_RAD", "SLIP_BOUNDS", "SLIP_ANGLE_MAX_RAD"]
