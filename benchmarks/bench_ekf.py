"""Cost of the slip EKF per filter cycle and per simulator step, against bare filterpy.

A 30 s run of the paper's scenario (10° side slope, the paper's law fed by truth, all sensors
on, imprint camera behind the rear-left wheel) is recorded once: per simulator step the messages
and the command. The EKF (``estimation.ekf.SlipEKF``, default config, the simulator's own model)
is then replayed on that stream and each ``step`` timed:

- per **simulator step** (0.1 s of data: 10 IMU samples, 5 encoder/torque samples, a fifth of
  an inversion, images on the steps that carry one);
- per **filter cycle**: the step time divided by its number of predictions (one per IMU
  sample) — the unit the baseline measures;
- the imprint image pipeline separately (steps with an image, minus the mean without).

Baseline, same run: ``filterpy.kalman.ExtendedKalmanFilter`` with the same state size (the
EKF's, ``estimation.ekf_model.N_STATE``) doing
one predict and one update of a 4-row measurement (gyro z + accelerometer) per cycle with
constant matrices — the cost of the library itself. Figures are mean and 99th percentile.

    python benchmarks/bench_ekf.py [--seconds 30]
"""

from __future__ import annotations

import argparse
import time

import _common  # noqa: I001  (first: one core, import path)
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from estimation.ekf import SlipEKF
from estimation.ekf_model import N_STATE
from experiments.config import expand
from experiments.episode import _initial_estimate, _messages
from experiments.scenario import build_run
from slipctl.messages import ImageFrame


def record(seconds: float) -> tuple[list, list, object, object]:
    """Messages and commands of each simulator step of a truth-fed run (and the run's parts)."""
    (spec,) = expand({"terrain": {"slope_deg": 10.0}, "path": {"length_m": 5.0},
                      "duration_s": seconds, "sensors": {"enabled": True,
                                                         "imprint": {"enabled": True}}})
    parts = build_run(spec.config)
    sim, ctrl, sc = parts.simulator, parts.controller, parts.scenario
    init = _initial_estimate(sim, sc, parts.rngs["estimator"])
    steps, cmds = [_messages(sim)], [None]
    cmd = None
    for k in range(round(seconds / sim.dt_s)):
        if k % 5 == 0:
            cmd, _ = ctrl.step(sim.vehicle_state, sim.slip_state, sc.path, sim.t_s)
        sim.step(cmd)
        steps.append(_messages(sim))
        cmds.append((cmd, sim.t_s))
    return steps, cmds, sc, init


def replay(steps: list, cmds: list, sc: object, init: object) -> tuple[np.ndarray, np.ndarray,
                                                                        np.ndarray]:
    """Per-step wall time [s], number of predictions, and whether the step had an image."""
    ekf = SlipEKF(sc.rover, sc.soil)  # type: ignore[attr-defined]
    ekf.reset(init, 0.0)  # type: ignore[arg-type]
    from slipctl.types import WheelCommand

    ekf.step(steps[0], WheelCommand.stop(), 0.0)
    times, n_pred, images = [], [], []
    for msgs, (cmd, t) in zip(steps[1:], cmds[1:], strict=True):
        n_imu = sum(1 for m in msgs if m.sensor == "gyro")
        t0 = time.perf_counter()
        ekf.step(msgs, cmd, t)
        times.append(time.perf_counter() - t0)
        n_pred.append(max(n_imu, 1))
        images.append(any(isinstance(m, ImageFrame) for m in msgs))
    return np.array(times), np.array(n_pred), np.array(images)


def baseline(cycles: int) -> np.ndarray:
    """filterpy predict + update (the EKF's state size, 4 measurements), per cycle [s]."""
    n = N_STATE
    kf = ExtendedKalmanFilter(dim_x=n, dim_z=4)
    kf.x = np.zeros(n)
    kf.P = np.eye(n) * 1e-3
    kf.F = np.eye(n) + 1e-3
    kf.Q = np.eye(n) * 1e-8
    h = np.zeros((4, n))
    h[0, 5] = h[0, 6] = 1.0
    h[1:, 7:10] = np.eye(3)
    r = np.eye(4) * 1e-3
    z = np.ones(4) * 1e-3
    out = []
    for _ in range(cycles):
        t0 = time.perf_counter()
        kf.predict()
        kf.update(z, lambda _x: h, lambda x: h @ x, R=r)
        out.append(time.perf_counter() - t0)
    return np.array(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=30.0)
    args = p.parse_args()
    _common.pin_to_one_core()
    steps, cmds, sc, init = record(args.seconds)
    t, n, img = replay(steps, cmds, sc, init)
    base = baseline(int(n.sum()))
    plain = t[~img]
    per_cycle = plain / n[~img]

    def ms(x: np.ndarray) -> str:
        return f"{1e3 * np.mean(x):.3f} ms mean, {1e3 * np.percentile(x, 99):.3f} ms p99"

    print(f"slip EKF, {args.seconds:g} s of the paper's scenario replayed, one core")
    print("| what | cost | ratio to baseline (mean) |")
    print("|---|---|---|")
    print(f"| baseline: filterpy predict + update, {N_STATE} states, 4 rows | {ms(base)} | 1.0 |")
    print(f"| EKF per filter cycle (step / IMU samples) | {ms(per_cycle)} | "
          f"{np.mean(per_cycle) / np.mean(base):.1f} |")
    print(f"| EKF per 0.1 s simulator step, no image | {ms(plain)} | "
          f"{np.mean(plain) / np.mean(base):.1f} |")
    if img.any():
        print(f"| imprint image pipeline per image (step with an image minus mean step) | "
              f"{ms(t[img] - np.mean(plain))} | – |")


if __name__ == "__main__":
    main()
