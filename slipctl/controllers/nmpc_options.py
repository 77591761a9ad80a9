"""Settings of :class:`~slipctl.controllers.nmpc.NMPCController`: its cost weights and
options (docs/design.md §10).

They live apart from the controller: a module that only reads or checks these settings need
not import CasADi.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from slipctl._validate import check_int, check_range
from slipctl.controllers.paper import SLIP_ANGLE_SOURCES
from slipctl.errors import ConfigError
from slipctl.params import PaperGains, SoilParams, WheelParams

_DATACLASS = dict(frozen=True, slots=True, kw_only=True)

SOLVERS = ("ipopt", "fatrop", "sqp-rti")
SLIP_MODES = ("hold", "predict")
INTEGRATORS = ("rk4", "euler")
QP_SOLVERS = ("osqp", "qrqp", "qpoases", "daqp", "proxqp", "hpipm")
#: Compiler flags of a ``jit`` build unless NMPCOptions.jit_flags says otherwise.
JIT_DEFAULT_FLAGS = ("-O1",)
#: Compilers tried, in order, when NMPCOptions.jit_compiler is None.
JIT_COMPILERS = ("cc", "gcc")
# The compiler and its flags reach a shell: single words of a plain alphabet only.
_FLAG = re.compile(r"-[A-Za-z0-9_=.,+:-]+")
_COMMAND = re.compile(r"[A-Za-z0-9_./+-]+")

# Order of the weights in the parameter vector (NMPCWeights fields).
WEIGHT_NAMES = ("lateral", "heading", "vehicle_slip", "speed", "steer_rate", "steer_rate_change",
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
        for name in WEIGHT_NAMES:
            object.__setattr__(self, name, check_range("NMPCWeights", name, getattr(self, name),
                                                       0.0, 1e9))

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in WEIGHT_NAMES], dtype=float)


@dataclass(**_DATACLASS)
class NMPCOptions:
    """Settings of :class:`~slipctl.controllers.nmpc.NMPCController`.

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
        the rover's limits: :class:`~slipctl.controllers.nmpc.NMPCController` refuses a larger value with a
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
        The fallback law's ``slip_angles``
        (:class:`~slipctl.controllers.paper.SlipCompensationController`): ``"per_wheel"``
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


__all__ = ["NMPCOptions", "NMPCWeights"]
