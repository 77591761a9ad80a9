"""Throughput of the terramechanics model, its load solver, the (W, T) inversion and the map.

Run on one core, e.g. ``OMP_NUM_THREADS=1 python benchmarks/bench_terramechanics.py``.
Prints medians over repeats and the ratio to the baseline measured in the same run: adaptive
``scipy.integrate.quad`` of the same model on the same inputs, with a lean scalar integrand in
plain ``math`` (written here, checked against the library at start-up; the library's own
``wheel_forces_quad`` goes through NumPy for every integrand value and is slower still, it is
timed too), and for the inversion ``scipy.optimize.fsolve`` on that quad model.
"""

from __future__ import annotations

import math  # noqa: E402
import time  # noqa: E402

import _common  # noqa: I001  (first: one core, import path)
import numpy as np  # noqa: E402
from scipy.integrate import quad  # noqa: E402
from scipy.optimize import fsolve  # noqa: E402

from estimation.terramechanics import invert_load_torque  # noqa: E402
from slipctl.force_map import ForceMap  # noqa: E402
from slipctl.params import SoilParams, WheelParams  # noqa: E402
from slipctl.terramechanics import (  # noqa: E402
    forces_at_load,
    wheel_forces,
    wheel_forces_quad,
)

WHEEL = WheelParams.ding_wh2(0.015)
SOIL = SoilParams.ding_simulant_wh2()


def quad_scalar(theta1: float, s: float, beta: float, epsrel: float = 1e-6
                ) -> tuple[float, float, float, float]:
    """Baseline: (W, DP, T, F_y) by scipy.integrate.quad with a plain-math scalar integrand.

    The same equations as slipctl.terramechanics [D eqs 16–22] (checked in main()); kept lean
    so that the baseline is what a careful scalar implementation costs.
    """
    wh, so = WHEEL, SOIL
    r, b, rs = wh.radius_m, wh.width_m, wh.shearing_radius_m
    n_exp = so.n0 + so.n1 * max(s, 0.0)
    t2, tm = so.c3 * theta1, (so.c1 + so.c2 * s) * theta1
    c1 = math.cos(theta1)
    t1p = math.acos(r * c1 / wh.lug_tip_radius_m)
    st1p = math.sin(t1p)
    rho = 1.0 - s if s >= 0.0 else 1.0 / (1.0 + s)
    k = (so.k_c / b + so.k_phi) * r**n_exp
    tphi, kx, ky = math.tan(so.friction_angle_rad), so.shear_modulus_m, so.lateral_shear_modulus
    tb = math.tan(beta)

    def stress(th: float) -> tuple[float, float, float]:
        eq = th if th >= tm else theta1 - (th - t2) / (tm - t2) * (theta1 - tm)
        sig = k * max(math.cos(eq) - c1, 0.0) ** n_exp
        tmax = so.cohesion_Pa + sig * tphi
        j = rs * ((t1p - th) - rho * (st1p - math.sin(th)))
        jy = rs * rho * (theta1 - th) * tb
        return (sig, math.copysign(tmax * -math.expm1(-abs(j) / kx), j),
                math.copysign(tmax * -math.expm1(-abs(jy) / ky), jy))

    def integ(fn) -> float:
        return quad(fn, t2, theta1, points=[tm], epsrel=epsrel, epsabs=0.0, limit=200)[0]

    def w_f(th: float) -> float:
        sg, ta, _ = stress(th)
        return r * sg * math.cos(th) + rs * ta * math.sin(th)

    def dp_f(th: float) -> float:
        sg, ta, _ = stress(th)
        return rs * ta * math.cos(th) - r * sg * math.sin(th)

    return (b * integ(w_f), b * integ(dp_f), rs * rs * b * integ(lambda th: stress(th)[1]),
            -b * rs * integ(lambda th: stress(th)[2]))


def main() -> None:
    rng = np.random.default_rng(0)
    print("slipctl terramechanics benchmark (Wh2 h = 15 mm on the Wh2 simulant, one core)")

    # -- forward model at given θ1 -----------------------------------------------------------
    n_q = 20
    t1_q = rng.uniform(0.15, 0.6, n_q)
    s_q = rng.uniform(-0.3, 0.8, n_q)
    b_q = rng.uniform(-0.5, 0.5, n_q)

    # The baseline computes the same model.
    f0 = wheel_forces(t1_q[0], s_q[0], WHEEL, SOIL, b_q[0])
    ref0 = quad_scalar(t1_q[0], s_q[0], b_q[0], epsrel=1e-10)
    got0 = (f0.load_N, f0.drawbar_pull_N, f0.torque_Nm, f0.lateral_N)
    assert np.allclose(got0, ref0, rtol=1e-4, atol=1e-6), (got0, ref0)

    def quad_all() -> None:
        for a, b, c in zip(t1_q, s_q, b_q, strict=True):
            quad_scalar(a, b, c)

    def quad_lib() -> None:
        for a, b, c in zip(t1_q[:3], s_q[:3], b_q[:3], strict=True):
            wheel_forces_quad(a, b, WHEEL, SOIL, c, epsrel=1e-6)

    t_quad = _common.time_per_call(quad_all, repeats=5) / n_q
    t_lib = _common.time_per_call(quad_lib, repeats=3) / 3
    print(f"\nwheel_forces (θ1 given): baseline scipy.integrate.quad, scalar math integrand "
          f"{1 / t_quad:8.0f} eval/s ({t_quad * 1e6:.0f} µs each, epsrel 1e-6); "
          f"library wheel_forces_quad {1 / t_lib:6.1f} eval/s")
    for batch in (1, 4, 32, 1000, 10000):
        t1 = rng.uniform(0.15, 0.6, batch)
        s = rng.uniform(-0.3, 0.8, batch)
        b = rng.uniform(-0.5, 0.5, batch)
        dt = _common.time_per_call(lambda t1=t1, s=s, b=b: wheel_forces(t1, s, WHEEL, SOIL, b))
        print(f"  batch {batch:6d}: {dt * 1e6:9.1f} µs/call  {batch / dt:10.0f} eval/s  "
              f"x{t_quad * batch / dt:8.0f} vs quad")

    # -- forces at a load (θ1 solved) --------------------------------------------------------
    print("\nforces_at_load (θ1 solved for the load):")
    for batch in (4, 32, 1000):
        load = rng.uniform(40.0, 120.0, batch)
        s = rng.uniform(-0.3, 0.8, batch)
        b = rng.uniform(-0.5, 0.5, batch)
        dt_cold = _common.time_per_call(lambda load=load, s=s, b=b: forces_at_load(load, s, b, WHEEL,
                                                                         SOIL))
        prev = forces_at_load(load, s, b, WHEEL, SOIL).theta1_rad
        load2 = load * (1.0 + 0.002 * rng.standard_normal(batch))  # next step of a simulation
        dt_warm = _common.time_per_call(lambda load2=load2, s=s, b=b, prev=prev: forces_at_load(
            load2, s, b, WHEEL, SOIL, theta1_guess_rad=prev))
        print(f"  batch {batch:6d}: cold {dt_cold * 1e6:9.1f} µs/call ({batch / dt_cold:8.0f}/s)"
              f"   warm (0.2 % load change) {dt_warm * 1e6:9.1f} µs/call "
              f"({batch / dt_warm:8.0f}/s)")

    # -- force map -----------------------------------------------------------------------------
    t0 = time.perf_counter()
    fm = ForceMap(WHEEL, SOIL)
    t_build = time.perf_counter() - t0
    print(f"\nForceMap: build {t_build:.2f} s (default grids)")
    for batch in (4, 32, 1000):
        load = rng.uniform(40.0, 120.0, batch)
        s = rng.uniform(-0.3, 0.8, batch)
        b = rng.uniform(-0.5, 0.5, batch)
        dt = _common.time_per_call(lambda load=load, s=s, b=b: fm.evaluate(load, s, b))
        print(f"  evaluate batch {batch:6d}: {dt * 1e6:9.1f} µs/call  {batch / dt:10.0f} eval/s")

    # -- inversion -------------------------------------------------------------------------------
    def fsolve_one(w_m: float, t_m: float) -> None:
        def res(x):
            w, _, tq, _ = quad_scalar(x[1], x[0], 0.0, epsrel=1e-8)
            return [(w - w_m) / w_m, (tq - t_m) / (w_m * WHEEL.radius_m)]
        fsolve(res, [0.2, 0.3], xtol=1e-10)

    n_b = 4
    load_b = rng.uniform(40.0, 120.0, n_b)
    s_b = rng.uniform(0.0, 0.5, n_b)
    tq_b = forces_at_load(load_b, s_b, 0.0, WHEEL, SOIL).torque_Nm

    def fsolve_all() -> None:
        for w_m, t_m in zip(load_b, tq_b, strict=True):
            fsolve_one(w_m, t_m)

    t_fs = _common.time_per_call(fsolve_all, repeats=3) / n_b
    print(f"\ninvert_load_torque: baseline scipy fsolve on the quad model {1 / t_fs:8.1f} inv/s "
          f"({t_fs * 1e3:.1f} ms each)")
    for batch in (1, 4, 32, 1000):
        load = rng.uniform(40.0, 120.0, batch)
        s = rng.uniform(0.0, 0.5, batch)
        tq = forces_at_load(load, s, 0.0, WHEEL, SOIL).torque_Nm
        cold = _common.time_per_call(lambda load=load, tq=tq: invert_load_torque(
            load, tq, WHEEL, SOIL, load_std_N=2.0, torque_std_Nm=0.05), repeats=5)
        first = invert_load_torque(load, tq, WHEEL, SOIL, load_std_N=2.0, torque_std_Nm=0.05)
        load2 = load * 1.002
        tq2 = tq * 1.002
        warm = _common.time_per_call(lambda load2=load2, tq2=tq2, first=first: invert_load_torque(
            load2, tq2, WHEEL, SOIL, load_std_N=2.0, torque_std_Nm=0.05, initial=first),
            repeats=5)
        print(f"  batch {batch:6d}: cold {batch / cold:9.0f} inv/s ({cold * 1e3:7.2f} ms/call, "
              f"x{t_fs * batch / cold:6.0f})   warm {batch / warm:9.0f} inv/s "
              f"({warm * 1e3:7.2f} ms/call, x{t_fs * batch / warm:6.0f})")


if __name__ == "__main__":
    main()
