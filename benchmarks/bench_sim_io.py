"""Cost of the simulator's terrain, wheel-load and sensor modules per call.

Run on one core from the repository root, e.g. ``taskset -c 0 python benchmarks/bench_sim_io.py``.
Prints medians over repeats and the ratio to a baseline measured in the same run:

- sensor suite (default config: IMU 100 Hz, three 50 Hz encoders/torque) per 0.1 s simulator
  step, against real time (0.1 s) — the "× real time" the sensors alone allow;
- height-map height + gradient at one point, against the plane terrain;
- static wheel loads, against a generic least-squares solve of the same three equations.
"""

from __future__ import annotations

import _common  # noqa: I001  (first: one core, import path)
import numpy as np

from sim.sensors import SensorSuite, SensorSuiteConfig
from sim.terrain import HeightMapTerrain, PlaneTerrain
from sim.truth import TruthSample
from slipctl.loads import static_wheel_loads_checked
from slipctl.params import RoverParams


def _truth(t: float) -> TruthSample:
    z4 = np.zeros(4)
    return TruthSample(t, 0.0, 0.0, 0.0, 0.0, 0.05, 0.0, 0.045, 0.0, 0.0, 0.0, 0.0,
                       np.array([0.0, -0.49, -9.8]), z4, np.full(4, 0.9), z4, z4, 0.0,
                       np.full(4, 33.0), z4, z4, np.full(4, 0.3), z4)


def main() -> None:
    dt = 0.1
    suite = SensorSuite(SensorSuiteConfig(), np.random.default_rng(0))
    truths = [_truth(k * dt) for k in range(200_000)]
    it = iter(truths)
    t_sens = _common.time_per_call(lambda: suite.sample(next(it)), number=2000)
    print(f"sensor suite, per {dt} s step: {t_sens * 1e6:8.1f} us median "
          f"-> {dt / t_sens:7.0f} x real time")

    hm = HeightMapTerrain.from_plane(0.1, -1.5, (-5.0, 5.0, -5.0, 5.0), 0.1)
    plane = PlaneTerrain(slope_rad=0.1, downhill_rad=-1.5)
    t_hm = _common.time_per_call(lambda: (hm.height(0.31, 0.22), hm.gradient(0.31, 0.22)), number=20000)
    t_pl = _common.time_per_call(lambda: (plane.height(0.31, 0.22), plane.gradient(0.31, 0.22)),
                     number=20000)
    print(f"height map height+gradient:  {t_hm * 1e6:8.2f} us median; plane {t_pl * 1e6:.2f} us"
          f" -> ratio {t_hm / t_pl:.2f}")

    rover = RoverParams.ishigami_testbed()
    g = np.array([0.3, -1.2, -9.7])
    a_mat = np.vstack([np.ones(4), [0.15, 0.15, -0.15, -0.15], [0.22, -0.22, -0.22, 0.22]])
    rhs = np.array([13.5 * 9.7, 0.12 * 13.5 * -1.2, 0.12 * 13.5 * 0.3])
    t_ld = _common.time_per_call(lambda: static_wheel_loads_checked(rover, g), number=20000)
    t_ls = _common.time_per_call(lambda: np.linalg.lstsq(a_mat, rhs, rcond=None), number=20000)
    print(f"static wheel loads:          {t_ld * 1e6:8.2f} us median; lstsq {t_ls * 1e6:.2f} us"
          f" -> ratio {t_ld / t_ls:.2f}")


if __name__ == "__main__":
    main()
