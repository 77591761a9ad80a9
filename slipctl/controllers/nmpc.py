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
new episode therefore reuses the built solver. The settings are in
:mod:`slipctl.controllers.nmpc_options`, the problem and its build in
:mod:`slipctl.controllers.nmpc_problem`; this module holds the controller.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import pathlib
import time
from pathlib import Path as Path_
from typing import Any

import casadi as ca
import numpy as np

from slipctl.controllers import _inputs
from slipctl.controllers.nmpc_options import (
    NMPCOptions,
    NMPCWeights,
)
from slipctl.controllers.nmpc_problem import (
    NS,
    NT,
    NX,
    NXC,
    Bounds,
    Structure,
    build_count,
    built_problem,
    working_directory,
)
from slipctl.controllers.paper import SlipCompensationController
from slipctl.errors import ConfigError
from slipctl.force_balance import balance_residual, plane_gravity_body
from slipctl.kinematics import (
    rover_wheel_offsets,
    slip_limited_speed,
    slip_limited_wheel_rate,
    wheel_slips,
    wrap_angle,
)
from slipctl.loads import gravity_direction_from_attitude, static_wheel_loads_checked
from slipctl.params import RoverParams, SoilParams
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

#: Owed steps of the fallback law kept for its next command (``NMPCController._law_command``):
#: the step itself, the one before (the law's held steering) and the one before that (the θ̇_e
#: memory of the one before).
_LAW_REPLAY = 3

#: Below this fraction of the reference speed the current twist is no start for predict mode's
#: twist variables (a cold start from rest): the body driving at the reference speed is.
COLD_START_SPEED_FRACTION = 0.1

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
        self._structure = Structure.of(o, self._offsets, self._r_s, model_rover)
        self._pb = built_problem(self._structure)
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
    def structure(self) -> Structure:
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
        with working_directory(out):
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

    def _bounds(self, omega_max_radps: float | None = None) -> Bounds:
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
