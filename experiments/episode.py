"""One closed-loop episode: simulator, estimator and controller on a reference path."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from experiments.config import EPISODE, build_params
from experiments.episode_end import EpisodeEnd, terrain_extent
from experiments.metrics import (
    delayed_truth_metrics,
    estimate_metrics,
    max_commanded_toe_deg,
    measured_path_metrics,
    path_metrics,
    reacquisition_metrics,
    rejection_metrics,
)
from experiments.scenario import build_run, calibration_steps, control_steps
from slipctl.kinematics import rover_wheel_offsets, wheel_velocities, wrap_angle
from slipctl.messages import ImageFrame, Message
from slipctl.types import SlipState, VehicleState, WheelCommand

WHEELS = (1, 2, 3, 4)


@dataclass
class EpisodeResult:
    """Time series (one row per simulator step, plus the start) and metrics of a run.

    ``tables`` holds further tables of the run by name: ``"measurements"`` (one row per sensor
    sample, when sensors are on) and ``"imprint"`` (truth and estimate per imprint image).
    """

    timeseries: dict[str, np.ndarray]
    metrics: dict[str, Any]
    config: dict[str, Any]
    tables: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)


def vehicle_nees(state: VehicleState, truth: Any) -> float:
    """NEES of a state estimate: eᵀ P⁻¹ e over (x, y, yaw, v_x, v_y, yaw rate).

    e is estimate minus truth (yaw wrapped). NaN when the estimate has no covariance or one that
    is not positive definite.
    """
    if state.cov is None:
        return math.nan
    e = np.array([state.x_m - truth.x_m, state.y_m - truth.y_m,
                  float(wrap_angle(state.yaw_rad - truth.yaw_rad)), state.vx_mps - truth.vx_mps,
                  state.vy_mps - truth.vy_mps, state.yaw_rate_radps - truth.yaw_rate_radps])
    try:
        c = np.linalg.cholesky(state.cov)
    except np.linalg.LinAlgError:
        return math.nan
    z = np.linalg.solve(c, e)
    return float(z @ z)


def _initial_estimate(sim: Any, sc: Any, rng: np.random.Generator) -> VehicleState:
    """The start pose as surveyed: the true pose plus the survey error, with its covariance."""
    e = sc.config["estimator"]
    sp, sy = e["start_position_std_m"], math.radians(e["start_yaw_std_deg"])
    t = sim.truth
    dx, dy, dyaw = rng.standard_normal(3) * np.array([sp, sp, sy])
    # The rover starts at rest: its twist is known exactly (up to a tiny prior variance).
    cov = np.diag([sp**2, sp**2, sy**2, 1e-8, 1e-8, 1e-8])
    return VehicleState(t.x_m + dx, t.y_m + dy, float(wrap_angle(t.yaw_rad + dyaw)),
                        steer_rad=t.steer_rad, cov=cov)


def _messages(sim: Any) -> list[Message]:
    """What the rover's sensors delivered in the last step: measurements and imprint images."""
    out: list[Message] = list(sim.measurements)
    out.extend(ImageFrame(shot.t_s, shot.wheel_index, shot.image, shot.camera)
               for shot in sim.images)
    return out


def estimate_path_errors(path: Any, x_m: float, y_m: float) -> tuple[float, float]:
    """(l_e [m], θ_d [rad]) of an estimated position on the path: the path errors that the
    controller fed the estimate sees, which :func:`experiments.metrics.measured_path_metrics`
    scores; NaN for a position that is not finite."""
    if not (math.isfinite(x_m) and math.isfinite(y_m)):
        return math.nan, math.nan
    pe = path.project(x_m, y_m)
    return pe.l_e_m, pe.theta_d_rad


def _row(sim: Any, path: Any, cmd_steer: np.ndarray, cmd_omega: np.ndarray,
         est: VehicleState, est_slip: SlipState) -> dict[str, float]:
    t = sim.truth
    pp = path.project(t.x_m, t.y_m)
    row = {
        "t_s": t.t_s, "x_m": t.x_m, "y_m": t.y_m, "yaw_rad": t.yaw_rad,
        "vx_mps": t.vx_mps, "vy_mps": t.vy_mps, "yaw_rate_radps": t.yaw_rate_radps,
        "beta0_rad": t.vehicle_slip_angle_rad, "l_e_m": pp.l_e_m, "theta_d_rad": pp.theta_d_rad,
        "theta_e_rad": float(wrap_angle(t.yaw_rad - pp.theta_d_rad)), "progress_m": pp.progress_m,
        "traction_lost": float(t.traction_lost),
        "est_x_m": est.x_m, "est_y_m": est.y_m, "est_yaw_rad": est.yaw_rad,
        "est_vx_mps": est.vx_mps, "est_vy_mps": est.vy_mps,
        "est_yaw_rate_radps": est.yaw_rate_radps,
        "est_beta0_rad": est_slip.vehicle_slip_angle_rad, "est_valid": float(est_slip.valid),
        "nees": vehicle_nees(est, t),
    }
    row["est_l_e_m"], row["est_theta_d_rad"] = estimate_path_errors(path, est.x_m, est.y_m)
    # Ground speed of each wheel centre (where its slip angle is defined).
    bx, by = wheel_velocities(t.vx_mps, t.vy_mps, t.yaw_rate_radps, rover_wheel_offsets(sim.rover))
    speed = np.hypot(bx, by)
    zero = sim.steer_zero_rad
    est_zero = (np.full(4, np.nan) if est.steer_zero_rad is None
                else np.asarray(est.steer_zero_rad, dtype=float))
    for i, w in enumerate(WHEELS):
        row[f"wheel_speed{w}_mps"] = float(speed[i])
        row[f"steer{w}_rad"] = t.steer_rad[i]
        row[f"omega{w}_radps"] = t.omega_radps[i]
        row[f"cmd_steer{w}_rad"] = cmd_steer[i]
        row[f"cmd_omega{w}_radps"] = cmd_omega[i]
        row[f"slip{w}"] = t.slip_ratio[i]
        row[f"beta{w}_rad"] = t.slip_angle_rad[i]
        row[f"load{w}_N"] = t.load_N[i]
        row[f"torque{w}_Nm"] = t.torque_Nm[i]
        row[f"sinkage{w}_m"] = t.sinkage_m[i]
        row[f"est_slip{w}"] = est_slip.slip_ratio[i]
        row[f"est_beta{w}_rad"] = est_slip.slip_angle_rad[i]
        row[f"steer_zero{w}_rad"] = zero[i]
        row[f"est_steer_zero{w}_rad"] = est_zero[i]
    return row


def run_episode(config: dict[str, Any]) -> EpisodeResult:
    """Run one episode of a resolved configuration (see :func:`experiments.config.expand`).

    The estimator (``estimator.kind``) is started from the surveyed start pose and then called
    after every simulator step with the messages of that step and the command being applied;
    the controller runs every ``control_period_s`` on the latest estimate and its command is
    held in between; the simulator steps at ``sim.dt_s``. The run ends when the rover's progress
    reaches the path's length, at ``duration_s``, or early when the rover tips, loses traction,
    leaves the terrain, gets stuck or is stopped for good (:mod:`experiments.episode_end`); the
    metrics say why (``end_reason``) and count the controller's statuses. The time series holds
    the truth and, beside it, the estimate (``est_*``) and its NEES.
    """
    parts = build_run(config)
    sc, rngs, sim = parts.scenario, parts.rngs, parts.simulator
    controller, estimator = parts.controller, parts.estimator
    dt = sim.dt_s
    steps_per_control = control_steps(config)  # checked by build_run: a whole number >= 1
    n_steps = math.ceil(config["duration_s"] / dt - 1e-9)
    store_measurements = bool(config["sensors"]["enabled"])
    command = WheelCommand.stop()
    estimator.reset(_initial_estimate(sim, sc, rngs["estimator"]), sim.t_s)
    state, slip = estimator.step(_messages(sim), command, sim.t_s)
    # Standing still before the traverse (estimator.calibration_s), sensors running: the
    # estimator may calibrate (the EKF's gyro bias). The time series starts after it.
    for _ in range(calibration_steps(config)):
        sim.step(command)
        state, slip = estimator.step(_messages(sim), command, sim.t_s)
    rows = [_row(sim, sc.path, np.zeros(4), np.zeros(4), state, slip)]
    meas_rows: list[dict[str, Any]] = []

    def store(measurements: list[Any]) -> None:
        if store_measurements:
            meas_rows.extend({"t_s": m.t_s, "sensor": m.sensor,
                              **{f"v{j}": float(v) for j, v in enumerate(m.value)}}
                             for m in measurements)

    store(sim.measurements)  # the samples at t = 0
    imprint = _ImprintLog(sc) if sim.imprint_camera is not None else None
    fallbacks = 0
    solve_times = []
    est_times = []
    end = EpisodeEnd(build_params(EPISODE, config.get("episode", {}), "episode"),
                     sc.path.length_m,
                     terrain_extent(sc.terrain, config["terrain"].get("extent_m")))
    end.start(sim.truth)
    wall0 = time.perf_counter()
    for k in range(n_steps):
        if k % steps_per_control == 0:
            command, info = controller.step(state, slip, sc.path, sim.t_s)
            end.control(info, sim.t_s)
            fallbacks += int(info.fallback)
            solve_times.append(info.solve_time_s)
        sim.step(command)
        t_est = time.perf_counter()
        state, slip = estimator.step(_messages(sim), command, sim.t_s)
        est_times.append(time.perf_counter() - t_est)
        rows.append(_row(sim, sc.path, command.steer_rad, command.omega_radps, state, slip))
        store(sim.measurements)
        if imprint is not None:
            # An estimator that read the images itself (the EKF) logs its readings: reuse them.
            log = getattr(estimator, "imprint_log", None)
            read = {t: e for t, _, e in log[-len(sim.images):]} if log and sim.images else {}
            for shot in sim.images:
                imprint.add(shot, read.get(shot.t_s))
        if end.step(sim.truth, rows[-1]["progress_m"], command):
            break
    end.timeout()
    wall = time.perf_counter() - wall0
    ts = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    estimated = config["estimator"]["kind"] != "truth"
    offset = (sim.imprint_camera.track_offset_m
              if estimated and sim.imprint_camera is not None else None)
    metrics = trajectory_metrics(ts, sc.path.length_m, dt, estimated=estimated,
                                 track_offset_m=offset)
    if estimated:
        metrics.update(rejection_metrics(getattr(estimator, "rejections", None)))
        metrics.update(reacquisition_metrics(getattr(estimator, "reacquired", None)))
        restores = getattr(estimator, "restores", None)
        if restores is not None:
            metrics["estimator_restores"] = float(sum(restores.values()))
    metrics.update({
        "fallback_steps": float(fallbacks),
        "median_step_time_ms": 1e3 * float(np.median(solve_times)) if solve_times else math.nan,
        "solve_time_median_ms": _ms(solve_times, 50.0),
        "solve_time_p99_ms": _ms(solve_times, 99.0),
        "fallback_frac": fallbacks / len(solve_times) if solve_times else math.nan,
        "mean_estimator_step_ms": 1e3 * float(np.mean(est_times)) if est_times else math.nan,
        # The timed span: the wall clock starts after the untimed standstill calibration.
        "realtime_factor": float((ts["t_s"][-1] - ts["t_s"][0]) / wall) if wall > 0 else math.nan,
        **end.metrics(),
    })
    tables: dict[str, dict[str, np.ndarray]] = {}
    if meas_rows:
        cols = sorted({k for r in meas_rows for k in r}, key=lambda k: (k != "t_s", k != "sensor", k))
        tables["measurements"] = {c: np.array([r.get(c, np.nan) for r in meas_rows]) for c in cols}
    if imprint is not None:
        tables["imprint"] = imprint.table()
        metrics.update(imprint.metrics())
    return EpisodeResult(ts, metrics, config, tables)


def trajectory_metrics(ts: dict[str, np.ndarray], path_length_m: float, dt_s: float, *,
                       estimated: bool, track_offset_m: float | None = None
                       ) -> dict[str, float]:
    """The metrics of a run that its time series alone determines (docs/design.md §11.3).

    The episode computes them when a run ends, and ``slipctl rescore`` again from a stored
    time series, so a changed metric can be applied to stored runs without running them.

    Parameters
    ----------
    ts
        The episode's time series.
    path_length_m
        Length of the reference path [m].
    dt_s
        Simulator step [s] (for the energy proxy).
    estimated
        Whether an estimator other than ``truth`` fed the controller: its estimate is scored.
    track_offset_m
        Distance behind the wheel at which the imprint camera looks [m], when there is one:
        the estimate is then also scored against the delayed truth.
    """
    metrics = path_metrics(ts, path_length_m)
    if estimated:
        metrics.update(estimate_metrics(ts))
        metrics.update(measured_path_metrics(ts, path_length_m))
        if track_offset_m is not None:
            metrics["imprint_track_offset_m"] = track_offset_m
            metrics.update(delayed_truth_metrics(ts, track_offset_m))
    slips = np.stack([ts[f"slip{w}"] for w in WHEELS], axis=-1)
    betas = np.degrees(np.stack([ts[f"beta{w}_rad"] for w in WHEELS], axis=-1))
    n = len(ts["t_s"])
    metrics.update({
        "duration_s": float(ts["t_s"][-1] - ts["t_s"][0]),
        "mean_slip": float(np.mean(slips[1:])) if n > 1 else math.nan,
        "max_abs_slip_angle_deg": float(np.max(np.abs(betas))),
        "max_commanded_toe_deg": max_commanded_toe_deg(ts),
        "max_abs_vehicle_slip_deg": float(np.max(np.abs(np.degrees(ts["beta0_rad"])))),
        "traction_lost_fraction": float(np.mean(ts["traction_lost"][1:])) if n > 1 else 0.0,
        "energy_J": _energy(ts, dt_s),
    })
    return metrics


def _ms(times_s: list[float], q: float) -> float:
    """The q-th percentile of controller step times, in ms (NaN without steps)."""
    return 1e3 * float(np.percentile(times_s, q)) if times_s else math.nan


def _energy(ts: dict[str, np.ndarray], dt_s: float) -> float:
    """Energy proxy Σ_i Σ_k |T_i ω_i| dt [J] (docs/design.md §11); NaN if torques are not modelled."""
    power = sum(np.abs(ts[f"torque{w}_Nm"][1:] * ts[f"omega{w}_radps"][1:]) for w in WHEELS)
    return float(np.sum(power) * dt_s)


class _ImprintLog:
    """Runs the trace-imprint estimator on each image and keeps truth beside the estimate."""

    def __init__(self, sc: Any) -> None:
        from estimation.trace_imprint import ImprintEstimator

        self._make = lambda camera: ImprintEstimator(sc.rover.wheel, camera)
        self._estimator: Any = None
        self.rows: list[dict[str, Any]] = []

    def add(self, shot: Any, est: Any = None) -> None:
        """Log ``shot``; ``est`` is the estimator's reading of it when it made one already."""
        if est is None:
            if self._estimator is None:
                self._estimator = self._make(shot.camera)
            est = self._estimator.estimate(shot.image)
        self.rows.append({"t_s": shot.t_s, "wheel": shot.wheel_index + 1,
                          "slip_true": shot.truth.slip, "side_slip_true_rad": shot.truth.side_slip_rad,
                          "slip_est": est.slip, "side_slip_est_rad": est.side_slip_rad,
                          "ok": float(est.ok), "reason": est.reason})

    def table(self) -> dict[str, np.ndarray]:
        keys = ("t_s", "wheel", "slip_true", "side_slip_true_rad", "slip_est", "side_slip_est_rad",
                "ok", "reason")
        return {k: np.array([r[k] for r in self.rows]) for k in keys}

    def metrics(self) -> dict[str, float]:
        ok = [r for r in self.rows if r["ok"]]
        out = {"imprint_images": float(len(self.rows)),
               "imprint_ok_fraction": len(ok) / len(self.rows) if self.rows else math.nan}
        if ok:
            ds = np.array([r["slip_est"] - r["slip_true"] for r in ok])
            db = np.degrees([r["side_slip_est_rad"] - r["side_slip_true_rad"] for r in ok])
            out["imprint_slip_rmse"] = float(np.sqrt(np.mean(ds ** 2)))
            out["imprint_side_slip_rmse_deg"] = float(np.sqrt(np.mean(db ** 2)))
        return out
