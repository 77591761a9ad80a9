"""Faults against the slip EKF: a recorded run replayed with one sensor broken at a time.

One run of the paper's scenario (10° side slope, the plant of the default configuration, the
paper's law fed by truth, 3 s standing still first, all sensors and the imprint camera on) is
recorded step by step — messages, command, truth. The EKF (default configuration, its own
model perturbed as in the experiments) is then replayed on it, once as recorded and once per
fault:

- dropout of one sensor for 4 s (every message of it removed from 10 s to 14 s of the run),
  for each of the gyro, the accelerometer, the wheel encoders, the steering encoders and the
  motor torques;
- a gyro bias step of +0.3 °/s (six times the turn-on bias) from 10 s, for 4 s and for good;
- the imprint camera returning no estimate for 10 s (from 10 s to 20 s).

Each replay is scored by its errors against the truth, as 2 s moving RMS values: the worst
wheel's slip-ratio and slip-angle errors and the heading error. As in the run metrics
(``experiments.metrics``), a wheel that does not turn has no slip ratio and one that does not
travel over the ground (a wheel dug in, slip near 1) no slip angle: they are not scored, and
slip-angle errors are taken modulo 180° (the angle of [I eq 4] is that of a line). The bound
at each time is the unfaulted replay's moving RMS at that time plus a margin (0.02, 1°, 0.5°):
a fault recovers at the first time after it ends from which every error stays within its bound — the fault's
effect has gone. The heading has no absolute reference: what it lost while the gyro was
missing is allowed on top of its bound (the heading error at the end of the fault), and under a
gyro bias step, which the wheels alone cannot tell from a slow turn, the heading drifts on — it
is left out of that fault's recovery and its drift reported instead.

    python -m experiments.ekf_faults [--seed 1] [--seconds 28] [--fault-start 10]

prints, per fault: finite throughout, covariance positive definite throughout, and the
recovery time, and for the bias steps how much of the step the filter's bias estimate has
taken up by the end. ``tests/test_ekf_faults.py`` asserts these for every fault.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from estimation.ekf import SlipEKF
from estimation.ekf_model import IBG
from experiments.metrics import (
    MIN_SLIP_WHEEL_RATE_RADPS,
    MIN_WHEEL_GROUND_SPEED_MPS,
    MIN_WHEEL_RATE_RADPS,
    slip_angle_error,
)
from slipctl.kinematics import rover_wheel_offsets, wheel_velocities, wrap_angle
from slipctl.messages import GYRO, IMPRINT, Measurement, Message
from slipctl.types import WheelCommand

FAULT_START_S = 10.0
DROPOUT_S = 4.0
BLIND_S = 10.0
GYRO_BIAS_STEP_RADPS = math.radians(0.3)
#: Floors of the bounds: slip ratio, slip angle [rad], heading [rad].
FLOORS = (0.02, math.radians(1.0), math.radians(0.5))
#: Seconds after the traverse starts before errors count toward the bounds.
WARMUP_S = 5.0
STANDSTILL_S = 3.0


@dataclasses.dataclass
class Recording:
    """Per simulator step: time, messages, command and the truth (slips, heading)."""

    t_s: np.ndarray
    messages: list[list[Message]]
    commands: list[WheelCommand]
    slip: np.ndarray        # (n, 4)
    slip_angle: np.ndarray  # (n, 4)
    omega: np.ndarray       # (n, 4)
    wheel_speed: np.ndarray  # (n, 4) ground speed of each wheel centre [m/s]
    yaw: np.ndarray         # (n,)
    scenario: Any
    initial: Any
    start_s: float


def record(seed: int = 1, seconds: float = 28.0) -> Recording:
    """Run the scenario with the paper's law on truth and keep what the sensors delivered."""
    from experiments.config import expand
    from experiments.episode import _initial_estimate, _messages
    from experiments.scenario import build_run

    (spec,) = expand({"terrain": {"slope_deg": 10.0}, "seed": seed, "duration_s": seconds,
                      "sensors": {"enabled": True, "imprint": {"enabled": True}}})
    parts = build_run(spec.config)
    sim, ctrl, sc = parts.simulator, parts.controller, parts.scenario
    init = _initial_estimate(sim, sc, parts.rngs["estimator"])
    ts, msgs, cmds, slips, betas, omegas, yaws, speeds = [], [], [], [], [], [], [], []
    offsets = rover_wheel_offsets(sim.rover)

    def keep(cmd: WheelCommand) -> None:
        t = sim.truth
        ts.append(t.t_s)
        msgs.append(_messages(sim))
        cmds.append(cmd)
        slips.append(t.slip_ratio)
        betas.append(t.slip_angle_rad)
        omegas.append(t.omega_radps)
        yaws.append(t.yaw_rad)
        bx, by = wheel_velocities(t.vx_mps, t.vy_mps, t.yaw_rate_radps, offsets)
        speeds.append(np.hypot(bx, by))

    stop = WheelCommand.stop()
    keep(stop)
    cmd = stop
    n_still = round(STANDSTILL_S / sim.dt_s)
    for k in range(round((seconds + STANDSTILL_S) / sim.dt_s)):
        if k >= n_still and (k - n_still) % 5 == 0:
            cmd, _ = ctrl.step(sim.vehicle_state, sim.slip_state, sc.path, sim.t_s)
        sim.step(cmd)
        keep(cmd)
    return Recording(np.array(ts), msgs, cmds, np.array(slips), np.array(betas),
                     np.array(omegas), np.array(speeds), np.array(yaws), sc, init, STANDSTILL_S)


class _CachedImprint:
    """The imprint pipeline with its readings kept per image (replays share the images)."""

    def __init__(self, wheel: Any, camera: Any, cache: dict[int, Any]) -> None:
        from estimation.trace_imprint import ImprintEstimator

        self._est = ImprintEstimator(wheel, camera)
        self._cache = cache

    def estimate(self, image: np.ndarray) -> Any:
        key = id(image)
        if key not in self._cache:
            self._cache[key] = self._est.estimate(image)
        return self._cache[key]


@dataclasses.dataclass
class Replay:
    """Errors of one replay per step, and its health."""

    t_s: np.ndarray
    slip_err: np.ndarray    # worst wheel, per step
    angle_err: np.ndarray   # worst wheel [rad]
    heading_err: np.ndarray  # [rad]
    finite: bool
    spd: bool
    gyro_bias_radps: float = math.nan  # the filter's gyro z bias at the end


def replay(rec: Recording, fault: Callable[[Message], Message | None] | None = None,
           cache: dict[int, Any] | None = None, seed: int = 1) -> Replay:
    """The EKF on the recording, with ``fault`` applied to every message (None: dropped)."""
    from estimation.ekf import EkfConfig

    sc = rec.scenario
    conf = EkfConfig()
    rover, soil = conf.perturbation.apply(sc.rover, sc.soil, np.random.default_rng(seed))
    cache = {} if cache is None else cache
    ekf = SlipEKF(rover, soil, conf,
                  imprint_estimator=lambda w, c: _CachedImprint(w, c, cache))
    ekf.reset(rec.initial, float(rec.t_s[0]))
    n = len(rec.t_s)
    se, ae, he = np.zeros(n), np.zeros(n), np.zeros(n)
    finite = spd = True
    for k in range(n):
        msgs = rec.messages[k]
        if fault is not None:
            msgs = [m2 for m2 in (fault(m) for m in msgs) if m2 is not None]
        state, slip = ekf.step(msgs, rec.commands[k], float(rec.t_s[k]))
        # As the run metrics score them (experiments/metrics.py): a wheel that barely turns
        # has no slip ratio, a wheel that does not travel over the ground no slip angle.
        turning = np.abs(rec.omega[k]) >= MIN_WHEEL_RATE_RADPS
        slipping = np.abs(rec.omega[k]) >= MIN_SLIP_WHEEL_RATE_RADPS
        travelling = turning & (rec.wheel_speed[k] >= MIN_WHEEL_GROUND_SPEED_MPS)
        se[k] = np.max(np.abs(slip.slip_ratio - rec.slip[k]) * slipping)
        ae[k] = np.max(np.abs(slip_angle_error(slip.slip_angle_rad, rec.slip_angle[k])) * travelling)
        he[k] = abs(float(wrap_angle(state.yaw_rad - rec.yaw[k])))
        finite &= state.is_finite() and slip.is_finite() and bool(np.isfinite(ekf.kf.P).all())
        if finite:
            try:
                np.linalg.cholesky(ekf.kf.P)
            except np.linalg.LinAlgError:
                spd = False
    return Replay(rec.t_s, se, ae, he, finite, spd, float(ekf.kf.x[IBG]))


WINDOW_STEPS = 20  # 2 s of 0.1 s steps


def moving_rms(e: np.ndarray, n: int = WINDOW_STEPS) -> np.ndarray:
    """RMS over the last ``n`` values (fewer at the start)."""
    c = np.concatenate([[0.0], np.cumsum(e * e)])
    k = np.arange(1, e.size + 1)
    lo = np.maximum(k - n, 0)
    return np.sqrt((c[k] - c[lo]) / (k - lo))


def bounds(nominal: Replay) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unfaulted replay's moving RMS errors plus the margins, per step."""
    return tuple(moving_rms(e) + f for e, f in
                 zip((nominal.slip_err, nominal.angle_err, nominal.heading_err), FLOORS,
                     strict=True))  # type: ignore[return-value]


def recovery_time(r: Replay, fault_end_s: float, b: tuple[np.ndarray, np.ndarray, np.ndarray],
                  heading_slack: float | None = 0.0) -> float:
    """Seconds after ``fault_end_s`` from which every moving RMS error stays within its bound
    (inf if never). ``heading_slack`` is added to the heading bound; ``None`` leaves the
    heading out."""
    ok = (moving_rms(r.slip_err) <= b[0]) & (moving_rms(r.angle_err) <= b[1])
    if heading_slack is not None:
        ok &= moving_rms(r.heading_err) <= b[2] + heading_slack
    after = r.t_s >= fault_end_s
    idx = np.flatnonzero(after)
    if idx.size == 0:
        return math.inf
    bad = idx[~ok[idx]]
    if bad.size == 0:
        return 0.0
    last = bad[-1]
    if last == len(r.t_s) - 1:
        return math.inf
    return float(r.t_s[last + 1] - fault_end_s)


def dropout(sensor: str, t0: float, t1: float) -> Callable[[Message], Message | None]:
    def f(m: Message) -> Message | None:
        return None if m.sensor == sensor and t0 <= m.t_s < t1 else m
    return f


def gyro_bias_step(t0: float, bias_radps: float,
                   t1: float = math.inf) -> Callable[[Message], Message | None]:
    def f(m: Message) -> Message | None:
        if isinstance(m, Measurement) and m.sensor == GYRO and t0 <= m.t_s < t1:
            return dataclasses.replace(m, value=m.value + np.array([0.0, 0.0, bias_radps]))
        return m
    return f


def faults(start_s: float, fault_start_s: float = FAULT_START_S
           ) -> dict[str, tuple[Callable[[Message], Message | None], float]]:
    """Name → (fault, time it ends) with the times of the module docstring."""
    t0 = start_s + fault_start_s
    out: dict[str, tuple[Callable[[Message], Message | None], float]] = {}
    for s in ("gyro", "accel", "wheel_encoders", "steering_encoders", "motor_torque"):
        out[f"{s} dropout {DROPOUT_S:g} s"] = (dropout(s, t0, t0 + DROPOUT_S), t0 + DROPOUT_S)
    out[f"imprint blind {BLIND_S:g} s"] = (dropout(IMPRINT, t0, t0 + BLIND_S), t0 + BLIND_S)
    out[f"gyro bias step +0.3 °/s for {DROPOUT_S:g} s"] = (
        gyro_bias_step(t0, GYRO_BIAS_STEP_RADPS, t0 + DROPOUT_S), t0 + DROPOUT_S)
    out["gyro bias step +0.3 °/s for good"] = (gyro_bias_step(t0, GYRO_BIAS_STEP_RADPS), t0)
    return out


def evaluate(seed: int = 1, seconds: float = 28.0,
             fault_start_s: float = FAULT_START_S) -> list[dict[str, Any]]:
    """Every fault replayed: health, recovery time, heading drift (module docstring).

    ``seconds`` is the traverse's length and ``fault_start_s`` when the faults begin in it.
    """
    rec = record(seed, seconds)
    cache: dict[int, Any] = {}
    nominal = replay(rec, None, cache, seed)
    b = bounds(nominal)
    rows = [{"fault": "none", "finite": nominal.finite, "spd": nominal.spd, "recovery_s": 0.0}]
    for name, (f, t_end) in faults(rec.start_s, fault_start_s).items():
        r = replay(rec, f, cache, seed)
        k_end = int(np.searchsorted(r.t_s, t_end))
        k_end = min(k_end, len(r.t_s) - 1)
        slack: float | None = max(float(r.heading_err[k_end] - nominal.heading_err[k_end]), 0.0)
        if name.endswith("for good"):
            slack = None
        rows.append({"fault": name, "finite": r.finite, "spd": r.spd,
                     "recovery_s": recovery_time(r, t_end, b, slack),
                     "slip_recovery_s": recovery_time(
                         r, t_end, (b[0], np.full_like(b[1], np.inf), b[2]), None),
                     # How much of a bias step the filter has taken up by the end.
                     "gyro_bias_learned": (r.gyro_bias_radps - nominal.gyro_bias_radps)
                     / GYRO_BIAS_STEP_RADPS if "bias step" in name else math.nan,
                     "heading_drift_degps": math.degrees(
                         float(r.heading_err[-1] - r.heading_err[k_end])
                         / max(float(r.t_s[-1]) - t_end, 1e-9)),
                     "worst_slip_err": float(r.slip_err[r.t_s >= rec.start_s + WARMUP_S].max()),
                     "worst_angle_err_deg": math.degrees(
                         float(r.angle_err[r.t_s >= rec.start_s + WARMUP_S].max()))})
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.ekf_faults",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--seconds", type=float, default=28.0, help="length of the traverse [s]")
    p.add_argument("--fault-start", type=float, default=FAULT_START_S,
                   help="when the faults begin, after the traverse starts [s]")
    args = p.parse_args(argv)
    rows = evaluate(args.seed, args.seconds, args.fault_start)
    print(f"Recorded: the paper's law fed by truth, realistic plant, 10° side slope, seed "
          f"{args.seed}, {args.seconds:g} s, faults from {args.fault_start:g} s; replayed: the "
          f"slip EKF (its own model perturbed), pose fix off. Bound: "
          f"the unfaulted replay's 2 s moving RMS error + {FLOORS[0]:g} (slip), "
          f"{math.degrees(FLOORS[1]):g}° (slip angle), {math.degrees(FLOORS[2]):g}° (heading)")
    print("| fault | finite | P positive definite | all errors back within bounds after | slip "
          "ratio back after | heading drift after the fault | bias step taken up |")
    print("|---|---|---|---|---|---|---|")
    def after(seconds: float) -> str:
        return f"{seconds:.1f} s" if math.isfinite(seconds) else "never"

    for r in rows:
        drift = r.get("heading_drift_degps")
        learned = r.get("gyro_bias_learned", math.nan)
        print(f"| {r['fault']} | {'yes' if r['finite'] else 'NO'} | "
              f"{'yes' if r['spd'] else 'NO'} | {after(r['recovery_s'])} | "
              f"{after(r.get('slip_recovery_s', 0.0))} | "
              f"{'–' if drift is None else f'{drift:+.3f} °/s'} | "
              f"{'–' if not math.isfinite(learned) else f'{100 * learned:.0f} %'} |")
    return 0 if all(r["finite"] and r["spd"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
