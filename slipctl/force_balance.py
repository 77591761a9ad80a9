"""Force balance of a four-wheel rover on a slope: wheel forces → body twist and slips.

For steering angles δ_i, wheel rates ω_i and loads W_i, the body twist x = (v_x, v_y, ω) in the
surface plane is the one at which the four wheels' drawbar pulls DP_i (along each wheel) and
lateral forces F_y,i (across it) balance the in-plane pull of gravity (docs/design.md §8):

    Σ_i R(δ_i) [DP_i, F_y,i]ᵀ + m g_xy = 0                    (2 force equations)
    Σ_i p_i × R(δ_i) [DP_i, F_y,i]ᵀ = 0                         (yaw moment about the CG)

where s_i and β_i follow from x and the commands through the shared kinematics
(:func:`slipctl.kinematics.wheel_slips`, [I eqs 4, 15]) and DP_i, F_y,i from a wheel-force
function. The moment equation is divided by the half wheelbase l so that all three residuals
are forces [N].

The equations are written once, for two uses:

- :func:`balance_residual` evaluates the three residuals on NumPy arrays (a batch of twists, as
  the solver below needs) and on CasADi symbols (the NMPC writes the balance into its NLP with a
  smooth force model of its own). The wheel-force function is passed in.
- :class:`ForceBalanceSolver` finds the twist numerically (Levenberg–Marquardt, warm-started);
  :func:`steady_slip` wraps it for one question: the steady slips for a given slope, heading,
  steering and wheel rates. The simulator adds its disturbances (ground variability, slip
  relaxation, …) on top through the force and slip functions it hands to the solver.

Solver: Levenberg–Marquardt (a damped Newton method), warm-started from the previous solve's
twist and Jacobian (Broyden-updated; recomputed by forward differences, three perturbed twists
in one vectorised call of 12 wheels, when progress stalls). It converges when the residual norm
is below ``tol_rel`` · m g. When it cannot get there (no equilibrium exists: traction is exhausted
and the rover is stuck or sliding), it keeps the least-squares twist closest to rest and flags
``traction_lost`` (docs/design.md §8) — it never invents an equilibrium.

A rover whose wheels are all stopped is taken to be held by its locked wheels (zero twist): a
locked wheel's static friction is not modelled.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from slipctl._backend import clip, ops
from slipctl._validate import check_int, keep_in_range
from slipctl.force_map import ForceMap
from slipctl.kinematics import rover_wheel_offsets, wheel_slips
from slipctl.loads import static_wheel_loads_checked
from slipctl.params import RoverParams, SoilParams, WheelParams
from slipctl.terramechanics import INDEPENDENT, ContactModel, WheelForces, forces_at_load

# Largest wheel slip angle passed to the force model [rad] (tan β grows without bound at 90°).
MAX_SLIP_ANGLE_RAD = math.radians(85.0)

# --- the equations (NumPy and CasADi) ---------------------------------------------------------


@functools.lru_cache(maxsize=16)
def _wrench_maps(offsets_key: tuple[float, ...], half_wheelbase_m: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(A, B), each 4×3: (F_x, F_y, M_z/l) = f_x·A + f_y·B for body-frame wheel forces f_x, f_y.

    Row i of A is (1, 0, −p_yi/l), of B (0, 1, p_xi/l): M_z = Σ p_xi f_yi − p_yi f_xi.
    """
    off = np.array(offsets_key).reshape(4, 2)
    a = np.zeros((4, 3))
    b = np.zeros((4, 3))
    a[:, 0] = 1.0
    a[:, 2] = -off[:, 1] / half_wheelbase_m
    b[:, 1] = 1.0
    b[:, 2] = off[:, 0] / half_wheelbase_m
    a.setflags(write=False)
    b.setflags(write=False)
    return a, b


def wheel_wrench(drawbar_pull_N: Any, lateral_N: Any, steer_rad: Any, offsets: np.ndarray,
                 half_wheelbase_m: float) -> tuple[Any, Any, Any]:
    """Total body-frame force and yaw moment of the four wheels' soil forces.

    F = Σ_i R(δ_i) [DP_i, F_y,i]ᵀ and M = Σ_i p_i × R(δ_i) [DP_i, F_y,i]ᵀ (docs/design.md §8).

    Parameters
    ----------
    drawbar_pull_N, lateral_N
        Wheel-frame forces, wheel axis of 4 (NumPy: last axis; CasADi: 4×1) [N].
    steer_rad
        Steering angles δ_i [rad].
    offsets
        Wheel positions relative to the CG, shape (4, 2) [m].
    half_wheelbase_m
        l [m]; the moment is returned divided by it.

    Returns
    -------
    (F_x, F_y, M_z / l) [N], body quantities (NumPy: the leading axes; CasADi: scalars).
    """
    o = ops(drawbar_pull_N, lateral_N, steer_rad)
    c, s = o.cos(steer_rad), o.sin(steer_rad)
    fx = c * drawbar_pull_N - s * lateral_N
    fy = s * drawbar_pull_N + c * lateral_N
    a, b = _wrench_maps(tuple(np.asarray(offsets, dtype=float).ravel().tolist()),
                        float(half_wheelbase_m))
    if o.name == "casadi":
        import casadi as ca

        w = ca.DM(a.T) @ fx + ca.DM(b.T) @ fy
        return w[0], w[1], w[2]
    w = fx @ a + fy @ b
    return w[..., 0], w[..., 1], w[..., 2]


def balance_residual(vx_mps: Any, vy_mps: Any, yaw_rate_radps: Any, steer_rad: Any,
                     omega_radps: Any, gravity_x_mps2: Any, gravity_y_mps2: Any,
                     rover: RoverParams,
                     wheel_forces: Callable[[Any, Any], tuple[Any, Any]], *,
                     slips: tuple[Any, Any] | None = None,
                     offsets: np.ndarray | None = None) -> tuple[Any, Any, Any]:
    """The three force-balance residuals of a body twist (docs/design.md §8) [N].

    R = (Σ F_x + m g_x, Σ F_y + m g_y, M_z / l) with the wheel forces of the slips that the twist
    and the commands imply: s_i [I eq 15], β_i [I eq 4] from
    :func:`slipctl.kinematics.wheel_slips` (β clipped to ±85° before the force model).

    Works on NumPy arrays — a batch of twists ``vx_mps`` etc. of shape (B,) with wheel quantities
    of shape (4,) or (B, 4) gives residuals of shape (B,) — and on CasADi expressions (body
    quantities scalars, wheel quantities 4×1), so the NMPC can put the same equations into its
    NLP.

    Parameters
    ----------
    vx_mps, vy_mps, yaw_rate_radps
        Body twist in the surface plane [m/s, m/s, rad/s].
    steer_rad, omega_radps
        Actual steering angles [rad] and wheel rates [rad/s].
    gravity_x_mps2, gravity_y_mps2
        In-plane components of gravity in the body frame [m/s²] (the downhill pull).
    rover
        Geometry, mass and wheel (the shearing radius r_s enters the slip ratio).
    wheel_forces
        ``wheel_forces(slip, slip_angle_rad) -> (drawbar_pull_N, lateral_N)`` in the wheel frame
        (sign conventions of :mod:`slipctl.terramechanics`), on the same backend; the loads, the
        soil and any disturbance are the caller's (close over them).
    slips
        ``(slip, slip_angle_rad)`` to use instead of the kinematic slips of the twist (for a
        plant whose force-generating slips lag the kinematic ones, docs/design.md §8).
    offsets
        Wheel positions (4, 2) [m]; default from ``rover``.

    Returns
    -------
    (R_x, R_y, R_m) [N].
    """
    off = rover_wheel_offsets(rover) if offsets is None else offsets
    if slips is None:
        s, beta, _ = wheel_slips(vx_mps, vy_mps, yaw_rate_radps, steer_rad, omega_radps, off,
                                 rover.wheel.shearing_radius_m)
    else:
        s, beta = slips
    o = ops(s, beta)
    beta = clip(o, beta, -MAX_SLIP_ANGLE_RAD, MAX_SLIP_ANGLE_RAD)
    dp, lat = wheel_forces(s, beta)
    fx, fy, mz = wheel_wrench(dp, lat, steer_rad, off, rover.half_wheelbase_m)
    m = rover.mass_kg
    return fx + m * gravity_x_mps2, fy + m * gravity_y_mps2, mz


# --- wheel-force functions for the numerical solver -----------------------------------------


# Forces of the four wheels for a batch: ``fn(load_N, slip, slip_angle_rad, theta1_guess_rad,
# **modifiers)`` with arrays of shape (B, 4) (the guess may be ``None``; modifiers such as
# ``strength`` and ``sinkage_slip`` are (B, 4) arrays, see slipctl.terramechanics.wheel_forces)
# returns :class:`WheelForces` of shape (B, 4).
WheelForceFunction = Callable[..., WheelForces]

# The same for one soil: ``fn(load_N, slip, slip_angle_rad, wheel, soil, theta1_guess_rad,
# **modifiers)``.
SoilForceFunction = Callable[..., WheelForces]


def exact_forces(load_N: np.ndarray, slip: np.ndarray, slip_angle_rad: np.ndarray,
                 wheel: WheelParams, soil: SoilParams, theta1_guess_rad: np.ndarray | None,
                 **modifiers: Any) -> WheelForces:
    """The terramechanics model itself (θ1 solved for each load) as a per-soil force function.

    ``modifiers`` (``strength``, ``sinkage_slip``) go to
    :func:`slipctl.terramechanics.forces_at_load`; the contact is that of [D] with independent
    lateral shear (:class:`ExactForces` takes other contact options).
    """
    return forces_at_load(load_N, slip, slip_angle_rad, wheel, soil,
                          theta1_guess_rad=theta1_guess_rad, **modifiers)


class ExactForces:
    """The exact per-soil force function with given contact options (combined slip,
    bulldozing; :class:`slipctl.terramechanics.ContactModel`)."""

    def __init__(self, contact: ContactModel = INDEPENDENT) -> None:
        self.contact = contact

    def __call__(self, load_N: np.ndarray, slip: np.ndarray, slip_angle_rad: np.ndarray,
                 wheel: WheelParams, soil: SoilParams, theta1_guess_rad: np.ndarray | None,
                 **modifiers: Any) -> WheelForces:
        return forces_at_load(load_N, slip, slip_angle_rad, wheel, soil,
                              theta1_guess_rad=theta1_guess_rad, contact=self.contact,
                              **modifiers)


@functools.lru_cache(maxsize=32)
def shared_force_map(wheel: WheelParams, soil: SoilParams, contact: ContactModel,
                     sensitivities: bool, load_scale_N: float | None = None) -> ForceMap:
    """A :class:`~slipctl.force_map.ForceMap`, built once per process for these arguments.

    ``load_scale_N`` (a typical wheel load) sets a load grid of 16 geometric steps from 0.1 to 3
    times it instead of the default 5–250 N; ``None`` keeps the default grid.
    """
    loads = None if load_scale_N is None else np.geomspace(0.1, 3.0, 16) * load_scale_N
    return ForceMap(wheel, soil, loads_N=loads, contact=contact, sensitivities=sensitivities)


class TabulatedForces:
    """The fast per-soil force function: :class:`slipctl.force_map.ForceMap` tables, one per
    (wheel, soil).

    Each table is built on first use and kept (:func:`shared_force_map`, once per process).
    Accuracy against the exact model: ``slipctl.force_map.ERROR_BOUND`` (≤ 0.5 % of the load for
    DP and F_y on the default grids), plus ``SENSITIVITY_ERROR_BOUND`` where the strength or
    sinkage-slip modifiers are used.

    Parameters
    ----------
    contact
        Contact options of the tabulated model.
    sensitivities
        Build the tables that let the map follow the ``strength`` and ``sinkage_slip``
        modifiers (needed when they are passed).
    load_scale_N
        Typical wheel load for the table's load grid (see :func:`shared_force_map`); ``None``
        for the default grid.
    """

    def __init__(self, contact: ContactModel = INDEPENDENT, sensitivities: bool = False,
                 load_scale_N: float | None = None) -> None:
        self.contact = contact
        self.sensitivities = sensitivities
        self.load_scale_N = None if load_scale_N is None else float(load_scale_N)
        self._maps: dict[tuple[WheelParams, SoilParams], ForceMap] = {}

    def force_map(self, wheel: WheelParams, soil: SoilParams) -> ForceMap:
        """The table of (wheel, soil), built on first use."""
        key = (wheel, soil)
        fm = self._maps.get(key)
        if fm is None:
            if self.contact == INDEPENDENT and not self.sensitivities \
                    and self.load_scale_N is None:
                fm = ForceMap(wheel, soil)  # the plant before realism: as it always was
            else:
                fm = shared_force_map(wheel, soil, self.contact, self.sensitivities,
                                      self.load_scale_N)
            self._maps[key] = fm
        return fm

    def __call__(self, load_N: np.ndarray, slip: np.ndarray, slip_angle_rad: np.ndarray,
                 wheel: WheelParams, soil: SoilParams, theta1_guess_rad: np.ndarray | None,
                 **modifiers: Any) -> WheelForces:
        return self.force_map(wheel, soil).evaluate(load_N, slip, slip_angle_rad, **modifiers)


def forces_per_soil(fn: SoilForceFunction, wheel: WheelParams,
                    soils: Sequence[SoilParams]) -> WheelForceFunction:
    """A :class:`WheelForceFunction` for four wheels, each column on its own soil.

    ``fn(load, slip, slip_angle, wheel, soil, theta1_guess, **modifiers)`` is called once per
    distinct soil (once in all when the four wheels share one); modifier arrays are split by
    column like the rest.
    """
    first = soils[0]
    if all(sl is first or sl == first for sl in soils):
        def same(load: np.ndarray, s: np.ndarray, beta: np.ndarray,
                 guess: np.ndarray | None, **modifiers: Any) -> WheelForces:
            return fn(load, s, beta, wheel, first, guess, **modifiers)
        return same
    groups = [(sl, np.array([x is sl or x == sl for x in soils]))
              for sl in {id(x): x for x in soils}.values()]

    def mixed(load: np.ndarray, s: np.ndarray, beta: np.ndarray,
              guess: np.ndarray | None, **modifiers: Any) -> WheelForces:
        out = {k: np.zeros(s.shape) for k in WheelForces.__slots__}
        mods = {k: np.broadcast_to(v, s.shape) for k, v in modifiers.items() if v is not None}
        for sl, cols in groups:
            f = fn(load[:, cols], s[:, cols], beta[:, cols], wheel, sl,
                   None if guess is None else guess[:, cols],
                   **{k: v[:, cols] for k, v in mods.items()})
            for k in out:
                out[k][:, cols] = getattr(f, k)
        return WheelForces(**out)
    return mixed


# --- the numerical solver ---------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class BalanceSolverConfig:
    """Settings of :class:`ForceBalanceSolver`.

    Attributes
    ----------
    tol_rel
        Convergence: residual norm ≤ tol_rel · m g.
    traction_lost_rel
        A final residual above traction_lost_rel · m g means no equilibrium exists.
    max_iter
        Largest number of Levenberg–Marquardt iterations per solve.
    fd_step_mps
        Forward-difference step of the velocity components [m/s] (the yaw rate uses it divided
        by the half wheelbase).
    stuck_regularisation
        Weight of the pull toward rest when no equilibrium exists: the twist minimises
        |R|² + (w · m g · |v| / v_ref)² with w this value and v_ref = r_s · max|ω|.
    max_step_rel
        Trust region: one iteration moves the twist (v_x, v_y, l·ω) by at most this many v_ref.
    max_speed_rel
        Admissible twists: |v| and l·|ω| at most this many v_ref (a wheel skidding at s = −0.8
        travels at 5 times its rim speed). Far from the wheels' speeds the forces saturate and
        the residual flattens, and without these bounds a near-singular step can land on a
        spurious "balance" of saturated forces at an absurd speed; a balance that needs more
        counts as no balance (``traction_lost``).
    """

    tol_rel: float = 1e-4
    traction_lost_rel: float = 1e-3
    max_iter: int = 30
    fd_step_mps: float = 1e-7
    stuck_regularisation: float = 1e-3
    max_step_rel: float = 2.0
    max_speed_rel: float = 6.0

    def __post_init__(self) -> None:
        o = "BalanceSolverConfig"
        keep_in_range(self, o, "max_step_rel", 0.0, 1e3, lo_open=True)
        keep_in_range(self, o, "max_speed_rel", 1.0, 1e3)
        keep_in_range(self, o, "tol_rel", 0.0, 1e-2, lo_open=True)
        keep_in_range(self, o, "traction_lost_rel", self.tol_rel, 1.0)
        object.__setattr__(self, "max_iter", check_int(o, "max_iter", self.max_iter, 1, 1000))
        keep_in_range(self, o, "fd_step_mps", 0.0, 1e-3, lo_open=True)
        keep_in_range(self, o, "stuck_regularisation", 0.0, 1.0, lo_open=True)


@dataclass(frozen=True, slots=True)
class BalanceProblem:
    """One force-balance question.

    Attributes
    ----------
    rover
        Rover parameters.
    steer_rad, omega_radps
        Actual steering angles [rad] and wheel rates [rad/s], shape (4,).
    load_N
        Normal load of each wheel [N], shape (4,).
    gravity_body_mps2
        Gravity in the body frame, shape (3,) (or (2,): only x, y are used) [m/s²].
    """

    rover: RoverParams
    steer_rad: np.ndarray
    omega_radps: np.ndarray
    load_N: np.ndarray
    gravity_body_mps2: np.ndarray


@dataclass(frozen=True, slots=True)
class BalanceSolution:
    """Body twist of a force balance and the wheel quantities at it.

    Attributes
    ----------
    vx_mps, vy_mps, yaw_rate_radps
        Body twist in the surface plane.
    slip_ratio, slip_angle_rad
        The slips the forces were evaluated at, shape (4,) (the kinematic slips of the twist
        unless the caller passed a slip function); β unclipped.
    forces
        :class:`WheelForces` at the solution (shape (4,) arrays).
    traction_lost
        True if no equilibrium exists (the twist is then the least-squares one closest to rest).
    residual_N
        Norm of the remaining force residual [N].
    iterations
        Levenberg–Marquardt iterations used.
    """

    vx_mps: float
    vy_mps: float
    yaw_rate_radps: float
    slip_ratio: np.ndarray
    slip_angle_rad: np.ndarray
    forces: WheelForces
    traction_lost: bool
    residual_N: float
    iterations: int


# Twists (B, 3) → force-generating slips (s, β), each (B, 4), optionally with a dict of modifier
# arrays for the force function as a third element.
SlipFunction = Callable[[np.ndarray], tuple[Any, ...]]


def _zero_forces() -> WheelForces:
    z = np.zeros(4)
    return WheelForces(z, z.copy(), z.copy(), z.copy(), z.copy(), z.copy())


class WarmStart(NamedTuple):
    """A :class:`ForceBalanceSolver`'s warm start (:meth:`ForceBalanceSolver.warm_start`)."""

    last: BalanceSolution | None
    jacobian: np.ndarray | None
    theta1_rad: np.ndarray | None
    gravity_xy_mps2: np.ndarray | None


class ForceBalanceSolver:
    """Numerical solver of the force balance, warm-started from its previous solve.

    Parameters
    ----------
    config
        Solver settings.

    The solver remembers the last twist, Jacobian, entry angles and in-plane gravity so that
    consecutive solves along a trajectory (a simulator's steps) start close to the answer; call
    :meth:`reset` before an unrelated problem (or use a fresh solver).
    """

    def __init__(self, config: BalanceSolverConfig | None = None) -> None:
        self.config = config or BalanceSolverConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the warm start."""
        self._last: BalanceSolution | None = None
        self._gravity_xy: np.ndarray | None = None
        self._offsets_for: object = None
        self._offsets_cache = np.zeros((4, 2))
        self._theta1: np.ndarray | None = None
        self._jac: np.ndarray | None = None

    @property
    def last(self) -> BalanceSolution | None:
        """The last solution returned (``None`` after :meth:`reset`)."""
        return self._last

    def warm_start(self) -> WarmStart:
        """What the next solve starts from: the last solution, its Jacobian, the wheels' entry
        angles and the in-plane gravity it was solved for. Hand it to
        :meth:`restore_warm_start` to solve variants of one problem from the same point."""
        return WarmStart(self._last, self._jac, self._theta1, self._gravity_xy)

    def restore_warm_start(self, state: WarmStart) -> None:
        """Start the next solve from ``state`` (taken by :meth:`warm_start`).

        The force balance can have more than one root near saturated wheels (slip ratios of
        0.6 and more): a search over a family of problems (e.g. over wheel rates) that
        warm-starts each solve from the previous *trial* can wander onto another root, a twist
        the body cannot reach within a step. Restarting each trial from the same state keeps
        them all on the root continuous with the trajectory.
        """
        self._last, self._jac, self._theta1, self._gravity_xy = state

    # -- the residual, vectorised over a batch of twists --------------------------------------

    def _offsets(self, rover: RoverParams) -> np.ndarray:
        if self._offsets_for is not rover:
            self._offsets_cache = rover_wheel_offsets(rover)
            self._offsets_for = rover
        return self._offsets_cache

    def _residual(self, p: BalanceProblem, forces: WheelForceFunction, slip_fn: SlipFunction | None,
                  twists: np.ndarray) -> tuple[np.ndarray, WheelForces, np.ndarray, np.ndarray]:
        """Residuals (B, 3), forces and slips of each twist of ``twists`` (B, 3)."""
        off = self._offsets(p.rover)
        mods: dict[str, np.ndarray] = {}
        if slip_fn is None:
            s, beta, _ = wheel_slips(twists[:, 0], twists[:, 1], twists[:, 2], p.steer_rad,
                                     p.omega_radps, off, p.rover.wheel.shearing_radius_m)
        else:
            out = slip_fn(twists)
            s, beta = out[0], out[1]
            if len(out) > 2:
                mods = out[2]
        load = np.broadcast_to(p.load_N, s.shape)
        guess = None if self._theta1 is None else np.broadcast_to(self._theta1, s.shape)
        got: list[WheelForces] = []
        # The force model is written for a wheel driving forwards. A wheel turning backwards
        # is one driving forwards in the mirror of its own longitudinal axis: the same slip
        # ratio (its definition is symmetric), the slip angle of the mirrored velocity (−β,
        # β being atan(v_lat / v_long) with v_long < 0), and its drawbar pull and torque
        # reversed, its lateral force and sinkage as they are.
        back = np.asarray(p.omega_radps, float) < 0.0
        sgn = np.where(back, -1.0, 1.0)

        def fw(s_: np.ndarray, b_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            if not back.any():
                f = forces(load, s_, b_, guess, **mods)
            else:
                m = forces(load, s_, b_ * sgn, guess, **mods)
                f = WheelForces(m.load_N, m.drawbar_pull_N * sgn, m.torque_Nm * sgn, m.lateral_N,
                                m.sinkage_m, m.theta1_rad)
            got.append(f)
            return f.drawbar_pull_N, f.lateral_N

        g = p.gravity_body_mps2
        rx, ry, rm = balance_residual(twists[:, 0], twists[:, 1], twists[:, 2], p.steer_rad,
                                      p.omega_radps, g[0], g[1], p.rover, fw, slips=(s, beta),
                                      offsets=off)
        return np.stack([rx, ry, rm], axis=-1), got[0], s, beta

    def wrench(self, p: BalanceProblem, drawbar_pull_N: np.ndarray,
               lateral_N: np.ndarray) -> np.ndarray:
        """(F_x, F_y, M_z / l) of wheel-frame forces (4,) under the problem's steering [N]."""
        return np.array(wheel_wrench(drawbar_pull_N, lateral_N, p.steer_rad,
                                     self._offsets(p.rover), p.rover.half_wheelbase_m))

    # -- the solve ------------------------------------------------------------------------

    def _initial_twist(self, p: BalanceProblem) -> np.ndarray:
        r_s = p.rover.wheel.shearing_radius_m
        v = r_s * np.mean(p.omega_radps * np.cos(p.steer_rad)) * 0.8
        return np.array([v, 0.0, 0.0])

    def solve(self, problem: BalanceProblem, forces: WheelForceFunction, *,
              slips: SlipFunction | None = None,
              residual_change_N: np.ndarray | None = None) -> BalanceSolution:
        """Body twist at which the wheel forces balance gravity.

        Parameters
        ----------
        problem
            Rover, commands, loads and gravity.
        forces
            Forces of the four wheels (:class:`WheelForceFunction`; :func:`forces_per_soil`
            builds one from :func:`exact_forces` or :class:`TabulatedForces`).
        slips
            Optional map from twists (B, 3) to the force-generating slips (s, β), each (B, 4);
            default: the kinematic slips of the twist [I eqs 4, 15].
        residual_change_N
            Known change of the residual at the previous twist since the previous solve, beyond
            the change of gravity (which the solver accounts for itself), e.g. from a change of
            ground strength; used only to predict the warm start.

        Returns
        -------
        BalanceSolution
        """
        cfg = self.config
        p = problem
        if np.all(np.abs(p.omega_radps) < 1e-9):
            self._theta1 = None
            self._jac = None
            zero = np.zeros(4)
            self._last = BalanceSolution(0.0, 0.0, 0.0, zero, zero.copy(), _zero_forces(), False,
                                         0.0, 0)
            return self._last
        prev = self._last
        # A rover at rest is no warm start: the slip angles are undefined at zero twist (the
        # wheel's velocity has no direction), so differences taken there are meaningless, and
        # the start from rest solves from the rolling guess as a first solve does.
        warm = (prev is not None and not prev.traction_lost
                and (prev.vx_mps, prev.vy_mps, prev.yaw_rate_radps) != (0.0, 0.0, 0.0))
        x0 = (np.array([prev.vx_mps, prev.vy_mps, prev.yaw_rate_radps])
              if warm and prev is not None else self._initial_twist(p))
        g_xy = np.asarray(p.gravity_body_mps2[:2], float)
        if warm and prev is not None and self._jac is not None and self._gravity_xy is not None:
            # Predictor: the residual moves with the in-plane gravity by exactly m Δg (and by any
            # change the caller knows of); one Newton step on the last Jacobian absorbs it
            # before any force evaluation.
            dres = np.zeros(3)
            dres[:2] = p.rover.mass_kg * (g_xy - self._gravity_xy)
            if residual_change_N is not None:
                dres += residual_change_N
            try:
                x0 = x0 - np.linalg.solve(self._jac, dres)
            except np.linalg.LinAlgError:
                pass
        self._gravity_xy = g_xy
        weight = p.rover.mass_kg * p.rover.gravity_mps2
        x, norm, f_x, sb, it, jac = self._levenberg_marquardt(p, forces, slips, x0,
                                                              self._jac if warm else None, 0.0)
        lost = norm > cfg.traction_lost_rel * weight
        if lost:
            # No equilibrium: the residual is flat where the wheels' forces saturate, so a plain
            # least-squares twist is ill-determined. Take the least-squares twist closest to
            # rest (a small Tikhonov term, started from rest): a rover whose wheels cannot
            # balance the load stays stuck unless gravity drags it along.
            x, _, f_x, sb, it2, _ = self._levenberg_marquardt(p, forces, slips, np.zeros(3), None,
                                                              cfg.stuck_regularisation)
            res, _, _ = self._single(p, forces, slips, x)
            norm = float(np.linalg.norm(res))
            it += it2
        self._jac = None if lost else jac
        self._theta1 = None if lost else np.asarray(f_x.theta1_rad).copy()
        self._last = BalanceSolution(
            float(x[0]), float(x[1]), float(x[2]), slip_ratio=np.asarray(sb[0], float).copy(),
            slip_angle_rad=np.asarray(sb[1], float).copy(),
            forces=WheelForces(*(np.asarray(getattr(f_x, k), float).copy()
                                 for k in WheelForces.__slots__)),
            traction_lost=bool(lost), residual_N=norm, iterations=it)
        return self._last

    def _levenberg_marquardt(self, p: BalanceProblem, forces: WheelForceFunction,
                             slip_fn: SlipFunction | None, x: np.ndarray, jac: np.ndarray | None,
                             reg: float) -> tuple[np.ndarray, float, WheelForces,
                                                  tuple[np.ndarray, np.ndarray], int,
                                                  np.ndarray | None]:
        """Minimise |R(x)|² + |reg·m g·x/v_ref|² from ``x`` (``jac``: a Jacobian to start with).

        Returns (x, |R| of the minimised residual, forces and slips at x, iterations, Jacobian).
        """
        cfg = self.config
        rover = p.rover
        weight = rover.mass_kg * rover.gravity_mps2
        tol = cfg.tol_rel * weight
        h = cfg.fd_step_mps * np.array([1.0, 1.0, 1.0 / rover.half_wheelbase_m])
        v_ref = rover.wheel.shearing_radius_m * max(float(np.max(np.abs(p.omega_radps))), 1e-3)
        scale = reg * weight / v_ref * np.array([1.0, 1.0, rover.half_wheelbase_m])
        metric = np.array([1.0, 1.0, rover.half_wheelbase_m])
        max_step = cfg.max_step_rel * v_ref
        max_speed = cfg.max_speed_rel * v_ref
        max_rate = max_speed / rover.half_wheelbase_m

        def aug(res: np.ndarray, x_: np.ndarray) -> np.ndarray:
            return np.concatenate([res, scale * x_]) if reg > 0 else res

        def aug_j(j: np.ndarray) -> np.ndarray:
            return np.vstack([j, np.diag(scale)]) if reg > 0 else j

        res_x, f_x, sb_x = self._single(p, forces, slip_fn, x)
        r_x = aug(res_x, x)
        norm = float(np.linalg.norm(r_x))
        # The Jacobian changes slowly from step to step: reuse the last one (with Broyden
        # updates) and recompute it by finite differences only when progress stalls.
        fresh = False
        mu = 1e-6
        it = 0
        while norm > tol and it < cfg.max_iter:
            it += 1
            if jac is None:
                jac = self._fd_jacobian(p, forces, slip_fn, x, res_x, h)
                fresh = True
            ja = aug_j(jac)
            jtj = ja.T @ ja
            step = -np.linalg.solve(jtj + mu * np.diag(np.diag(jtj) + 1e-12), ja.T @ r_x)
            size = float(np.linalg.norm(step * metric))
            if size > max_step:
                step = step * (max_step / size)
            trial = x + step
            speed = math.hypot(trial[0], trial[1])
            if speed > max_speed:
                trial[:2] *= max_speed / speed
            if abs(trial[2]) > max_rate:
                trial[2] = math.copysign(max_rate, trial[2])
            step = trial - x
            res_t, f_t, sb_t = self._single(p, forces, slip_fn, trial)
            r_t = aug(res_t, trial)
            norm_t = float(np.linalg.norm(r_t))
            if norm_t < norm:
                jac = jac + np.outer(res_t - res_x - jac @ step, step) / float(step @ step)
                slow = norm_t > 0.5 * norm
                x, res_x, r_x, f_x, sb_x, norm = trial, res_t, r_t, f_t, sb_t, norm_t
                mu = max(mu / 5.0, 1e-9)
                if slow and not fresh:
                    jac = None
                fresh = False
            elif not fresh:
                jac = None  # a stale Jacobian: recompute before damping
            else:
                mu *= 8.0
                if mu > 1e8:
                    break
        return x, float(np.linalg.norm(res_x)), f_x, sb_x, it, jac

    def _single(self, p: BalanceProblem, forces: WheelForceFunction,
                slip_fn: SlipFunction | None, x: np.ndarray
                ) -> tuple[np.ndarray, WheelForces, tuple[np.ndarray, np.ndarray]]:
        res, f, s, beta = self._residual(p, forces, slip_fn, x[None, :])
        return res[0], WheelForces(f.load_N[0], f.drawbar_pull_N[0], f.torque_Nm[0],
                                   f.lateral_N[0], f.sinkage_m[0], f.theta1_rad[0]), (s[0], beta[0])

    def _fd_jacobian(self, p: BalanceProblem, forces: WheelForceFunction,
                     slip_fn: SlipFunction | None, x: np.ndarray, res_x: np.ndarray,
                     h: np.ndarray) -> np.ndarray:
        """Forward-difference Jacobian: the three perturbed twists in one vectorised call."""
        res, _, _, _ = self._residual(p, forces, slip_fn, x + np.diag(h))
        return (res - res_x).T / h


# --- the steady slip of a rover on a plane ------------------------------------------------


def plane_gravity_body(slope_rad: float, downhill_body_rad: float,
                       gravity_mps2: float) -> np.ndarray:
    """Gravity in the body frame of a rover standing on a plane [m/s²], shape (3,).

    ``downhill_body_rad`` is the direction of steepest descent in the body's surface-plane frame,
    measured from body x toward body y (−π/2: the slope falls to the rover's right, the paper's
    side-slope traverse).
    """
    g_in = gravity_mps2 * math.sin(slope_rad)
    return np.array([g_in * math.cos(downhill_body_rad), g_in * math.sin(downhill_body_rad),
                     -gravity_mps2 * math.cos(slope_rad)])


def steady_slip(rover: RoverParams, soil: SoilParams, slope_rad: float,
                downhill_body_rad: float, steer_rad: Any, omega_radps: Any, *,
                forces: SoilForceFunction = exact_forces,
                config: BalanceSolverConfig | None = None) -> BalanceSolution:
    """Steady slips of a rover on a plane for given steering and wheel rates.

    Static wheel loads on the slope (:func:`slipctl.loads.static_wheel_loads_checked`), then the
    force balance solved cold. The returned solution's ``slip_ratio`` and ``slip_angle_rad``
    are s_i [I eq 15] and β_i [I eq 4]; β0 [I eq 1] is atan(v_y / v_x) of its twist.

    Parameters
    ----------
    rover, soil
        Rover and soil (all four wheels on it).
    slope_rad
        Slope angle α [rad].
    downhill_body_rad
        Downhill direction in the body frame (see :func:`plane_gravity_body`) [rad].
    steer_rad, omega_radps
        Steering angles [rad] and wheel rates [rad/s]; scalars or (4,).
    forces
        Per-soil force function: :func:`exact_forces` (default) or a :class:`TabulatedForces`.
    config
        Solver settings.
    """
    g = plane_gravity_body(slope_rad, downhill_body_rad, rover.gravity_mps2)
    loads, _ = static_wheel_loads_checked(rover, g)
    steer = np.broadcast_to(np.asarray(steer_rad, dtype=float), (4,)).copy()
    omega = np.broadcast_to(np.asarray(omega_radps, dtype=float), (4,)).copy()
    problem = BalanceProblem(rover, steer, omega, loads, g)
    return ForceBalanceSolver(config).solve(problem, forces_per_soil(forces, rover.wheel,
                                                                     (soil,) * 4))


__all__ = ["MAX_SLIP_ANGLE_RAD", "wheel_wrench", "balance_residual", "WheelForceFunction",
           "SoilForceFunction", "exact_forces", "ExactForces", "shared_force_map",
           "TabulatedForces", "forces_per_soil",
           "BalanceSolverConfig", "BalanceProblem", "BalanceSolution", "ForceBalanceSolver",
           "WarmStart", "plane_gravity_body", "steady_slip"]
