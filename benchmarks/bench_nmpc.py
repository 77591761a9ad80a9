"""NMPC solve time per step at N = 20 on one core, against IPOPT through ca.Opti and do-mpc.

Every solver runs its own closed loop on the NMPC's model with held slip (the rover at 0.03 m
off a left arc of 1.5 m radius, slips s = 0.15, β = −0.05 rad), 60 control steps of 0.5 s, and
the solve time of each step is recorded (the controllers' own step time, i.e. the whole
``step``; the baselines' solve call). Baselines, timed in the same run on the same OCP:

- IPOPT through ``casadi.Opti`` (MX graph, the same cost, dynamics and bounds);
- do-mpc (``do_mpc.controller.MPC``, discrete-time model with the same one-step map, IPOPT),
  the benchmark-only extra ``pip install .[benchmarks]``; skipped with a note if missing.

With ``--jit`` FATROP is also timed with its functions compiled by the C compiler
(``NMPCOptions.jit``, the default flags), and each ``--jit-flags=-O2`` (one flag set, e.g.
``--jit-flags="-O2 -march=native"``) adds one such row; the build time of each is printed below
the table. Also printed: the median time
of each controller's step outside its solver call (Python around the solver).

Run: ``python benchmarks/bench_nmpc.py [--steps 60] [--jit] [--jit-flags=-O1 ...]``.
"""

from __future__ import annotations

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import _common  # noqa: F401  (one thread per pool, repository on sys.path)
import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from slipctl.controllers import NMPCController, NMPCOptions  # noqa: E402
from slipctl.controllers.nmpc_options import JIT_DEFAULT_FLAGS  # noqa: E402
from slipctl.kinematics import (  # noqa: E402
    rover_wheel_offsets,
    twist_from_wheel_velocities,
    wheel_velocities_from_slips,
)
from slipctl.params import RoverParams  # noqa: E402
from slipctl.path import ArcPath  # noqa: E402
from slipctl.types import SlipState, VehicleState  # noqa: E402

ROVER = RoverParams.ishigami_testbed()
PATH = ArcPath.from_start((0.0, 0.0), 0.0, 1.5, 3.0)
S_TRUE, B_TRUE = np.full(4, 0.15), np.full(4, -0.05)
#: No time budget: every step's solve is timed, none is replaced by the fallback on a slow machine.
NO_BUDGET = 60.0


def _advance(pose: list[float], steer: np.ndarray, omega: np.ndarray) -> None:
    offsets = rover_wheel_offsets(ROVER)
    vbx, vby = wheel_velocities_from_slips(omega, S_TRUE, B_TRUE, steer,
                                           ROVER.wheel.shearing_radius_m)
    vx, vy, w, _ = twist_from_wheel_velocities(vbx, vby, offsets)
    for _ in range(5):
        x, y, yaw = pose
        pose[0] = x + 0.1 * (vx * math.cos(yaw) - vy * math.sin(yaw))
        pose[1] = y + 0.1 * (vx * math.sin(yaw) + vy * math.cos(yaw))
        pose[2] = yaw + 0.1 * w


def closed_loop(step, steps: int) -> tuple[np.ndarray, int]:  # noqa: ANN001
    """Run ``step(state, slip, t) -> (steer, omega, seconds, ok)``; solve times and failures."""
    pose, steer = [0.0, 0.03, 0.0], np.zeros(4)
    times, fails = [], 0
    for k in range(steps):
        st = VehicleState(x_m=pose[0], y_m=pose[1], yaw_rad=pose[2], vx_mps=0.04,
                          steer_rad=steer)
        steer, omega, sec, ok = step(st, SlipState(S_TRUE, B_TRUE, 0.0), 0.5 * k)
        times.append(sec)
        fails += int(not ok)
        _advance(pose, steer, omega)
    return np.array(times), fails


def controller_step(c: NMPCController, outside: list[float] | None = None):  # noqa: ANN201
    """A closed-loop step of the controller; ``outside`` collects each step's time outside the
    solver call (the whole step less ``last_stats["solve_s"]``)."""
    def step(st, slip, t):  # noqa: ANN001, ANN202
        cmd, info = c.step(st, slip, PATH, t)
        if outside is not None:
            outside.append(info.solve_time_s - c.last_stats.get("solve_s", math.nan))
        return cmd.steer_rad, cmd.omega_radps, info.solve_time_s, not info.fallback
    return step


def opti_step(ref: NMPCController):  # noqa: ANN201
    """IPOPT through ca.Opti on the same NLP (the controller fills parameters and bounds)."""
    pb = ref._pb
    fg = ca.Function("fg", [pb.nlp["x"], pb.nlp["p"]], [pb.nlp["f"], pb.nlp["g"]])
    opti = ca.Opti()
    w = opti.variable(pb.n_w)
    p = opti.parameter(pb.n_p)
    lbw, ubw = opti.parameter(pb.n_w), opti.parameter(pb.n_w)
    f, g = fg(w, p)
    opti.minimize(f)
    opti.subject_to(g == 0)
    opti.subject_to(opti.bounded(lbw, w, ubw))
    opti.solver("ipopt", {"expand": True, "print_time": False},
                {"print_level": 0, "sb": "yes", "tol": ref.options.tol, "mu_init": 1e-3,
                 "warm_start_init_point": "yes", "max_iter": ref.options.max_iter})
    state = {"w": None}

    def step(st, slip, t):  # noqa: ANN001, ANN202
        ref.step(st, slip, PATH, t)  # fills the parameters exactly as the controller does
        a = ref.solver_inputs()
        lb = np.where(np.isfinite(a["lbx"]), a["lbx"], -1e20)
        ub = np.where(np.isfinite(a["ubx"]), a["ubx"], 1e20)
        opti.set_value(p, a["p"])
        opti.set_value(lbw, lb)
        opti.set_value(ubw, ub)
        opti.set_initial(w, a["x0"])
        t0 = time.perf_counter()
        try:
            sol = opti.solve()
            ok = True
            wv = np.asarray(sol.value(w)).ravel()
        except RuntimeError:
            ok = False
            wv = np.asarray(opti.debug.value(w)).ravel()
        sec = time.perf_counter() - t0
        s = pb.stride
        state["w"] = wv
        return wv[s + 3:s + 7], np.clip(wv[15 + 4:15 + 8], 0, ROVER.omega_limit_radps), sec, ok
    return step


def dompc_step(ref: NMPCController):  # noqa: ANN201
    """do-mpc on the same OCP: discrete model x+ = F(x, u) with the curvature and slips as
    time-varying parameters, the same stage and terminal costs, input-change penalties as its
    ``rterm`` and the same bounds; IPOPT with the same options."""
    import do_mpc

    pb, o = ref._pb, ref.options
    n = o.horizon
    model = do_mpc.model.Model("discrete", "SX")
    x = model.set_variable("_x", "x", (15, 1))
    u = model.set_variable("_u", "u", (8, 1))
    kap = model.set_variable("_tvp", "kappa")
    sl = model.set_variable("_tvp", "s", (4, 1))
    be = model.set_variable("_tvp", "beta", (4, 1))
    model.set_rhs("x", pb.F(x, u, kap, sl, be))
    twist, res, beta0, p_dot = pb.outputs(x, u, kap, sl, be)
    wt = o.weights
    v_ref = o.fallback_gains.v_d_mps
    lterm = (wt.lateral * x[1] ** 2 + wt.heading * x[2] ** 2 + wt.vehicle_slip * beta0 ** 2
             + wt.speed * (p_dot - v_ref) ** 2 + wt.steer_rate * ca.sumsqr(u[0:4])
             + wt.residual * ca.sumsqr(res)) * o.dt_s
    model.set_expression("lterm", lterm)
    e = x[1:7]
    model.set_variable("_tvp", "P", (36, 1))
    term_p = model.tvp["P"]
    model.set_expression("mterm", wt.terminal * ca.bilin(ca.reshape(term_p, 6, 6), e, e))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.set_param(n_horizon=n, t_step=o.dt_s, store_full_solution=False,
                  nlpsol_opts={"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                               "ipopt.tol": o.tol, "ipopt.mu_init": 1e-3,
                               "ipopt.max_iter": o.max_iter})
    mpc.set_objective(lterm=model.aux["lterm"], mterm=model.aux["mterm"])
    mpc.set_rterm(u=np.array([wt.steer_rate_change] * 4 + [wt.omega_change] * 4) * o.dt_s)
    lim, rate = ROVER.steer_limit_rad, ROVER.steer_rate_limit_radps
    mpc.bounds["lower", "_x", "x"] = np.array([-np.inf] * 3 + [-lim] * 4 + [-np.inf] * 8)
    mpc.bounds["upper", "_x", "x"] = np.array([np.inf] * 3 + [lim] * 4 + [np.inf] * 8)
    mpc.bounds["lower", "_u", "u"] = np.array([-rate] * 4 + [0.0] * 4)
    mpc.bounds["upper", "_u", "u"] = np.array([rate] * 4 + [ROVER.omega_limit_radps] * 4)
    current = {"p": None}
    tvp = mpc.get_tvp_template()

    def tvp_fun(t_now):  # noqa: ANN001, ANN202
        a = current["p"]
        if a is None:
            return tvp
        lo, _ = pb.p_layout["stage"]
        tlo, thi = pb.p_layout["terminal_P"]
        for k in range(n + 1):
            sp = a[lo + 15 * min(k, n - 1):lo + 15 * (min(k, n - 1) + 1)]
            tvp["_tvp", k, "kappa"] = sp[0]
            tvp["_tvp", k, "s"] = sp[1:5]
            tvp["_tvp", k, "beta"] = sp[5:9]
            tvp["_tvp", k, "P"] = a[tlo:thi]
        return tvp

    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()
    first = {"done": False}

    def step(st, slip, t):  # noqa: ANN001, ANN202
        ref.step(st, slip, PATH, t)
        a = ref.solver_inputs()
        current["p"] = a["p"]
        x0 = a["p"][:15]
        if not first["done"]:
            mpc.x0 = x0
            mpc.set_initial_guess()
            first["done"] = True
        t0 = time.perf_counter()
        u0 = np.asarray(mpc.make_step(x0)).ravel()
        sec = time.perf_counter() - t0
        ok = bool(mpc.solver_stats["success"])
        steer = np.clip(x0[3:7] + o.dt_s * u0[0:4], -lim, lim)
        return steer, u0[4:8], sec, ok
    return step


def summary(name: str, times: np.ndarray, fails: int, ref: float | None) -> str:
    med, p99 = 1e3 * np.median(times[3:]), 1e3 * np.percentile(times[3:], 99)
    ratio = "" if ref is None else f"{ref / med:8.1f}×"
    return f"| {name:32s} | {med:8.2f} | {p99:8.2f} | {fails:3d} | {ratio} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--jit", action="store_true",
                    help=f"also time FATROP built with jit (flags {' '.join(JIT_DEFAULT_FLAGS)})")
    ap.add_argument("--jit-flags", action="append", default=[], metavar="FLAGS",
                    help='also time FATROP built with jit and these flags; repeat for more '
                         'rows (e.g. --jit-flags=-O0 --jit-flags="-O2 -march=native")')
    args = ap.parse_args()
    _common.pin_to_one_core()
    rows, outside, builds = {}, {}, {}
    variants: list[tuple[str, dict]] = [
        ("ipopt", {"solver": "ipopt"}), ("fatrop", {"solver": "fatrop"}),
        ("sqp-rti (hpipm)", {"solver": "sqp-rti", "qp_solver": "hpipm"}),
        ("sqp-rti (osqp)", {"solver": "sqp-rti", "qp_solver": "osqp"})]
    flag_sets = ([JIT_DEFAULT_FLAGS] if args.jit else []) + [tuple(f.split()) for f in
                                                            args.jit_flags]
    for flags in dict.fromkeys(flag_sets):
        variants.append((f"fatrop, jit {' '.join(flags)}",
                         {"solver": "fatrop", "jit": True, "jit_flags": flags}))
    for name, kw in variants:
        t0 = time.perf_counter()
        c = NMPCController(ROVER, NMPCOptions(time_budget_s=NO_BUDGET, **kw))
        builds[name] = time.perf_counter() - t0
        closed_loop(controller_step(c), 3)  # first calls build derivatives
        c.reset()
        outside[name] = []
        rows[name] = closed_loop(controller_step(c, outside[name]), args.steps)
    ref = NMPCController(ROVER, NMPCOptions(solver="ipopt", time_budget_s=NO_BUDGET))
    rows["IPOPT via ca.Opti (baseline)"] = closed_loop(opti_step(ref), args.steps)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref2 = NMPCController(ROVER, NMPCOptions(solver="ipopt", time_budget_s=NO_BUDGET))
            rows["do-mpc, IPOPT (baseline)"] = closed_loop(dompc_step(ref2), args.steps)
    except ImportError:
        print("do-mpc is not installed (pip install .[benchmarks]): its row is skipped")
    print(f"NMPC solve time per step, N = {ref.options.horizon}, one core, {args.steps} steps "
          "(closed loop on the model, held slip)\n")
    print("| solver | median [ms] | p99 [ms] | failed | do-mpc / this (median) |")
    print("|---|---|---|---|---|")
    dompc = rows.get("do-mpc, IPOPT (baseline)")
    d_med = None if dompc is None else 1e3 * float(np.median(dompc[0][3:]))
    opti_med = 1e3 * float(np.median(rows["IPOPT via ca.Opti (baseline)"][0][3:]))
    for name, (times, fails) in rows.items():
        print(summary(name, times, fails, d_med))
    print("\nca.Opti / this: " + ", ".join(
        f"{name} {opti_med / (1e3 * float(np.median(t[3:]))):.1f}×" for name, (t, _) in
        rows.items()))
    print("\nstep outside the solver call, median [ms]: " + ", ".join(
        f"{name} {1e3 * float(np.median(v[3:])):.3f}" for name, v in outside.items()))
    jit_builds = {k: v for k, v in builds.items() if ", jit" in k}
    if jit_builds:
        print("build time (the controller's construction) [s]: " + ", ".join(
            f"{name} {builds[name]:.1f}" for name in ("fatrop", *jit_builds)))


if __name__ == "__main__":
    main()
