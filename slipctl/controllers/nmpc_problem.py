"""The NMPC's optimal control problem (docs/design.md §10.4).

The model of :mod:`slipctl.controllers.nmpc`, written as a CasADi SX graph and laid out stage by
stage for FATROP: the built solver (plain or compiled), its bounds layout and helper functions,
one per :class:`Structure` and process (:func:`built_problem`).
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from slipctl.controllers.nmpc_options import JIT_COMPILERS, WEIGHT_NAMES, NMPCOptions
from slipctl.errors import ConfigError
from slipctl.force_balance import balance_residual
from slipctl.kinematics import (
    slip_angle,
    twist_from_wheel_velocities,
    wheel_slips,
    wheel_velocities,
    wheel_velocities_from_slips,
)
from slipctl.params import RoverParams, SoilParams
from slipctl.smooth_forces import smooth_force_model
from slipctl.terramechanics import INDEPENDENT, ContactModel

NXC = 7  # the model's own states: p, l_e, θ_e, δ1..δ4
NX = NXC + 8  # ... and the previous input (δ̇, ω), so that input changes are stage-wise costs
NT = 6   # terminal cost on l_e, θ_e, δ1..δ4
NU_HOLD = 8   # δ̇1..δ̇4, ω1..ω4
NS = 15  # stage parameters: κ, s(4), β(4), in-plane gravity (g_x, g_y), loads W(4)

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
class Bounds:
    """Variable bounds of one set of limits, as arrays and as the solver's DM arguments."""

    lbx: np.ndarray
    ubx: np.ndarray
    lbx_dm: Any
    ubx_dm: Any


@dataclass(frozen=True)
class Structure:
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
           model_rover: RoverParams) -> Structure:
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


class Problem:
    """The built NLP of one structure, its bounds layout and helper functions."""

    def __init__(self, st: Structure) -> None:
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
        nw = len(WEIGHT_NAMES)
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
        wv = {name: w[i] for i, name in enumerate(WEIGHT_NAMES)}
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
            sq = {name: ca.sqrt(dt * wv[name]) for name in WEIGHT_NAMES}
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
        self._bounds: dict[tuple[float, float, float], Bounds] = {}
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

    def violation(self, w: np.ndarray, p: Any, bounds: Bounds) -> float:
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
               omega_max_radps: float) -> Bounds:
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
            b = Bounds(lb, ub, ca.DM(lb), ca.DM(ub))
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
    def _plugin_name(st: Structure) -> str:
        return {"ipopt": "ipopt", "fatrop": "fatrop", "sqp-rti": "sqpmethod"}[st.solver]

    def _options(self, st: Structure) -> dict[str, Any]:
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
        wd = dict(zip(WEIGHT_NAMES, weights, strict=True))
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
def working_directory(path: str | os.PathLike[str]) -> Iterator[None]:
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
def _jit_workspace(st: Structure) -> Iterator[dict[str, Any]]:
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
        with working_directory(tmp):
            yield opts
    except RuntimeError as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        why = next((ln for ln in reversed(lines) if "failed" in ln), lines[-1] if lines else "")
        why = why.split(": ", 1)[1] if why.startswith(".../") and ": " in why else why
        raise ConfigError(f"NMPCOptions.jit = True: building the solver with "
                          f"{st.jit_compiler} {' '.join(st.jit_flags)} failed: {why}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


_CACHE: dict[Structure, Problem] = {}
_CACHE_LOCK = threading.Lock()


def built_problem(st: Structure) -> Problem:
    """The built problem of a structure, built on first use and kept for the process."""
    with _CACHE_LOCK:
        pb = _CACHE.get(st)
        if pb is None:
            pb = _CACHE[st] = Problem(st)
        return pb


def build_count() -> int:
    """Number of distinct NMPC problems built in this process (each is built once)."""
    return len(_CACHE)
