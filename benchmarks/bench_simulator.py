"""Simulator speed as a multiple of real time on one core, the paper's law driving.

Scenario: the paper's side slope (10°, straight path, test-bed rover), 30 s of simulated time,
control every 0.5 s with truth slip, default ground inhomogeneity, 0.1 s steps. Plants: the
realistic plant (slip dynamics, combined slip, actuators, soil field; docs/design.md §8.11–8.12)
and the quasi-static one, each on the tabulated and on the exact forces; the scripted slip model;
the exact quasi-static plant also at 0.25 s. Each configuration is timed in turns with the
others, ``--rounds`` times, and the table gives the median wall time per simulated second (×
real time), the p99 over the rounds, and the ratio to the quasi-static plant on the tabulated
forces (the plant before the realism) measured in the same rounds. The force tables are built
before timing. Wall and CPU (process) time both: on a shared machine the CPU time is the steadier.

    python benchmarks/bench_simulator.py [--rounds N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import _common
import numpy as np

from experiments.config import expand
from experiments.scenario import build_controller, build_scenario, build_simulator

SIM_SECONDS = 30.0
CASES = (("realistic", "tabulated", 0.1), ("quasi_static", "tabulated", 0.1),
         ("realistic", "exact", 0.1), ("quasi_static", "exact", 0.1),
         ("quasi_static", "scripted", 0.1), ("quasi_static", "exact", 0.25))
BASELINE = ("quasi_static", "tabulated", 0.1)


def run(plant: str, slip_model: str, dt_s: float) -> tuple[float, float]:
    """(wall, CPU) seconds for SIM_SECONDS of simulated time (tables built beforehand)."""
    (spec,) = expand({"terrain": {"slope_deg": 10.0}, "path": {"length_m": 5.0},
                      "sim": {"plant": plant, "slip_model": slip_model, "dt_s": dt_s}})
    sc = build_scenario(spec.config)
    sim = build_simulator(sc, sc.rngs())
    ctrl = build_controller(sc)
    n = round(SIM_SECONDS / sim.dt_s)
    per = round(0.5 / sim.dt_s)
    cmd, _ = ctrl.step(sim.vehicle_state, sim.slip_state, sc.path, sim.t_s)
    sim.step(cmd)  # builds any force table outside the timing
    w0, c0 = time.perf_counter(), time.process_time()
    for k in range(1, n):
        if k % per == 0:
            cmd, _ = ctrl.step(sim.vehicle_state, sim.slip_state, sc.path, sim.t_s)
        sim.step(cmd)
    scale = n / (n - 1)
    return (time.perf_counter() - w0) * scale, (time.process_time() - c0) * scale


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    _common.pin_to_one_core()
    walls: dict[tuple, list[float]] = {c: [] for c in CASES}
    cpus: dict[tuple, list[float]] = {c: [] for c in CASES}
    for _ in range(args.rounds):
        for case in CASES:
            w, c = run(*case)
            walls[case].append(w)
            cpus[case].append(c)
    print(f"simulator speed, paper's law on a 10° side slope, {SIM_SECONDS:g} s simulated, one "
          f"core, {args.rounds} rounds; × real time = simulated / elapsed")
    print("| plant | forces | step [s] | × real time (median wall) | p99 wall | × real time "
          "(median CPU) | wall ratio to quasi-static tabulated | CPU ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for case in CASES:
        w, c = statistics.median(walls[case]), statistics.median(cpus[case])
        p99 = float(np.percentile(walls[case], 99))
        ratio_w = w / statistics.median(walls[BASELINE])
        ratio_c = c / statistics.median(cpus[BASELINE])
        plant, model, dt = case
        print(f"| {plant} | {model} | {dt:g} | {SIM_SECONDS / w:.0f} | {SIM_SECONDS / p99:.0f} | "
              f"{SIM_SECONDS / c:.0f} | {ratio_w:.2f} | {ratio_c:.2f} |")


if __name__ == "__main__":
    main()
