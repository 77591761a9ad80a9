"""Speed of the trace-imprint pipeline, 640×480, one core.

Prints the median time per image of the whole estimator pipeline (view correction, Retinex,
Otsu, opening, small-region elimination, segmentation, Hough, structure tensor, spectrum),
with a nadir and with a tilted (view-corrected) camera, and its ratio to the trace paper's
image-processing rate of 43 Hz [T Sec. VI-B] and to the 150 Hz target (docs/design.md §13). For
reference it also times the same pipeline when it returns every stage image, and the
renderer (the simulator's sensor, needed at ≈ 2 Hz).

    python benchmarks/bench_imprint.py
"""

from __future__ import annotations

import math
import os
import statistics
import time

import cv2
import numpy as np

from estimation.trace_imprint import ImprintEstimator
from sim.imprint import render_imprint
from slipctl.params import WheelParams

PAPER_HZ = 43.0
TARGET_HZ = 150.0


def _median_s(fn, items, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        for it in items:
            t0 = time.perf_counter()
            fn(it)
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    wheel = WheelParams.ding_wh2()
    cases = [(s, b) for s in (0.0, 0.2, 0.4, 0.6) for b in (0.0, 10.0, 30.0)]
    print("trace-imprint pipeline, 640x480, one core (cv2.setNumThreads(1))")
    for tilt in (0.0, 10.0):
        shots = [render_imprint(s, math.radians(b), wheel, camera_tilt_rad=math.radians(tilt),
                                rng=np.random.default_rng(i)) for i, (s, b) in enumerate(cases)]
        est = ImprintEstimator(wheel, shots[0].camera)
        images = [sh.image for sh in shots]
        for im in images:  # warm-up
            est.estimate(im)
        med = _median_s(est.estimate, images, repeats=20)
        hz = 1.0 / med
        print(f"  tilt {tilt:4.1f} deg: median {med * 1e3:6.2f} ms/image = {hz:6.1f} Hz  "
              f"(x{hz / PAPER_HZ:.1f} the paper's {PAPER_HZ:g} Hz, "
              f"x{hz / TARGET_HZ:.2f} the {TARGET_HZ:g} Hz target)")
        med_st = _median_s(est.estimate_with_stages, images, repeats=3)
        print(f"             with stage images: median {med_st * 1e3:6.2f} ms/image "
              f"({1.0 / med_st:.1f} Hz)")
    for tilt in (0.0, 10.0):
        med_r = _median_s(lambda c, t=tilt: render_imprint(
            c[0], math.radians(c[1]), wheel, camera_tilt_rad=math.radians(t),
            rng=np.random.default_rng(0)), cases, repeats=2)
        print(f"  renderer, tilt {tilt:4.1f} deg: median {med_r * 1e3:6.2f} ms/image "
              f"({1.0 / med_r:.1f} Hz; a simulated camera needs 2 Hz)")


if __name__ == "__main__":
    main()
