"""Nonlinear model-predictive path following over the four-wheel slip model (docs/design.md §10).

The model is the four-wheel kinematics with slip of [I eqs 1, 4–8] as written once in
:mod:`slipctl.kinematics`:

- states x = (progress p, lateral error l_e, heading error θ_e, steering angles δ_1..δ_4),
- inputs u = (steering rates δ̇_1..δ̇_4, wheel rates ω_1..ω_4, slip slack σ),
- each wheel moves at v_long = r_s ω (1 − s) [D eq 7] along its heading and v_lat = v_long tan β
  across it (:func:`~slipctl.kinematics.wheel_velocities_from_slips`); the body twist
  (v_x, v_y, ω_z) is the least-squares rigid motion of the four wheel velocities
  (:func:`~slipctl.kinematics.twist_from_wheel_velocities`) and its residual measures the wheels
  fighting each other;
- path-frame error dynamics with the path curvature κ as a stage parameter:
  ṗ = (v_x cos θ_e − v_y sin θ_e)/(1 − κ l_e), l̇_e = v_x sin θ_e + v_y cos θ_e,
  θ̇_e = ω_z − κ ṗ.

Slip over the horizon is ``"hold"``: the slip ratios and slip angles of the current
:class:`~slipctl.types.SlipState` for every stage (they are stage parameters, so a caller may
also pass a time-varying forecast).

The optimal control problem is built once per process and structure (horizon, step, solver,
integrator) with ``casadi.nlpsol`` on SX with ``expand=True``, laid out stage by stage
[x0, u0, x1, u1, …, xN] with gap constraints x_{k+1} − F(x_k, u_k) = 0, as FATROP's structure
detection needs. The initial state, the previous input, the path preview, the slips, the
weights and the terminal weight are parameters; limits are variable bounds. A weight change or a
new episode therefore reuses the built solver.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import math
import os
import pathlib
import re
import shutil
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path as Path_
from typing import Any, Literal

import casadi as ca
import numpy as np

from slipctl._validate import check_int, check_range
from slipctl.controllers import _inputs
from slipctl.controllers.paper import SLIP_ANGLE_SOURCES, SlipCompensationController
from slipctl.errors import ConfigError
from slipctl.force_balance import balance_residual, plane_gravity_body
from slipctl.kinematics import (
    rover_wheel_offsets,
    slip_angle,
    slip_limited_speed,
    slip_limited_wheel_rate,
    twist_from_wheel_velocities,
    wheel_slips,
    wheel_velocities,
    wheel_velocities_from_slips,
    wrap_angle,
)
from slipctl.loads import gravity_direction_from_attitude, static_wheel_loads_checked
from slipctl.params import PaperGains, RoverParams, SoilParams, WheelParams
from slipctl.path import Path, PathPoint
from slipctl.smooth_forces import smooth_force_model
from slipctl.terramechanics import INDEPENDENT, ContactModel
from slipctl.types import (
    STATUS_DEGRADED,
    STATUS_FALLBACK,
    STATUS_INVALID_INPUT,
    STATUS_OK,
    STATUS_SOLVER_FAILED,
    STATUS_TIME_BUDGET,
    SlipState,
    StepInfo,
    VehicleState,
    WheelCommand,
)

_DATACLASS = dict(frozen=True, slots=True, kw_only=True)

#: Owed steps of the fallback law kept for its next command (``NMPCController._law_command``):
#: the step itself, the one before (the law's held steering) and the one before that (the θ̇_e
#: memory of the one before).
_LAW_REPLAY = 3

NXC = 7  # the model's own states: p, l_e, θ_e, δ1..δ4
NX = NXC + 8  # ... and the previous input (δ̇, ω), so that input changes are stage-wise costs
NT = 6   # terminal cost on l_e, θ_e, δ1..δ4
NU_HOLD = 8   # δ̇1..δ̇4, ω1..ω4
SOLVERS = ("ipopt", "fatrop", "sqp-rti")
SLIP_MODES = ("hold", "predict")
NS = 15  # stage parameters: κ, s(4), β(4), in-plane gravity (g_x, g_y), loads W(4)
INTEGRATORS = ("rk4", "euler")
QP_SOLVERS = ("osqp", "qrqp", "qpoases", "daqp", "proxqp", "hpipm")

#: Below this fraction of the reference speed the current twist is no start for predict mode's
#: twist variables (a cold start from rest): the body driving at the reference speed is.
COLD_START_SPEED_FRACTION = 0.1
#: Compiler flags of a ``jit`` build unless NMPCOptions.jit_flags says otherwise.
JIT_DEFAULT_FLAGS = ("-O1",)
#: Compilers tried, in order, when NMPCOptions.jit_compiler is None.
JIT_COMPILERS = ("cc", "gcc")
# The compiler and its flags reach a shell: single words of a plain alphabet only.
_FLAG = re.compile(r"-[A-Za-z0-9_=.,+:-]+")
_COMMAND = re.compile(r"[A-Za-z0-9_./+-]+")

# Order of the weights in the parameter vector (NMPCWeights fields).
_WEIGHT_NAMES = ("lateral", "heading", "vehicle_slip", "speed", "steer_rate", "steer_rate_change",
                 "omega_change", "residual", "slip_slack", "terminal")


@dataclass(**_DATACLASS)
class NMPCWeights:
    """Cost weights of the NMPC (docs/design.md §10). All ≥ 0; each term is summed over the stages
    and multiplied by the step length, so the weights do not depend on the horizon's resolution.

    Attributes
    ----------
    lateral
        On l_e² [1/m²].
    heading
        On θ_e² [1/rad²].
    vehicle_slip
        On β0² [1/rad²] (vehicle slip angle [I eq 1]).
    speed
        On (ṗ − v_ref)², the progress speed against its reference [s²/m²].
    steer_rate
        On Σ δ̇_i² [s²/rad²].
    steer_rate_change
        On Σ (δ̇_i,k − δ̇_i,k−1)² [s²/rad²].
    omega_change
        On Σ (ω_i,k − ω_i,k−1)² [s²/rad²].
    residual
        On the squared least-squares residual of the body twist (wheels fighting) [s²/m²].
    slip_slack
        On σ² + σ, σ ≥ 0 the excess of the predicted slip over ``NMPCOptions.slip_max``.
    terminal
        Scale of the terminal cost from the discrete LQR of the linearised error dynamics (of
        the kinematic model at zero slip, in either slip mode, docs/design.md §10.3).
    """

    lateral: float = 2.0e4
    heading: float = 400.0
    vehicle_slip: float = 400.0
    speed: float = 2.0e4
    steer_rate: float = 1.0
    steer_rate_change: float = 1.0
    omega_change: float = 2.0
    residual: float = 2.0e4
    slip_slack: float = 1.0e3
    terminal: float = 1.0

    def __post_init__(self) -> None:
        for name in _WEIGHT_NAMES:
            object.__setattr__(self, name, check_range("NMPCWeights", name, getattr(self, name),
                                                       0.0, 1e9))

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in _WEIGHT_NAMES], dtype=float)


@dataclass(**_DATACLASS)
class NMPCOptions:
    """Settings of :class:`NMPCController`.

    Attributes
    ----------
    horizon
        Number of stages N.
    dt_s
        Stage length [s]; choose the control period (the warm start shifts by one stage).
    solver
        ``"ipopt"`` (reference), ``"fatrop"`` (structure-exploiting interior point; ``hold``
        only: it can fail to return from a solve of the ``predict`` problem, so that
        combination is refused) or ``"sqp-rti"`` (one SQP iteration per step, a real-time
        iteration).
    qp_solver
        QP solver of ``"sqp-rti"`` (a QP solver shipped with CasADi).
    integrator
        ``"euler"`` (one explicit Euler step per stage) or ``"rk4"`` (one classical
        Runge–Kutta step per stage; more accurate within a stage, about twice the solve time).
    slip_mode
        ``"hold"``: the slips of the current estimate over the whole horizon; ``"predict"``:
        the body twist of each stage is a decision variable held to the force balance of
        :mod:`slipctl.force_balance` with the smooth force model of
        :mod:`slipctl.smooth_forces` (the controller's own wheel and soil), at the loads and
        downhill pull of the stage's predicted heading; slips follow from that twist.
    soil, wheel
        The controller's own soil and wheel for ``"predict"`` (``wheel`` ``None``: the rover's).
    combined_slip, bulldozing
        Contact options of that model (:class:`slipctl.terramechanics.ContactModel`): the shear
        strength shared by the longitudinal and lateral slip, and the side-wall bulldozing
        resistance. With combined slip a wheel steered against a sideslip loses drawbar pull as
        its slip angle grows: on a steep slope steering uphill raises the slip without holding
        the rover on its line, which the contact of [D] alone does not show (docs/design.md
        §10.3).
    slope_deg, downhill_deg
        The slope the controller assumes when the vehicle state carries no attitude: its angle
        and the world direction in which it falls [deg] (``"predict"`` only).
    v_ref_mps
        Reference progress speed [m/s]; ``None``: the fallback law's v_d.
    slip_max
        Soft bound on the predicted slip ratio (the MER limit 0.4).
    slow_on_slip
        Track a slower speed while the estimated mean slip exceeds ``slip_max``:
        v_ref (1 − s̄)/(1 − s_max) (:func:`slipctl.kinematics.slip_limited_speed`), so that the
        wheels turn no faster than reaching v_ref at the slip limit needs. Off, the speed term
        asks for ever faster wheels as the slip grows, up to ``omega_max_radps`` — on the
        rover's motors their no-load speed, where they give no torque (docs/design.md §10.3).
    wheel_rate_cap
        ``hold`` only: bound the wheel rates of each step by the rate at which the outermost
        wheel, on the sharpest curvature of the preview, reaches the reference speed at the slip
        limit (:func:`slipctl.kinematics.slip_limited_wheel_rate`; 1.43 rad/s for the test bed on
        a straight path). Held slip makes a faster wheel only faster; on loose soil beyond the
        slip limit it digs in. On the EKF-fed acceptance runs it more than halved the error on
        the arc, and at 15° took the finished runs from 4 to 7 of 10 (docs/design.md §10.3).
        ``predict`` models how the slip grows with the wheel rate and is not capped.
    steer_rate_limit_radps, omega_max_radps
        Limits |δ̇| ≤ δ̇_max [rad/s] and 0 ≤ ω ≤ ω_max [rad/s]; ``None``: the rover's
        (``RoverParams.steer_rate_limit_radps``, ``omega_limit_radps``). They may only narrow
        the rover's limits: :class:`NMPCController` refuses a larger value with a
        :class:`~slipctl.errors.ConfigError`.
    max_iter
        Iteration limit of ``"ipopt"`` and ``"fatrop"``.
    tol
        Convergence tolerance of ``"ipopt"`` and ``"fatrop"``. At 1e-4 the commands agree
        with those at 1e-8 to within 5e-5° of steering and 2e-6 rad/s of wheel rate over an
        EKF-fed traverse of the 10° slope (far below the servos' play), in three FATROP
        iterations a step instead of four at 1e-6 (docs/design.md §10.4).
    time_budget_s
        A step whose solve takes longer returns the fallback command [s].
    suboptimal_tol
        A solve of ``"ipopt"`` or ``"fatrop"`` that stops at ``max_iter`` is used all the same
        if its last iterate violates the constraints (the multiple-shooting defects and the
        soft-slip rows, in the states' units: m, rad) and the variable bounds by at most this
        much; the step then reports ``degraded``, the violation in its message. 0 (the
        default): such a step returns the fallback command. Bounding the iterations this way
        bounds the step time without the fallbacks of a lower ``max_iter`` alone (docs/design.md
        §10.4).
    weights
        The cost weights (parameters of the built problem: changing them does not rebuild).
    fallback_gains
        Gains of the paper's law used as the fallback command.
    fallback_slip_angles
        The fallback law's ``slip_angles`` (:class:`SlipCompensationController`): ``"per_wheel"``
        (the paper's law) or ``"axle_mean"`` (each axle steered against its mean slip angle,
        without the per-wheel law's toe mode, docs/design.md §8.13).
    jit
        Compile the solver's functions (cost, constraints and their derivatives) to machine
        code with a C compiler when the problem is built (CasADi's ``jit``, docs/design.md
        §10.4): a shorter step for a build of seconds to a minute per process and structure.
        Constructing the controller raises :class:`~slipctl.errors.ConfigError` if the
        compiler is missing or the compilation fails.
    jit_flags
        Compiler flags of the ``jit`` build (``-O1``: most of the gain of ``-O2`` at about
        half its build time; ``-O0`` gains nothing).
    jit_compiler
        C compiler of the ``jit`` build, a command name on ``PATH`` or a path; ``None``: ``cc``,
        else ``gcc``.
    """

    horizon: int = 20
    dt_s: float = 0.5
    solver: Literal["ipopt", "fatrop", "sqp-rti"] = "fatrop"
    qp_solver: str = "osqp"
    integrator: Literal["euler", "rk4"] = "euler"
    slip_mode: Literal["hold", "predict"] = "hold"
    soil: SoilParams = field(default_factory=SoilParams.ding_simulant_testbed)
    wheel: WheelParams | None = None
    combined_slip: bool = False
    bulldozing: bool = False
    slope_deg: float = 0.0
    downhill_deg: float = -90.0
    v_ref_mps: float | None = None
    slip_max: float = 0.4
    slow_on_slip: bool = True
    wheel_rate_cap: bool = True
    steer_rate_limit_radps: float | None = None
    omega_max_radps: float | None = None
    max_iter: int = 50
    tol: float = 1e-4
    time_budget_s: float = 0.25
    suboptimal_tol: float = 0.0
    weights: NMPCWeights = field(default_factory=NMPCWeights)
    fallback_gains: PaperGains = field(default_factory=PaperGains.table1)
    fallback_slip_angles: Literal["per_wheel", "axle_mean"] = "per_wheel"
    jit: bool = False
    jit_flags: tuple[str, ...] = JIT_DEFAULT_FLAGS
    jit_compiler: str | None = None

    def __post_init__(self) -> None:
        o = "NMPCOptions"
        object.__setattr__(self, "horizon", check_int(o, "horizon", self.horizon, 2, 500))
        object.__setattr__(self, "dt_s", check_range(o, "dt_s", self.dt_s, 0.0, 10.0,
                                                     lo_open=True))
        for name, choices in (("solver", SOLVERS), ("qp_solver", QP_SOLVERS),
                              ("integrator", INTEGRATORS), ("slip_mode", SLIP_MODES),
                              ("fallback_slip_angles", SLIP_ANGLE_SOURCES)):
            if getattr(self, name) not in choices:
                raise ConfigError(f"{o}.{name} = {getattr(self, name)!r} is not one of: "
                                  f"{', '.join(map(repr, choices))}")
        if self.solver == "fatrop" and self.slip_mode == "predict":
            # FATROP 1.1.8 did not return from some solves of the predict problem (its build's
            # solve at zero loads; with loads, a step at 15° on true slip), and nothing can
            # interrupt a solver call from the control loop (docs/design.md §10.4).
            raise ConfigError(f"{o}.solver = 'fatrop' cannot be used with slip_mode = "
                              "'predict': FATROP can fail to return from a solve of that "
                              "problem; use solver = 'ipopt' (or 'sqp-rti')")
        if self.v_ref_mps is not None:
            object.__setattr__(self, "v_ref_mps", check_range(o, "v_ref_mps", self.v_ref_mps,
                                                              0.0, 10.0, lo_open=True))
        object.__setattr__(self, "slip_max", check_range(o, "slip_max", self.slip_max, 0.0, 1.0,
                                                         lo_open=True))
        for name in ("steer_rate_limit_radps", "omega_max_radps"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, check_range(o, name, getattr(self, name), 0.0,
                                                           None, lo_open=True))
        object.__setattr__(self, "max_iter", check_int(o, "max_iter", self.max_iter, 1, 10000))
        object.__setattr__(self, "tol", check_range(o, "tol", self.tol, 0.0, 1.0, lo_open=True))
        object.__setattr__(self, "time_budget_s",
                           check_range(o, "time_budget_s", self.time_budget_s, 0.0, None,
                                       lo_open=True))
        object.__setattr__(self, "suboptimal_tol",
                           check_range(o, "suboptimal_tol", self.suboptimal_tol, 0.0, 1.0))
        object.__setattr__(self, "slope_deg", check_range(o, "slope_deg", self.slope_deg, 0.0,
                                                          60.0))
        object.__setattr__(self, "downhill_deg", check_range(o, "downhill_deg",
                                                             self.downhill_deg, -360.0, 360.0))
        if not isinstance(self.soil, SoilParams):
            raise ConfigError(f"{o}.soil = {self.soil!r} must be SoilParams")
        if self.wheel is not None and not isinstance(self.wheel, WheelParams):
            raise ConfigError(f"{o}.wheel = {self.wheel!r} must be WheelParams or None")
        if not isinstance(self.weights, NMPCWeights):
            raise ConfigError(f"{o}.weights = {self.weights!r} must be NMPCWeights")
        if not isinstance(self.fallback_gains, PaperGains):
            raise ConfigError(f"{o}.fallback_gains = {self.fallback_gains!r} must be PaperGains")
        for name in ("jit", "combined_slip", "bulldozing", "slow_on_slip", "wheel_rate_cap"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{o}.{name} = {getattr(self, name)!r} must be True or False")
        flags = self.jit_flags
        if isinstance(flags, str) or not isinstance(flags, (tuple, list)) or not all(
                isinstance(f, str) and _FLAG.fullmatch(f) for f in flags):
            raise ConfigError(f"{o}.jit_flags = {flags!r} must be a list of compiler flags, "
                              "each one word starting with '-' (e.g. ['-O1'])")
        object.__setattr__(self, "jit_flags", tuple(flags))
        if self.jit_compiler is not None and not (isinstance(self.jit_compiler, str)
                                                  and _COMMAND.fullmatch(self.jit_compiler)):
            raise ConfigError(f"{o}.jit_compiler = {self.jit_compiler!r} must be None or one "
                              "command name or path (letters, digits, '_', '.', '/', '+', '-')")


# --- the model, symbolic -----------------------------------------------------------------------


def _model_outputs(x: Any, u: Any, kappa: Any, slip: Any, beta: Any, offsets: np.ndarray,
                   r_s: float) -> tuple[Any, Any, Any, Any, Any]:
    """(ẋ, body twist (v_x, v_y, ω_z), twist residual (8), β0, ṗ) of the model (module docstring).

    Works on CasADi SX (and on DM); ``slip`` and ``beta`` are 4×1.
    """
    l_e, th_e, delta = x[1], x[2], x[3:7]
    steer_rate, omega = u[0:4], u[4:8]
    v_bx, v_by = wheel_velocities_from_slips(omega, slip, beta, delta, r_s)
    vx, vy, wz, _ = twist_from_wheel_velocities(v_bx, v_by, offsets)
    # The residual vector: wheel velocities minus those of the least-squares rigid motion (its
    # norm, which the kinematics returns, has no derivative at zero).
    rx, ry = wheel_velocities(vx, vy, wz, offsets)
    res = ca.vertcat(v_bx - rx, v_by - ry)
    xdot, p_dot = _error_dynamics(l_e, th_e, steer_rate, kappa, vx, vy, wz)
    # β0 [I eq 1] with v_x kept off zero: atan2 has no derivative at (0, 0) (a standing rover).
    beta0 = slip_angle(ca.fmax(vx, 1e-4), vy)
    return xdot, ca.vertcat(vx, vy, wz), res, beta0, p_dot


def _error_dynamics(l_e: Any, th_e: Any, steer_rate: Any, kappa: Any, vx: Any, vy: Any,
                    wz: Any) -> tuple[Any, Any]:
    """Path-frame error dynamics of a body twist (module docstring): (ẋ of p, l_e, θ_e, δ; ṗ)."""
    p_dot = (vx * ca.cos(th_e) - vy * ca.sin(th_e)) / (1.0 - kappa * l_e)
    le_dot = vx * ca.sin(th_e) + vy * ca.cos(th_e)
    th_dot = wz - kappa * p_dot
    return ca.vertcat(p_dot, le_dot, th_dot, steer_rate), p_dot


def _predicted_outputs(x: Any, u: Any, kappa: Any, rover: RoverParams,
                       offsets: np.ndarray) -> tuple[Any, Any, Any, Any, Any]:
    """Predict mode: (ẋ, twist, slips s (4), slip angles β (4), β0, ṗ) from the twist in u[9:12]."""
    l_e, th_e, delta = x[1], x[2], x[3:7]
    steer_rate, omega, tw = u[0:4], u[4:8], u[9:12]
    vx, vy, wz = tw[0], tw[1], tw[2]
    xdot, p_dot = _error_dynamics(l_e, th_e, steer_rate, kappa, vx, vy, wz)
    s, beta, _ = wheel_slips(vx, vy, wz, delta, omega, offsets, rover.wheel.shearing_radius_m)
    beta0 = slip_angle(ca.fmax(vx, 1e-4), vy)
    return xdot, s, beta, beta0, p_dot


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class _Bounds:
    """Variable bounds of one set of limits, as arrays and as the solver's DM arguments."""

    lbx: np.ndarray
    ubx: np.ndarray
    lbx_dm: Any
    ubx_dm: Any


@dataclass(frozen=True)
class _Structure:
    """What a built solver depends on (the cache key).

    Only what the built problem uses takes part, so that an option it ignores neither rebuilds
    it nor keeps a second copy (:meth:`of`): ``qp_solver`` is "" except for ``sqp-rti``;
    ``max_iter`` and ``tol`` are those of IPOPT and FATROP, 1 and 0.0 for ``sqp-rti`` (one
    iteration, no tolerance); ``rover`` (the model's, with the options' wheel), ``soil`` and
    ``contact`` are those of the ``predict`` model, ``None``, the default soil and the contact of
    [D] for ``hold``, which uses only the wheel offsets and the shearing radius.
    """

    horizon: int
    dt_s: float
    solver: str
    qp_solver: str
    integrator: str
    slip_mode: str
    offsets: tuple[float, ...]
    r_s_m: float
    max_iter: int
    tol: float
    rover: RoverParams | None
    soil: SoilParams
    contact: ContactModel
    #: The compiler (resolved path) and flags of a ``jit`` build; "" and () for a plain one.
    jit_compiler: str = ""
    jit_flags: tuple[str, ...] = ()

    @classmethod
    def of(cls, o: NMPCOptions, offsets: np.ndarray, r_s_m: float,
           model_rover: RoverParams) -> _Structure:
        """The structure of these options, with the fields the problem does not use fixed."""
        predict = o.slip_mode == "predict"
        rti = o.solver == "sqp-rti"
        return cls(o.horizon, o.dt_s, o.solver, o.qp_solver if rti else "", o.integrator,
                   o.slip_mode, tuple(offsets.ravel().tolist()), r_s_m,
                   1 if rti else o.max_iter, 0.0 if rti else o.tol,
                   model_rover if predict else None,
                   o.soil if predict else SoilParams.ding_simulant_testbed(),
                   ContactModel(combined_slip=o.combined_slip, bulldozing=o.bulldozing)
                   if predict else INDEPENDENT,
                   find_jit_compiler(o.jit_compiler) if o.jit else "",
                   o.jit_flags if o.jit else ())

    @property
    def jit(self) -> bool:
        return bool(self.jit_compiler)

    @property
    def model_rover(self) -> RoverParams:
        """The rover of the ``predict`` model (a ``hold`` structure has none)."""
        if self.rover is None:
            raise RuntimeError("a hold-mode structure has no model rover")
        return self.rover


class _Problem:
    """The built NLP of one structure, its bounds layout and helper functions."""

    def __init__(self, st: _Structure) -> None:
        self.st = st
        n, dt = st.horizon, st.dt_s
        # Predicted slip can exceed its soft bound: a slack input σ ≥ 0 per stage; held slip
        # is a parameter, so the bound would have nothing to act on.
        self.soft_slip = predict = st.slip_mode == "predict"
        NU = self.nu = NU_HOLD + (4 if predict else 0)   # + σ and the twist (v_x, v_y, ω_z)
        if predict:
            self.force_model = smooth_force_model(st.model_rover.wheel, st.soil,
                                                  contact=st.contact)
        offsets = np.array(st.offsets).reshape(4, 2)
        xs, us = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
        kap, sl, be = ca.SX.sym("kappa"), ca.SX.sym("s", 4), ca.SX.sym("beta", 4)

        def f_kinematic(x: Any, u: Any) -> Any:
            return _model_outputs(x, u, kap, sl, be, offsets, st.r_s_m)[0]

        def f(x: Any, u: Any) -> Any:
            if predict:
                return _predicted_outputs(x, u, kap, st.model_rover, offsets)[0]
            return f_kinematic(x, u)

        self.F = ca.Function("F", [xs, us, kap, sl, be],
                             [_discrete_step(f, xs, us, dt, st.integrator)],
                             ["x", "u", "kappa", "s", "beta"], ["x_next"])
        # The kinematic model with held slip (the hold model itself), for the LQR terminal
        # weight of either mode (docs/design.md §10.3).
        if predict:
            xk, uk = ca.SX.sym("x", NX), ca.SX.sym("u", NU_HOLD)
            self.F_kinematic = ca.Function(
                "F_kinematic", [xk, uk, kap, sl, be],
                [_discrete_step(f_kinematic, xk, uk, dt, st.integrator)],
                ["x", "u", "kappa", "s", "beta"], ["x_next"])
        else:
            self.F_kinematic = self.F
        _, twist, res, beta0, p_dot = _model_outputs(xs, us, kap, sl, be, offsets, st.r_s_m)
        self.outputs = ca.Function("outputs", [xs, us, kap, sl, be], [twist, res, beta0, p_dot],
                                   ["x", "u", "kappa", "s", "beta"],
                                   ["twist", "residual", "beta0", "p_dot"])

        # Parameter vector layout.
        nw = len(_WEIGHT_NAMES)
        self.p_layout = {"x0": (0, NX)}
        off = NX
        self.p_layout["stage"] = (off, off + NS * n)
        off += NS * n
        self.p_layout["weights"] = (off, off + nw)
        off += nw
        self.p_layout["v_ref"] = (off, off + 1)
        self.p_layout["slip_max"] = (off + 1, off + 2)
        off += 2
        nt = NT
        self.p_layout["terminal_P"] = (off, off + nt * nt)
        off += nt * nt
        self.p_layout["terminal_ref"] = (off, off + nt)
        off += nt
        self.n_p = off
        P = ca.SX.sym("p", off)

        def part(name: str) -> Any:
            a, b = self.p_layout[name]
            return P[a:b]

        x0p, stage = part("x0"), part("stage")
        w = part("weights")
        wv = {name: w[i] for i, name in enumerate(_WEIGHT_NAMES)}
        v_ref, s_max = part("v_ref"), part("slip_max")
        p_term = ca.reshape(part("terminal_P"), nt, nt)
        x_ref_term = part("terminal_ref")

        X = [ca.SX.sym(f"X{k}", NX) for k in range(n + 1)]
        U = [ca.SX.sym(f"U{k}", NU) for k in range(n)]
        w_list: list[Any] = []
        g: list[Any] = []
        self.equality: list[bool] = []
        self.g_kinds: list[str] = []
        cost: Any = 0
        residuals: list[Any] = []
        for k in range(n):
            w_list += [X[k], U[k]]
            sp = stage[NS * k:NS * (k + 1)]
            kap_k, s_k, b_k = sp[0], sp[1:5], sp[5:9]
            if predict:
                _, s_k, b_k, beta0, p_dot = _predicted_outputs(X[k], U[k], kap_k,
                                                               st.model_rover, offsets)
                res = ca.DM.zeros(8, 1)  # slips of a rigid twist: the wheels do not fight
            g.append(X[k + 1] - self.F(X[k], U[k], kap_k, s_k, b_k))
            self.equality += [True] * NX
            self.g_kinds += ["gap"] * NX
            if k == 0:
                g.append(X[0] - x0p)
                self.equality += [True] * NX
                self.g_kinds += ["init"] * NX
            sig: Any = 0
            if predict:
                # The stage's twist balances the wheel forces of its slips and gravity.
                loads = sp[11:15]
                fm = self.force_model

                def forces(slip: Any, beta: Any, loads: Any = loads, fm: Any = fm) -> Any:
                    return fm.forces(loads, slip, beta)

                tw = U[k][9:12]
                r_bal = balance_residual(tw[0], tw[1], tw[2], X[k][3:7], U[k][4:8], sp[9],
                                         sp[10], st.model_rover, forces, offsets=offsets)
                g.append(ca.vertcat(*r_bal))
                self.equality += [True] * 3
                self.g_kinds += ["balance"] * 3
            if self.soft_slip:
                # Soft slip bound s_i ≤ s_max + σ (σ = U[8] ≥ 0 by its bounds).
                sig = U[k][8]
                g.append(s_k - sig - s_max)
                self.equality += [False] * 4
                self.g_kinds += ["slip"] * 4
            if not predict:
                _, res, beta0, p_dot = self.outputs(X[k], U[k], kap_k, s_k, b_k)
            prev = X[k][NXC:]
            sr, om = U[k][0:4], U[k][4:8]
            # The stage cost as a sum of squares r_k'r_k (plus the slack's linear term), so that
            # the real-time iteration can use its Gauss-Newton Hessian.
            sq = {name: ca.sqrt(dt * wv[name]) for name in _WEIGHT_NAMES}
            r_k = ca.vertcat(sq["lateral"] * X[k][1], sq["heading"] * X[k][2],
                             sq["vehicle_slip"] * beta0, sq["speed"] * (p_dot - v_ref),
                             sq["steer_rate"] * sr, sq["steer_rate_change"] * (sr - prev[0:4]),
                             sq["omega_change"] * (om - prev[4:8]), sq["residual"] * res,
                             sq["slip_slack"] * sig)
            residuals.append(r_k)
            cost += ca.sumsqr(r_k) + dt * wv["slip_slack"] * sig
        w_list.append(X[n])
        e_term = X[n][1:NXC] - x_ref_term
        terminal = wv["terminal"] * ca.bilin(p_term, e_term, e_term)
        cost += terminal
        self.w = ca.vertcat(*w_list)
        self.n_w = int(self.w.numel())
        self.g = ca.vertcat(*g)
        self.n_g = int(self.g.numel())
        self._residuals, self._terminal, self._P = residuals, terminal, P
        self._gn_hessian = None
        if st.solver == "sqp-rti":
            self._gn_hessian = self.gn_hessian()
        nlp = {"x": self.w, "p": P, "f": cost, "g": self.g}
        self.nlp = nlp
        # Index helpers: stage k's state starts at k (NX + NU).
        self.stride = NX + NU
        self.lam_x0 = np.zeros(self.n_w)
        self.lam_g0 = np.zeros(self.n_g)
        # Constraint bounds depend on the structure only: built once, and handed to the solver
        # as DM (CasADi converts a NumPy argument element by element, tens of µs per vector).
        lbg = np.zeros(self.n_g)
        lbg[np.array(self.g_kinds) == "slip"] = -np.inf
        self.lbg, self.ubg = _read_only(lbg), _read_only(np.zeros(self.n_g))
        self.lbg_dm, self.ubg_dm = ca.DM(self.lbg), ca.DM(self.ubg)
        self._bounds: dict[tuple[float, float, float], _Bounds] = {}
        with _jit_workspace(st) as jit_opts:
            self.solver = ca.nlpsol("nmpc", self._plugin_name(st), nlp,
                                    {**self._options(st), **jit_opts})
            # One throw-away solve: CasADi builds the derivative functions on the first call
            # (about a second), which belongs to the build, not to the first control step.
            # It has the steps' pattern of finite bounds: once a solve has other finite bounds
            # than the first, FATROP was seen to run on its default options (mu_init, tol,
            # max_iter) instead of the ones set here (docs/design.md §10.4).
            guess = np.zeros(self.n_w)
            guess[NX + 4:NX + 8] = 1.0
            any_limits = self.bounds(1.0, 1.0, 2.0)
            self.solver(x0=guess, p=np.zeros(self.n_p), lbx=any_limits.lbx_dm,
                        ubx=any_limits.ubx_dm, lbg=self.lbg_dm, ubg=self.ubg_dm)
        # FATROP's interface starts its multipliers itself: lam_x0 and lam_g0 do not change its
        # primal solution, so they are neither shifted nor passed.
        self.warm_duals = st.solver != "fatrop"
        self._lin = self._linearisation(offsets, st.r_s_m, dt)
        self.lock = threading.Lock()

    def violation(self, w: np.ndarray, p: Any, bounds: _Bounds) -> float:
        """Largest violation of the constraints and the variable bounds by ``w`` under the
        parameters ``p`` (0 for a feasible point) [the states' units]."""
        fn = getattr(self, "_g_function", None)
        if fn is None:
            fn = self._g_function = ca.Function("nmpc_g", [self.nlp["x"], self.nlp["p"]],
                                                [self.nlp["g"]])
        g = np.array(fn(w, p).elements())
        worst = 0.0
        for x, lo, hi in ((g, self.lbg, self.ubg), (w, bounds.lbx, bounds.ubx)):
            with np.errstate(invalid="ignore"):
                v = np.maximum(np.asarray(lo) - x, x - np.asarray(hi))
            worst = max(worst, float(np.max(v, initial=0.0)))
        return worst if math.isfinite(worst) else math.inf

    def bounds(self, steer_limit_rad: float, steer_rate_radps: float,
               omega_max_radps: float) -> _Bounds:
        """Variable bounds for these limits (built on first use, kept with the problem)."""
        key = (steer_limit_rad, steer_rate_radps, omega_max_radps)
        b = self._bounds.get(key)
        if b is None:
            lim, rate = steer_limit_rad, steer_rate_radps
            xl = np.array([-np.inf, -np.inf, -np.inf] + [-lim] * 4 + [-np.inf] * 8)
            xu = np.array([np.inf, np.inf, np.inf] + [lim] * 4 + [np.inf] * 8)
            extra_lo, extra_hi = ([0.0] + [-np.inf] * 3, [np.inf] * 4) if self.soft_slip \
                else ([], [])
            ul = np.array([-rate] * 4 + [0.0] * 4 + extra_lo)
            uu = np.array([rate] * 4 + [omega_max_radps] * 4 + extra_hi)
            n = self.st.horizon
            lb = _read_only(np.concatenate([np.tile(np.concatenate([xl, ul]), n), xl]))
            ub = _read_only(np.concatenate([np.tile(np.concatenate([xu, uu]), n), xu]))
            b = _Bounds(lb, ub, ca.DM(lb), ca.DM(ub))
            if len(self._bounds) >= 64:  # limits are per controller: a handful at most
                self._bounds.clear()
            self._bounds[key] = b
        return b

    def gn_hessian(self) -> ca.Function:
        """Gauss-Newton Hessian of the Lagrangian: 2 J_r' J_r for the stage costs' sum of squares
        and the exact Hessian of the quadratic terminal cost, times the cost multiplier; the
        constraints' curvature is left out. Positive semi-definite and block banded."""
        cached: ca.Function | None = getattr(self, "_gn_hessian", None)
        if cached is not None:
            return cached
        r_all = ca.vertcat(*self._residuals)
        jr = ca.jacobian(r_all, self.w)
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", self.n_g)
        h = lam_f * (2.0 * ca.mtimes(jr.T, jr) + ca.hessian(self._terminal, self.w)[0])
        return ca.Function("nlp_hess_l", [self.w, self._P, lam_f, lam_g], [h],
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])

    @staticmethod
    def _plugin_name(st: _Structure) -> str:
        return {"ipopt": "ipopt", "fatrop": "fatrop", "sqp-rti": "sqpmethod"}[st.solver]

    def _options(self, st: _Structure) -> dict[str, Any]:
        # lam_p is not used; computing it after a failed solve printed "Failed to calculate
        # multipliers" to stderr from inside the loop (seen in the fault campaign).
        base: dict[str, Any] = {"expand": True, "print_time": False, "error_on_fail": False,
                                "show_eval_warnings": False, "calc_lam_p": False}
        if st.solver == "ipopt":
            base["ipopt"] = {"print_level": 0, "sb": "yes", "max_iter": st.max_iter,
                             "tol": st.tol, "warm_start_init_point": "yes",
                             "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6,
                             "mu_init": 1e-3}
        elif st.solver == "fatrop":
            base.update({"structure_detection": "auto", "equality": self.equality,
                         "debug": False})
            base["fatrop"] = {"print_level": -1, "max_iter": st.max_iter, "tol": st.tol,
                              "mu_init": 1e-3, "bound_push": 1e-6}
        else:
            qp_opts: dict[str, Any] = {"error_on_fail": False, "print_time": False}
            if st.qp_solver == "osqp":
                qp_opts["osqp"] = {"verbose": False, "eps_abs": 1e-6, "eps_rel": 1e-6,
                                   "max_iter": 4000, "polish": True}
            elif st.qp_solver == "qrqp":
                qp_opts["print_iter"] = False
                qp_opts["print_header"] = False
            elif st.qp_solver == "qpoases":
                qp_opts["printLevel"] = "none"
            elif st.qp_solver == "daqp":
                pass
            elif st.qp_solver == "hpipm":
                qp_opts["hpipm"] = {"mode": "speed", "iter_max": 50, "warm_start": 1}
            base.update({"qpsol": st.qp_solver, "qpsol_options": qp_opts, "max_iter": 1,
                         "print_header": False, "print_iteration": False, "print_status": False,
                         "hess_lag": self._gn_hessian, "max_iter_ls": 0})
        return base

    def _linearisation(self, offsets: np.ndarray, r_s: float, dt: float) -> ca.Function:
        """Jacobians of the discrete kinematic dynamics (inputs δ̇, ω) with zero slip on a
        straight path, for the LQR terminal weight of either slip mode."""
        xs, us = ca.SX.sym("x", NX), ca.SX.sym("u", NU_HOLD)
        zero4 = ca.DM.zeros(4, 1)
        xn = self.F_kinematic(xs, us, 0.0, zero4, zero4)
        return ca.Function("lin", [xs, us], [ca.jacobian(xn, xs), ca.jacobian(xn, us)])

    def terminal_weight(self, weights: np.ndarray, v_ref: float) -> np.ndarray:
        """P of the discrete LQR on the linearised error dynamics of (l_e, θ_e, δ_1..δ_4).

        The linearisation is of the kinematic model with held slip (the ``hold`` model) at zero
        slip, straight wheels and straight driving at ``v_ref`` [m/s] (wheel rates
        v_ref / r_s), in both slip modes (docs/design.md §10.3): the ``predict`` model takes the
        body twist as an input, and at zero twist its (l_e, θ_e) cannot be steered at all. The
        state weight is the stage cost's on (l_e, θ_e) (plus a small weight on the steering
        angles), the input weight its steering-rate and wheel-rate weights, both times dt as in
        the stage cost. Solved with python-control's ``dlqr``.

        Raises
        ------
        ArithmeticError
            If ``dlqr`` fails or gives a non-finite P (the caller decides what that means).
        """
        import control  # python-control, only needed when the weights change

        st = self.st
        wd = dict(zip(_WEIGHT_NAMES, weights, strict=True))
        omega = v_ref / st.r_s_m
        x_nom = np.zeros(NX)
        u_nom = np.concatenate([np.zeros(4), np.full(4, omega)])
        a, b = (np.array(m) for m in self._lin(x_nom, u_nom))
        a, b = a[1:NXC, 1:NXC], b[1:NXC, :]
        dt = st.dt_s
        q = dt * np.diag([max(wd["lateral"], 1e-6), max(wd["heading"], 1e-6)] + [1e-3] * 4)
        r = dt * np.diag([max(wd["steer_rate"] + wd["steer_rate_change"], 1e-3)] * 4
                         + [max(wd["omega_change"], 1e-3)] * 4)
        try:
            _, p, _ = control.dlqr(a, b, q, r)
        except Exception as exc:  # noqa: BLE001 - python-control raises several kinds
            raise ArithmeticError(f"{type(exc).__name__}: {exc}") from exc
        p = np.asarray(p, dtype=float)
        if p.shape != (NT, NT) or not np.all(np.isfinite(p)):
            raise ArithmeticError("a non-finite solution")
        return p


def _discrete_step(f: Any, xs: Any, us: Any, dt: float, integrator: str) -> Any:
    """The state after one stage of ``integrator`` on ẋ_c = f(x_c, u), with the input carried
    as the previous input (module docstring)."""
    xc = xs[:NXC]
    if integrator == "euler":
        xc_next = xc + dt * f(xc, us)
    else:
        k1 = f(xc, us)
        k2 = f(xc + 0.5 * dt * k1, us)
        k3 = f(xc + 0.5 * dt * k2, us)
        k4 = f(xc + dt * k3, us)
        xc_next = xc + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.vertcat(xc_next, us[0:8])


_CWD_LOCK = threading.Lock()


@contextlib.contextmanager
def _working_directory(path: str | os.PathLike[str]) -> Iterator[None]:
    """Run the block in ``path`` as the working directory (CasADi writes generated code there)."""
    with _CWD_LOCK:
        cwd = os.getcwd()
        os.chdir(path)
        try:
            yield
        finally:
            os.chdir(cwd)


def find_jit_compiler(name: str | None) -> str:
    """The path of the C compiler of a ``jit`` build (``NMPCOptions.jit_compiler``).

    ``name`` is a command on ``PATH`` or a path; ``None`` tries :data:`JIT_COMPILERS` in order.
    Raises :class:`~slipctl.errors.ConfigError` naming ``NMPCOptions.jit`` if none is found.
    """
    names = (name,) if name else JIT_COMPILERS
    for n in names:
        found = shutil.which(n)
        if found:
            return os.path.abspath(found)
    raise ConfigError("NMPCOptions.jit = True needs a C compiler, but "
                      f"{' or '.join(map(repr, names))} is not found on PATH (set "
                      "NMPCOptions.jit_compiler to one that is, or jit = False)")


@contextlib.contextmanager
def _jit_workspace(st: _Structure) -> Iterator[dict[str, Any]]:
    """The nlpsol options of a ``jit`` build, for a block that builds the solver.

    CasADi writes the generated C file into the working directory and the object and library
    beside it: the block runs in a fresh temporary directory, removed afterwards (the loaded
    library stays mapped). A failed compilation becomes a ConfigError naming NMPCOptions.jit.
    A plain build gets no options and runs where it is.
    """
    if not st.jit:
        yield {}
        return
    tmp = tempfile.mkdtemp(prefix="slipctl-nmpc-jit-")
    opts = {"jit": True, "compiler": "shell", "jit_name": "nmpc_jit", "jit_temp_suffix": False,
            "jit_cleanup": False,
            "jit_options": {"compiler": st.jit_compiler, "linker": st.jit_compiler,
                            "flags": list(st.jit_flags), "directory": tmp + os.sep,
                            "cleanup": False, "verbose": False}}
    try:
        with _working_directory(tmp):
            yield opts
    except RuntimeError as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        why = next((ln for ln in reversed(lines) if "failed" in ln), lines[-1] if lines else "")
        why = why.split(": ", 1)[1] if why.startswith(".../") and ": " in why else why
        raise ConfigError(f"NMPCOptions.jit = True: building the solver with "
                          f"{st.jit_compiler} {' '.join(st.jit_flags)} failed: {why}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


_CACHE: dict[_Structure, _Problem] = {}
_CACHE_LOCK = threading.Lock()


def _problem(st: _Structure) -> _Problem:
    """The built problem of a structure, built on first use and kept for the process."""
    with _CACHE_LOCK:
        pb = _CACHE.get(st)
        if pb is None:
            pb = _CACHE[st] = _Problem(st)
        return pb


def build_count() -> int:
    """Number of distinct NMPC problems built in this process (each is built once)."""
    return len(_CACHE)


def _only_some_wheels_uncertain(slip: SlipState) -> bool:
    """Whether an invalid slip estimate is invalid only because some wheels are in doubt.

    True when the source flags single wheels (``wheel_valid`` with at least one False) and the
    values are finite and inside their domain; an estimate invalid as a whole (no per-wheel
    flags, or all wheels flagged valid) is not used.
    """
    if not isinstance(slip, SlipState) or slip.valid or slip.wheel_valid is None:
        return False
    if bool(np.all(slip.wheel_valid)):
        return False
    return not _inputs.slip_problem(dataclasses.replace(slip, valid=True, reason=""))


class NMPCController:
    """Nonlinear MPC over the four-wheel slip model, behind the :class:`Controller` protocol.

    Parameters
    ----------
    rover
        The controller's rover model (its own wheel, limits and geometry).
    options
        :class:`NMPCOptions` (``None``: the defaults); the built solver is shared by every
        controller with the same structure in the process.

    Raises
    ------
    ConfigError
        If ``rover`` is not a :class:`~slipctl.params.RoverParams`, ``options`` is neither
        :class:`NMPCOptions` nor ``None``, or the options' ``omega_max_radps`` or
        ``steer_rate_limit_radps`` is above the rover's limit.

    Each :meth:`step` projects the state on the path, fills the parameters (state, previous
    command, curvature preview at the predicted progress, slips, weights, terminal weight),
    solves from the shifted previous solution and returns the steering at the end of the first
    stage (less the state's steering zero errors when it carries them, docs/design.md §7.4) and
    the first stage's wheel rates. On a solver failure, a non-finite result or a solve
    longer than ``time_budget_s`` it returns the paper's law's command with
    ``StepInfo.fallback = True`` and the status (``solver_failed``, ``time_budget_exceeded``);
    an unusable slip estimate (invalid, non-finite, outside its domain), or an exception inside
    the step, gives the law's command (on zero slip) with ``fallback``. A state, time or path
    that cannot be used gives a stop with ``invalid_input``, the end of the path a stop with
    ``path_end`` (the checks every controller shares, docs/design.md §14). It never raises or
    prints.
    """

    def __init__(self, rover: RoverParams, options: NMPCOptions | None = None) -> None:
        # Caller errors raise here, naming the argument (docs/design.md §14.2).
        self.rover = _inputs.check_rover("NMPCController", rover)
        if options is not None and not isinstance(options, NMPCOptions):
            raise ConfigError(f"NMPCController.options = {options!r} must be NMPCOptions or None")
        self.options = options if options is not None else NMPCOptions()
        o = self.options
        # The options may narrow the rover's limits, not widen them: every command stays within
        # the rover's wheel-rate limit (docs/design.md §14.1).
        for name, limit in (("omega_max_radps", "omega_limit_radps"),
                            ("steer_rate_limit_radps", "steer_rate_limit_radps")):
            value, rover_limit = getattr(o, name), getattr(rover, limit)
            if value is not None and value > rover_limit:
                raise ConfigError(f"NMPCOptions.{name} = {value:g} is out of range: must be in "
                                  f"(0, {rover_limit:g}], at most the rover's {limit} "
                                  f"(None: the rover's)")
        self._offsets = rover_wheel_offsets(rover)
        self._r_s = rover.wheel.shearing_radius_m
        model_rover = rover if o.wheel is None else dataclasses.replace(rover, wheel=o.wheel)
        self._model_rover = model_rover
        self._structure = _Structure.of(o, self._offsets, self._r_s, model_rover)
        self._pb = _problem(self._structure)
        self._fallback = SlipCompensationController(rover, o.fallback_gains,
                                                    slip_angles=o.fallback_slip_angles)
        self._law_pending: collections.deque[tuple[VehicleState, SlipState, Path, float]] = \
            collections.deque(maxlen=_LAW_REPLAY)
        self._terminal_key: tuple[float, ...] | None = None
        self._terminal_p = np.zeros((NT, NT))
        #: Why the terminal weight in use is not that of the weights in force ("" when it is).
        self._terminal_note = ""
        self._update_terminal_cost()
        self.reset()

    # -- public API ---------------------------------------------------------------------------

    @property
    def structure(self) -> _Structure:
        return self._structure

    def with_weights(self, weights: NMPCWeights) -> None:
        """Use new cost weights from the next step on (no rebuild: they are NLP parameters).

        Raises
        ------
        ConfigError
            If no LQR terminal weight can be computed for them (the weights in force are kept).
        """
        previous = self.options
        self.options = dataclasses.replace(previous, weights=weights)
        try:
            self._update_terminal_cost()
        except ConfigError:
            self.options = previous
            raise

    def _update_terminal_cost(self, *, in_step: bool = False) -> tuple[np.ndarray, float]:
        """The weight vector and reference speed of the options in force, with the LQR terminal
        weight brought up to date for them.

        Computed when they change — at construction and in :meth:`with_weights` — not in
        :meth:`step`: the first computation in a process imports python-control (0.6–1.3 s),
        far beyond any control period. ``step`` still recomputes it if the options were
        replaced some other way.

        If ``dlqr`` fails, construction and :meth:`with_weights` raise :class:`ConfigError`
        naming the weights; inside a step (``in_step``) the terminal weight in use is kept and
        the reason is kept in ``_terminal_note``, which the steps report, since nothing may
        raise there (docs/design.md §10.3).
        """
        o = self.options
        v_ref = o.v_ref_mps if o.v_ref_mps is not None else o.fallback_gains.v_d_mps
        weights = o.weights.vector()
        key = (*weights.tolist(), v_ref)
        if key != self._terminal_key:
            try:
                p = self._pb.terminal_weight(weights, v_ref)
            except ArithmeticError as exc:
                if not in_step:
                    w = o.weights
                    raise ConfigError(
                        f"NMPCOptions.weights: no LQR terminal weight for NMPCWeights.lateral = "
                        f"{w.lateral:g}, heading = {w.heading:g}, steer_rate = "
                        f"{w.steer_rate:g}, steer_rate_change = {w.steer_rate_change:g}, "
                        f"omega_change = {w.omega_change:g} at v_ref = {v_ref:g} m/s: "
                        f"python-control's dlqr failed ({exc})") from None
                self._terminal_note = ("terminal weight of the earlier weights kept: dlqr "
                                       f"failed for the present ones ({exc})")
            else:
                self._terminal_p = p
                self._terminal_note = ""
            self._terminal_key = key
        return weights, v_ref

    def reset(self) -> None:
        """Forget the warm start, the last command and the fallback law's memory."""
        self._fallback.reset()
        self._law_pending.clear()
        self._w_prev: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._last_steer = np.zeros(4)
        self._u_prev = np.zeros(self._pb.nu)
        self._last_progress: float | None = None
        self._owed = False
        self.last_solution: dict[str, np.ndarray] | None = None
        self.last_stats: dict[str, Any] = {}

    def step(self, state: VehicleState, slip: SlipState, path: Path,
             t_s: float) -> tuple[WheelCommand, StepInfo]:
        t0 = time.perf_counter()
        # The checks every controller shares (docs/design.md §14): an unusable state, time or
        # path is a stop with invalid_input, the end of the path a stop with path_end.
        pp, stop, why = _inputs.screen(state, path, t_s)
        if stop == STATUS_INVALID_INPUT:
            self._fallback.reset()
            self._law_pending.clear()
        if stop or pp is None:
            # The rover is told to stop: the next solve starts from that input (no steering
            # rate, wheels at rest), not from the plan before the stop, whose continuity the
            # stop has broken as a fallback does.
            self._u_prev = np.zeros(self._pb.nu)
            self._w_prev = None
            self._lam_x = self._lam_g = None
            return (WheelCommand.stop(_inputs.held_steering(self._last_steer)),
                    StepInfo(stop, stop == STATUS_INVALID_INPUT, time.perf_counter() - t0, why))
        t_s = float(t_s)
        self._owed = False  # set once _step has queued this step for the fallback law
        try:
            with np.errstate(all="ignore"):
                return self._step(state, slip, path, pp, t_s, t0)
        except Exception as exc:  # noqa: BLE001 - the loop must never raise
            # The law is owed this step once, whether or not _step got as far as queueing it
            # (twice, it would run again at the same time, with θ̇_e = 0); and the fallback
            # breaks the warm start like any other (docs/design.md §10.5).
            if not self._owed:
                self._law_pending.append((state, slip, path, t_s))
                self._owed = True
            return self._fallback_result(STATUS_FALLBACK, f"NMPC step failed "
                                         f"({type(exc).__name__}: {exc}): the paper's law", t0)

    # -- internals ------------------------------------------------------------------------------

    def _safe_fallback(self, state: VehicleState, slip: SlipState, path: Path,
                       t_s: float) -> tuple[WheelCommand, StepInfo]:
        try:
            cmd, info = self._fallback.step(state, slip, path, t_s)
        except Exception:  # noqa: BLE001
            cmd, info = (WheelCommand.stop(self._last_steer),
                         StepInfo(STATUS_INVALID_INPUT, True, 0.0))
        if not cmd.is_finite():
            cmd = WheelCommand.stop(np.nan_to_num(self._last_steer))
        return cmd, info

    def _law_command(self) -> WheelCommand:
        """The fallback law's command for the last of the steps it was owed.

        The law is owed a step at every NMPC step (its θ̇_e memory and held steering follow
        every step), but its command is needed only when the NMPC falls back. The owed steps are
        kept (the last :data:`_LAW_REPLAY` of them) and run here, in order, so the command is the
        one the law stepped at every step gives: the oldest kept step sets the θ̇_e memory of the
        next, the one before the last its held steering.
        """
        cmd = WheelCommand.stop(np.nan_to_num(self._last_steer))
        while self._law_pending:
            cmd, _ = self._safe_fallback(*self._law_pending.popleft())
        return cmd

    def _fallback_result(self, status: str, message: str,
                         t0: float) -> tuple[WheelCommand, StepInfo]:
        cmd = self._law_command()
        self._last_steer = np.array(cmd.steer_rad, dtype=float)
        self._u_prev = np.concatenate([np.zeros(4), cmd.omega_radps, np.zeros(self._pb.nu - 8)])
        # A fallback breaks the warm start's continuity.
        self._w_prev = None
        self._lam_x = self._lam_g = None
        return cmd, StepInfo(status, True, time.perf_counter() - t0, message)

    def _step(self, state: VehicleState, slip: SlipState, path: Path, pp: PathPoint, t_s: float,
              t0: float) -> tuple[WheelCommand, StepInfo]:
        o = self.options
        pb = self._pb
        n = o.horizon
        why_slip = _inputs.slip_problem(slip)
        slip_note = ""
        if why_slip and _only_some_wheels_uncertain(slip):
            # The estimator doubts some wheels (stopped, or above its uncertainty threshold):
            # the NMPC goes on with zero slip on those wheels and the estimate on the others,
            # instead of handing every step to the law on zero slip, which cannot hold a curve
            # (docs/design.md §10.5).
            slip_note = f"{why_slip}: zero slip held for those wheels"
            why_slip = ""
            wv = np.asarray(slip.wheel_valid, dtype=bool)
            slip = dataclasses.replace(slip, slip_ratio=np.where(wv, slip.slip_ratio, 0.0),
                                       slip_angle_rad=np.where(wv, slip.slip_angle_rad, 0.0))
        # The fallback law is owed this step either way (its θ̇_e memory stays current); it is
        # run only when its command is used (_law_command).
        self._law_pending.append((state, slip, path, t_s))
        self._owed = True
        if why_slip:
            # The optimisation needs a slip to predict with; the paper's law runs on zero slip.
            return self._fallback_result(STATUS_FALLBACK, f"{why_slip}: the paper's law on zero "
                                         "slip", t0)
        theta_e = float(wrap_angle(state.yaw_rad - pp.theta_d_rad))
        self._twist_guess = np.array([state.vx_mps, state.vy_mps, state.yaw_rate_radps])
        if state.steer_rad is not None and np.all(np.isfinite(state.steer_rad)):
            delta0 = np.asarray(state.steer_rad, dtype=float)
        else:
            # Where the wheels point: the last command plus their zero errors (§7.4).
            delta0 = self._last_steer + _inputs.steer_trim(state)
        lim = self.rover.steer_limit_rad
        delta0 = np.clip(delta0, -lim, lim)
        x0 = np.concatenate([[0.0, pp.l_e_m, theta_e], delta0, self._u_prev[:8]])
        weights, v_ref = self._update_terminal_cost(in_step=True)
        v_nominal = v_ref
        if o.slow_on_slip:
            # The terminal weight stays linearised at the nominal speed; only the tracked
            # speed falls.
            v_ref = slip_limited_speed(v_ref, slip.slip_ratio, o.slip_max)

        w0, prog = self._initial_guess(x0, v_ref, slip)
        # Path preview at the predicted progress.
        s_now = float(pp.progress_m)
        stage = np.zeros(NS * n)
        headings = self._predicted_headings(state, pp.theta_d_rad, theta_e, prog, path, s_now)
        s_arr = np.clip(np.asarray(slip.slip_ratio, float), -0.9, 0.95)
        b_arr = np.clip(np.asarray(slip.slip_angle_rad, float), -1.2, 1.2)
        rows = stage.reshape(n, NS)  # a view: stage k's parameters are row k
        rows[:, 1:5] = s_arr
        rows[:, 5:9] = b_arr
        length = path.length_m
        for k in range(n):
            ahead = s_now + max(float(prog[k]), 0.0)
            stage[NS * k] = path.point_at(ahead).curvature_1pm if ahead < length else 0.0
            if pb.soft_slip:
                g_k, loads_k = self._stage_gravity(state, headings[k])
                stage[NS * k + 9:NS * k + 11] = g_k[:2]
                stage[NS * k + 11:NS * k + 15] = loads_k
        term_ref = np.concatenate([[0.0, 0.0], -b_arr])  # steering that cancels the held β
        p = np.concatenate([x0, stage, weights, [v_ref, o.slip_max],
                            self._terminal_p.ravel(order="F"), term_ref])
        omega_max = self._omega_max()
        if o.wheel_rate_cap and not pb.soft_slip:
            sharpest = float(np.max(np.abs(stage[0::NS])))
            cap = slip_limited_wheel_rate(v_nominal, sharpest, self._offsets, self._r_s,
                                          o.slip_max)
            if math.isfinite(cap):  # s_max = 1: no cap
                # Rounded down to 0.01 rad/s: the bounds are built once per value and kept.
                omega_max = min(omega_max, math.floor(100.0 * cap) / 100.0)
        bounds = self._bounds(omega_max)
        args: dict[str, Any] = {"x0": w0, "p": p, "lbx": bounds.lbx_dm, "ubx": bounds.ubx_dm,
                                "lbg": pb.lbg_dm, "ubg": pb.ubg_dm}
        self._last_args = {"x0": w0, "p": p, "lbx": bounds.lbx, "ubx": bounds.ubx,
                           "lbg": pb.lbg, "ubg": pb.ubg}
        if pb.warm_duals:
            self._shift_duals()
            if self._lam_x is not None and self._lam_g is not None:
                args["lam_x0"] = self._last_args["lam_x0"] = self._lam_x
                args["lam_g0"] = self._last_args["lam_g0"] = self._lam_g
        t_solve = time.perf_counter()
        with pb.lock:
            sol = pb.solver(**args)
            try:
                stats = pb.solver.stats()
            except RuntimeError:  # seen when a QP fails inside sqpmethod (no status string)
                stats = {"return_status": "no status (QP failed)", "success": False}
        solve_s = time.perf_counter() - t_solve
        status_txt = str(stats.get("return_status", ""))
        success = bool(stats.get("success", False))
        self.last_stats = {"return_status": stats.get("return_status", ""), "success": success,
                           "iter_count": stats.get("iter_count", -1), "solve_s": solve_s,
                           "terminal_note": self._terminal_note}
        w = np.array(sol["x"].elements())
        if o.solver == "sqp-rti":
            # One iteration by design: "Maximum_Iterations_Exceeded" is its normal end; a failed
            # QP ends it with another status.
            success = status_txt in ("Maximum_Iterations_Exceeded", "Solve_Succeeded")
        if not np.all(np.isfinite(w)):
            return self._fallback_result(STATUS_SOLVER_FAILED,
                                         f"non-finite solution ({status_txt})", t0)
        limit_note = ""
        if (not success and o.suboptimal_tol > 0.0 and o.solver != "sqp-rti"
                and int(stats.get("iter_count", -1)) >= o.max_iter and np.all(np.isfinite(w))):
            # Stopped at the iteration limit: an interior-point iterate that (nearly) satisfies
            # the dynamics is a plan the rover can follow, if not the optimal one.
            with pb.lock:
                viol = pb.violation(w, p, bounds)
            if viol <= o.suboptimal_tol:
                success = True
                limit_note = (f"iteration limit {o.max_iter} reached ({status_txt}); its plan "
                              f"used, constraints violated by {viol:.1e}")
        if not success:
            return self._fallback_result(STATUS_SOLVER_FAILED, f"solver: {status_txt}", t0)
        if solve_s > o.time_budget_s:
            return self._fallback_result(STATUS_TIME_BUDGET,
                                         f"solve took {1e3 * solve_s:.1f} ms > budget "
                                         f"{1e3 * o.time_budget_s:.1f} ms ({status_txt})", t0)
        self._w_prev = w
        if pb.warm_duals:
            self._lam_x = np.array(sol["lam_x"].elements())
            self._lam_g = np.array(sol["lam_g"].elements())
        stride = pb.stride
        steer_next = w[stride:stride + NX][3:7]
        u0 = w[NX:stride]
        # The model plans where the wheels point; the servos are told that less the zero
        # errors (docs/design.md §7.4).
        steer = _inputs.trimmed_steering(np.clip(steer_next, -lim, lim), state, lim)
        omega = np.clip(u0[4:8], 0.0, self._omega_max())
        self._last_steer = steer
        self._u_prev = u0.copy()
        self.last_solution = {"w": w, "x": self._states(w), "u": self._inputs(w), "p": p}
        notes = "; ".join(n for n in (slip_note, self._terminal_note, limit_note) if n)
        if notes:
            return WheelCommand(steer, omega), StepInfo(STATUS_DEGRADED, False,
                                                        time.perf_counter() - t0, notes)
        return WheelCommand(steer, omega), StepInfo(STATUS_OK, False, time.perf_counter() - t0,
                                                    status_txt)

    def _initial_guess(self, x0: np.ndarray, v_ref: float,
                       slip: SlipState) -> tuple[np.ndarray, np.ndarray]:
        """Primal start: the last solution shifted by one stage, or a straight-driving guess.

        Returns the guess and the predicted progress of each stage (relative to now) [m].
        """
        o, pb = self.options, self._pb
        n, stride = o.horizon, pb.stride
        if self._w_prev is not None:
            wp = self._w_prev
            w0 = np.concatenate([wp[stride:], wp[(n - 1) * stride + NX:n * stride],
                                 wp[n * stride:]])
            prog = w0[0:n * stride + 1:stride].copy()
            prog -= prog[0]
            w0[0:n * stride + 1:stride] = prog
        else:
            mean_slip = float(np.clip(np.mean(slip.slip_ratio), 0.0, 0.9))
            omega0 = min(v_ref / (self._r_s * (1.0 - mean_slip)), self._omega_max())
            u_guess = np.concatenate([np.zeros(4), np.full(4, omega0), np.zeros(pb.nu - 8)])
            if pb.soft_slip:
                tw = self._twist_guess
                if math.hypot(tw[0], tw[1]) < COLD_START_SPEED_FRACTION * v_ref:
                    # A body at (or near) rest has no slip angles — atan2(0, 0), whose
                    # derivatives are NaN — so the solver stopped at its first iteration
                    # ("Invalid_Number_Detected"). Start it from the body driving at the
                    # reference speed, as the progress guess does.
                    tw = np.array([v_ref, 0.0, 0.0])
                u_guess[9:12] = tw
            prog = v_ref * o.dt_s * np.arange(n + 1)
            w0 = np.empty(pb.n_w)
            for k in range(n + 1):
                xk = x0.copy()
                xk[0] = prog[k]
                if k > 0:
                    xk[NXC:] = u_guess[:8]
                w0[k * stride:k * stride + NX] = xk
                if k < n:
                    w0[k * stride + NX:(k + 1) * stride] = u_guess
        w0[0:NX] = x0
        return w0, prog

    def _shift_duals(self) -> None:
        """Shift the multipliers of the last solution by one stage, like the primal guess."""
        if self._lam_x is None or self._lam_g is None:
            return
        n, stride = self.options.horizon, self._pb.stride
        lx = self._lam_x
        self._lam_x = np.concatenate([lx[stride:], lx[(n - 1) * stride + NX:n * stride],
                                      lx[n * stride:]])
        lg = self._lam_g
        ns = 7 if self._pb.soft_slip else 0
        first = 2 * NX + ns
        other = NX + ns
        blocks = [lg[:first]] + [lg[first + k * other:first + (k + 1) * other]
                                 for k in range(n - 1)]
        b1 = blocks[1] if n > 1 else blocks[0][:NX].tolist() + blocks[0][2 * NX:].tolist()
        b1 = np.asarray(b1)
        new0 = np.concatenate([b1[:NX], blocks[0][NX:2 * NX], b1[NX:]])
        rest = blocks[2:] + [blocks[-1]] if n > 1 else []
        self._lam_g = np.concatenate([new0, *rest]) if rest else new0

    def export_c(self, directory: str | os.PathLike[str], *, iterations: int = 1) -> Path_:
        """Write C code of the solver for embedding, and return the path of the C file.

        The exported solver is CasADi's ``sqpmethod`` with its own QP solver ``qrqp`` on this
        controller's NLP (the same cost, dynamics, constraints and parameters), with the
        Gauss-Newton Hessian; ``iterations = 1`` is the real-time iteration. IPOPT and FATROP
        are libraries, not generated code: CasADi can generate their callbacks but not the
        solvers, so they are not exported. The generated function ``nmpc_solver`` has the
        inputs of ``casadi.nlpsol`` (x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0) and its outputs
        (x, f, g, lam_x, lam_g, lam_p); :meth:`solver_inputs` gives the inputs this controller
        would pass, and ``layout.txt`` beside the C file the vector layouts.
        """
        pb = self._pb
        out = pathlib.Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        jr_hess = pb.gn_hessian()
        opts: dict[str, Any] = {"expand": True, "qpsol": "qrqp", "max_iter": int(iterations),
                "print_header": False, "print_iteration": False, "print_status": False,
                "print_time": False, "error_on_fail": False, "hess_lag": jr_hess,
                "max_iter_ls": 0,
                "qpsol_options": {"print_iter": False, "print_header": False,
                                  "print_info": False, "error_on_fail": False}}
        solver = ca.nlpsol("nmpc_solver", "sqpmethod", pb.nlp, opts)
        with _working_directory(out):
            solver.generate("nmpc_solver.c", {"with_header": True})
        n, stride = self.options.horizon, pb.stride
        (out / "layout.txt").write_text(
            f"horizon {n}\nstage stride {stride} (state {NX}, input {pb.nu})\n"
            f"x: [x0, u0, x1, u1, ..., x{n}] ({pb.n_w})\n"
            f"p: {pb.p_layout} ({pb.n_p})\ng: {pb.n_g} (gap, init, ...)\n"
            "first command: steering = x[stride + 3 : stride + 7], wheel rates = x[NX + 4 : NX + 8]\n")
        return out / "nmpc_solver.c"

    def solver_inputs(self) -> dict[str, np.ndarray]:
        """The solver inputs of the last successful step (x0, p, bounds), for an exported solver."""
        return {k: np.array(v, dtype=float) for k, v in self._last_args.items()}

    def _predicted_headings(self, state: VehicleState, theta_d_now: float, theta_e_now: float,
                            prog: np.ndarray, path: Path, s_now: float) -> np.ndarray:
        """Heading θ0 of each stage: the path direction at the predicted progress plus the
        predicted heading error (of the shifted last solution; the current error otherwise)."""
        n = self.options.horizon
        if not self._pb.soft_slip:
            return np.zeros(n)
        th_e = np.full(n, theta_e_now)
        if self._w_prev is not None:
            stride = self._pb.stride
            th_e = np.array([self._w_prev[(k + 1) * stride + 2] if k + 1 <= n else theta_e_now
                             for k in range(n)])
        out = np.empty(n)
        for k in range(n):
            ahead = min(s_now + max(float(prog[k]), 0.0), path.length_m)
            out[k] = path.point_at(ahead).theta_d_rad + th_e[k]
        out[0] = state.yaw_rad
        return out

    def _slope(self, state: VehicleState) -> tuple[float, float]:
        """(slope α, downhill direction in the body frame at the current heading) [rad].

        From the measured attitude when the state has one (body-frame gravity
        −g (sin θ, cos θ sin φ, cos θ cos φ) for pitch θ and roll φ), else from the options.
        """
        o = self.options
        if state.roll_rad is not None and state.pitch_rad is not None \
                and math.isfinite(state.roll_rad) and math.isfinite(state.pitch_rad):
            gx, gy, _ = gravity_direction_from_attitude(state.roll_rad, state.pitch_rad)
            return math.asin(min(math.hypot(gx, gy), 1.0)), math.atan2(gy, gx)
        return math.radians(o.slope_deg), math.radians(o.downhill_deg) - state.yaw_rad

    def _stage_gravity(self, state: VehicleState, heading: float) -> tuple[np.ndarray, np.ndarray]:
        """In-plane gravity in the body frame and static wheel loads at a predicted heading."""
        alpha, down_now = self._slope(state)
        g = plane_gravity_body(alpha, down_now - (heading - state.yaw_rad),
                               self._model_rover.gravity_mps2)
        loads, _ = static_wheel_loads_checked(self._model_rover, g)
        return g, loads

    def _omega_max(self) -> float:
        """ω_max [rad/s]: the option, never above the rover's limit (options replaced after
        construction are not checked again)."""
        o = self.options
        lim = self.rover.omega_limit_radps
        return min(o.omega_max_radps, lim) if o.omega_max_radps is not None else lim

    def _bounds(self, omega_max_radps: float | None = None) -> _Bounds:
        o = self.options
        rate = self.rover.steer_rate_limit_radps
        if o.steer_rate_limit_radps is not None:
            rate = min(o.steer_rate_limit_radps, rate)
        omega_max = self._omega_max() if omega_max_radps is None else omega_max_radps
        return self._pb.bounds(self.rover.steer_limit_rad, rate, omega_max)

    def _states(self, w: np.ndarray) -> np.ndarray:
        """The stage states x_0..x_N of a solution vector, one row each (a copy)."""
        n, s = self.options.horizon, self._pb.stride
        x = np.empty((n + 1, NX))
        x[:n] = w[:n * s].reshape(n, s)[:, :NX]
        x[n] = w[n * s:n * s + NX]
        return x

    def _inputs(self, w: np.ndarray) -> np.ndarray:
        """The stage inputs u_0..u_{N−1} of a solution vector, one row each (a copy)."""
        n, s = self.options.horizon, self._pb.stride
        return w[:n * s].reshape(n, s)[:, NX:].copy()





def predict_steady_slip(rover: RoverParams, soil: SoilParams, slope_rad: float,
                        downhill_body_rad: float, steer_rad: Any, omega_radps: Any,
                        twist_guess: Any = None, contact: ContactModel = INDEPENDENT,
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The slips the NMPC's ``"predict"`` model gives for a steady state on a plane.

    The same equations as a stage of the OCP: static loads on the slope, the force balance of
    :func:`slipctl.force_balance.balance_residual` with the smooth force model, solved for the
    twist by Newton's method (``casadi.rootfinder``).

    Returns
    -------
    (s (4,), β (4,) [rad], twist (v_x, v_y, ω_z))
    """
    offsets = rover_wheel_offsets(rover)
    g = plane_gravity_body(slope_rad, downhill_body_rad, rover.gravity_mps2)
    loads, _ = static_wheel_loads_checked(rover, g)
    fm = smooth_force_model(rover.wheel, soil, contact=contact)
    steer = np.broadcast_to(np.asarray(steer_rad, dtype=float), (4,)).copy()
    omega = np.broadcast_to(np.asarray(omega_radps, dtype=float), (4,)).copy()
    tw = ca.SX.sym("twist", 3)

    def forces(slip: Any, beta: Any) -> Any:
        return fm.forces(ca.DM(loads), slip, beta)

    res = balance_residual(tw[0], tw[1], tw[2], ca.DM(steer), ca.DM(omega), float(g[0]),
                           float(g[1]), rover, forces, offsets=offsets)
    solver = ca.rootfinder("steady", "newton", ca.Function("r", [tw], [ca.vertcat(*res)]),
                           {"error_on_fail": False, "abstol": 1e-10})
    if twist_guess is None:
        twist_guess = [0.8 * rover.wheel.shearing_radius_m * float(np.mean(omega)), 0.0, 0.0]
    x = np.array(solver(ca.DM(twist_guess))).ravel()
    s, beta, _ = wheel_slips(x[0], x[1], x[2], steer, omega, offsets,
                             rover.wheel.shearing_radius_m)
    return np.asarray(s, float), np.asarray(beta, float), x

__all__ = ["NMPCController", "NMPCOptions", "NMPCWeights", "build_count", "predict_steady_slip"]
