"""Simulator speed as a multiple of real time on one core, the paper's law driving.

Scenario: the paper's side slope (10°, straight path, test-bed rover), 30 s of simulated time,
control every 0.5 s with truth slip, default ground inhomogeneity. Each slip model at the default
0.1 s step, and the exact model also at 0.25 s. Baseline: real time (1×).

    python benchmarks/bench_simulator.py
"""

from __future__ import annotations

import _common

from experiments.config import expand
from experiments.scenario import build_controller, build_scenario, build_simulator

SIM_SECONDS = 30.0


def run(slip_model: str, dt_s: float = 0.1) -> float:
    (spec,) = expand({"terrain": {"slope_deg": 10.0}, "path": {"length_m": 5.0},
                      "sim": {"slip_model": slip_model, "dt_s": dt_s}})
    sc = build_scenario(spec.config)
    rngs = sc.rngs()
    sim = build_simulator(sc, rngs)
    ctrl = build_controller(sc)
    n = round(SIM_SECONDS / sim.dt_s)
    per = round(0.5 / sim.dt_s)
    cmd = None

    def go() -> None:
        nonlocal cmd
        for k in range(n):
            if k % per == 0:
                cmd, _ = ctrl.step(sim.vehicle_state, sim.slip_state, sc.path, sim.t_s)
            sim.step(cmd)

    return SIM_SECONDS / _common.median_time(go, repeats=3)


def main() -> None:
    _common.pin_to_one_core()
    print(f"simulator speed, paper's law on a 10° side slope, {SIM_SECONDS:g} s simulated, "
          "one core (median of 3); baseline: real time = 1×")
    print("| slip model | step [s] | × real time |")
    print("|---|---|---|")
    for model, dt in (("quasi_static", 0.1), ("tabulated", 0.1), ("scripted", 0.1),
                      ("quasi_static", 0.25)):
        print(f"| {model} | {dt:g} | {run(model, dt):.0f} |")


if __name__ == "__main__":
    main()
