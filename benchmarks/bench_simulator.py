"""Simulator speed as a multiple of real time on one core, the paper's law driving.

Scenario: the paper's side slope (10°, straight 1.07 m path, test-bed rover), 30 s of simulated
time at the default 0.1 s step, control every 0.5 s with truth slip. Baseline: real time (1×).

    python benchmarks/bench_simulator.py
"""

from __future__ import annotations

import _common

from experiments.config import expand
from experiments.scenario import build_controller, build_scenario, build_simulator

SIM_SECONDS = 30.0


def run(slip_model: str) -> float:
    (spec,) = expand({"terrain": {"slope_deg": 10.0}, "path": {"length_m": 5.0},
                      "sim": {"slip_model": slip_model}})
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
          "dt 0.1 s, one core (median of 3)")
    print("| slip model | × real time |")
    print("|---|---|")
    for model in ("quasi_static", "scripted"):
        print(f"| {model} | {run(model):.0f} |")


if __name__ == "__main__":
    main()
