"""Path-following metrics of an episode, as reported in [I Table II]."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from slipctl.kinematics import wrap_angle


def slip_angle_error(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Estimate − truth of slip angles, in [−π/2, π/2] [rad].

    The slip angle of [I eqs 1, 4] is atan(v_lat / v_long): the angle between the wheel's (or
    body's) axis and the line it travels along, defined modulo π — a wheel sliding almost
    sideways reads ±90° either way, and −89° and +89° are 2° apart. Differences are therefore
    wrapped modulo π, not 2π.
    """
    d = np.asarray(estimate, float) - np.asarray(truth, float)
    return np.remainder(d + 0.5 * math.pi, math.pi) - 0.5 * math.pi


def body_moving(ts: Mapping[str, np.ndarray]) -> np.ndarray:
    """Rows where the CG travels over the ground: true speed ≥ ``MIN_WHEEL_GROUND_SPEED_MPS``
    (the rule under which β0 is scored and a run's start is found)."""
    return (np.hypot(np.asarray(ts["vx_mps"], float), np.asarray(ts["vy_mps"], float))
            >= MIN_WHEEL_GROUND_SPEED_MPS)


def slip_ratio_scored(ts: Mapping[str, np.ndarray], wheel: int) -> np.ndarray:
    """Rows where wheel ``wheel``'s slip ratio is defined and scored: it turns at
    |ω| ≥ ``MIN_SLIP_WHEEL_RATE_RADPS`` (:func:`estimate_metrics`)."""
    rate = np.abs(np.asarray(ts[f"omega{wheel}_radps"], float))
    return (rate >= MIN_WHEEL_RATE_RADPS) & (rate >= MIN_SLIP_WHEEL_RATE_RADPS)


def slip_angle_scored(ts: Mapping[str, np.ndarray], wheel: int) -> np.ndarray:
    """Rows where wheel ``wheel``'s slip angle is defined and scored: it turns and its centre
    travels over the ground at ≥ ``MIN_WHEEL_GROUND_SPEED_MPS`` (:func:`estimate_metrics`)."""
    rate = np.abs(np.asarray(ts[f"omega{wheel}_radps"], float))
    return ((rate >= MIN_WHEEL_RATE_RADPS)
            & (np.asarray(ts[f"wheel_speed{wheel}_mps"], float) >= MIN_WHEEL_GROUND_SPEED_MPS))


def rms(x: np.ndarray) -> float:
    """Root mean square (NaN for an empty array)."""
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def max_commanded_toe_deg(ts: Mapping[str, np.ndarray]) -> float:
    """Largest left–right difference of an axle's commanded steering over a run [deg].

    max over the samples of |δ1 − δ4| (front) and |δ2 − δ3| (rear), from ``cmd_steer*_rad``. On
    a straight path the paper's law wants none; on an arc of radius R the wheels' geometry wants
    about 2 l d / R² rad (1.7° for the test bed at R = 1.5 m). A larger figure is the toe the
    per-wheel law builds up (docs/design.md §8.13). NaN without samples.
    """
    front = np.abs(ts["cmd_steer1_rad"] - ts["cmd_steer4_rad"])
    rear = np.abs(ts["cmd_steer2_rad"] - ts["cmd_steer3_rad"])
    if front.size == 0:
        return math.nan
    return float(np.degrees(max(np.max(front), np.max(rear))))


def path_metrics(ts: Mapping[str, np.ndarray], path_length_m: float) -> dict[str, float]:
    """Distance and orientation errors of a time series, in the units of [I Table II].

    - distance error: |l_e|, RMS over the samples and the final value, in m and in % of the
      path length;
    - orientation error: θ0 + β0 − θ_d (the direction of travel against the path), RMS and
      final, in degrees. When the series has ``vx_mps`` and ``vy_mps``, both are taken over the
      rows in which the body moves (:func:`body_moving`; every row if it never does), the final
      value from the last of them: a rover that stands has no direction of travel, and the β0
      of the creep of its last millimetre per second (the wheels stopped at the path's end) is
      noise of tens of degrees, which in the RMS would weigh by how long a run stands after it
      stops, not by how it drove;
    - ``path_completed``: the fraction of the path's length covered (progress, clipped to 0–1);
    - ``rms_orientation_after_start_deg`` (when the series has ``t_s``, ``vx_mps`` and
      ``vy_mps``): the orientation RMS over the rows in which the body moves, from
      :data:`START_LURCH_S` after it first moves (true speed ≥
      :data:`MIN_WHEEL_GROUND_SPEED_MPS`), NaN if it never does. The RMS over the whole run is
      a time average, and on loose soil its start dominates it: until the first control step
      with a slip to steer against, the body drifts downhill at its uncompensated vehicle slip
      angle (θ0 + β0 ≈ −11° on the 10° slope), whatever the controller. The same start then
      weighs more in a run that finishes sooner (docs/design.md §11.3).

    Parameters
    ----------
    ts
        Time series with ``l_e_m``, ``yaw_rad``, ``beta0_rad``, ``theta_d_rad``, ``progress_m``.
    path_length_m
        Length of the reference path [m].
    """
    le = np.asarray(ts["l_e_m"], float)
    orient = wrap_angle(np.asarray(ts["yaw_rad"]) + np.asarray(ts["beta0_rad"])
                        - np.asarray(ts["theta_d_rad"]))
    orient_deg = np.degrees(orient)
    final_progress = float(np.asarray(ts["progress_m"])[-1])
    # Rows in which the body moves (None without a velocity): those with a direction of
    # travel, and the ones that date the end of the run's start.
    moving = np.nonzero(body_moving(ts))[0] if "vx_mps" in ts and "vy_mps" in ts else None
    travels = moving if moving is not None and moving.size else np.arange(le.size)
    last = int(travels[-1])
    out = {
        "rms_distance_m": rms(le),
        "final_distance_m": float(abs(le[-1])),
        "rms_orientation_deg": rms(orient_deg[travels]),
        "final_orientation_deg": float(abs(orient_deg[last])),
        "path_completed": float(np.clip(final_progress / path_length_m, 0.0, 1.0)),
        "max_distance_m": float(np.max(np.abs(le))),
        "final_lateral_m": float(le[-1]),
    }
    out["rms_distance_pct"] = 100.0 * out["rms_distance_m"] / path_length_m
    out["final_distance_pct"] = 100.0 * out["final_distance_m"] / path_length_m
    if moving is not None and "t_s" in ts:
        t = np.asarray(ts["t_s"], float)
        out["rms_orientation_after_start_deg"] = (
            rms(orient_deg[moving[t[moving] >= t[moving[0]] + START_LURCH_S]])
            if moving.size else math.nan)
    return out


def estimate_error_across_path(ts: Mapping[str, np.ndarray]) -> np.ndarray:
    """The estimated position's error normal to the path's tangent at the rover's true
    projection, −e_x sin θ_d + e_y cos θ_d per row [m] (positive: the estimate lies left of the
    rover as the path runs)."""
    th = np.asarray(ts["theta_d_rad"], float)
    ex = np.asarray(ts["est_x_m"], float) - np.asarray(ts["x_m"], float)
    ey = np.asarray(ts["est_y_m"], float) - np.asarray(ts["y_m"], float)
    result: np.ndarray = -ex * np.sin(th) + ey * np.cos(th)
    return result


def measured_path_metrics(ts: Mapping[str, np.ndarray], path_length_m: float
                          ) -> dict[str, float]:
    """The distance and orientation errors as the run's estimator measured them.

    [I Table II]'s errors are what the test bed's sensors saw: the overhead camera's positions,
    velocities by differencing them, the heading from a gyro [I Sec. IV-A]. For a run fed by the
    ``mocap`` estimator these are the same errors read off the camera, the like-for-like figures
    beside [I]'s (docs/design.md §11.3); for any other estimator, the errors its estimate shows.

    - ``measured_rms_distance_m`` / ``_pct``: RMS of the estimate's lateral error from the
      path, ``est_l_e_m`` (the estimated position projected on the path);
    - ``measured_rms_orientation_deg``: RMS of est θ0 + est β0 − θ_d (wrapped), θ_d the
      path's direction at that projection, ``est_theta_d_rad``.

    A series stored without those two columns is scored at the rover's true projection
    instead: the true l_e plus the estimate's position error normal to the path's tangent
    there, and that tangent (exact on a straight path, to first order in the estimate's
    along-track error on a curve).

    Both are taken over the rows of :func:`path_metrics` (the body moves; every row if it never
    does) on which the estimate is valid (``est_valid``, when the series has it) and finite, so
    they differ from the true figures by the measurement alone. NaN without such rows.
    """
    if "est_l_e_m" in ts and "est_theta_d_rad" in ts:
        le = np.asarray(ts["est_l_e_m"], float)
        th = np.asarray(ts["est_theta_d_rad"], float)
    else:
        th = np.asarray(ts["theta_d_rad"], float)
        le = np.asarray(ts["l_e_m"], float) + estimate_error_across_path(ts)
    orient = np.degrees(wrap_angle(np.asarray(ts["est_yaw_rad"], float)
                                   + np.asarray(ts["est_beta0_rad"], float) - th))
    rows = body_moving(ts)
    if not rows.any():
        rows = np.ones(le.size, dtype=bool)
    if "est_valid" in ts:
        rows &= np.asarray(ts["est_valid"], float) > 0.5
    dist = rms(le[rows & np.isfinite(le)])
    return {"measured_rms_distance_m": dist,
            "measured_rms_distance_pct": 100.0 * dist / path_length_m,
            "measured_rms_orientation_deg": rms(orient[rows & np.isfinite(orient)])}


#: How long after the body first moves the start's lurch lasts, for
#: ``rms_orientation_after_start_deg`` [s]: the wheels spin until the soil's shear has built up
#: over a relaxation length or two (≈ 14 mm each for the test bed's wheel, a few tenths of a
#: second at its speed), and the first control period (0.5 s) passes before any controller
#: has a slip to steer against.
START_LURCH_S = 1.0
#: Below this wheel rate a wheel counts as stopped [rad/s].
MIN_WHEEL_RATE_RADPS = 0.01
#: Below this wheel rate a wheel's slip ratio is not scored [rad/s]. s = 1 − v / (r ω) [I eq
#: 15] is ill-conditioned as r ω → 0 (a velocity error δv moves it by δv / (r ω)): at the
#: stopped-wheel threshold above, 1 mm/s of error moves it by 2. This is the rule for the
#: slip angles below (a tenth of the test bed's wheel speed, r ω = 4.5 mm/s for its 5 cm
#: wheels): slower, 1 mm/s of velocity error moves s by more than 0.2. In a run these are
#: the rows where the wheels spin up from rest or stop at the path's end.
MIN_SLIP_WHEEL_RATE_RADPS = 0.09
#: Below this ground speed a slip angle is not scored [m/s]: a wheel's β_i for its centre, the
#: rover's β0 for its CG. A slip angle is the direction of travel over the ground [I eqs 1,
#: 4]: undefined when there is no travel, and ill-conditioned near it (a velocity error δv
#: turns it by about δv / |v|). The threshold is a tenth of the test bed's wheel speed
#: (r ω = 0.05 m × 0.9 rad/s): slower than that the wheels slip by more than 0.9 or barely
#: turn, and 1 mm/s of velocity error already turns the direction by more than 10°.
MIN_WHEEL_GROUND_SPEED_MPS = 0.0045

#: The 95 % two-sided χ² band of the NEES of a 6-dimensional estimate (x, y, yaw, v_x, v_y, ω).
NEES_BAND_6 = (1.2373442457, 14.4493753638)


def estimate_metrics(ts: Mapping[str, np.ndarray]) -> dict[str, float]:
    """How well the estimate fed to the controller matched the truth (docs/design.md §11.3).

    Over every row after the start (the first row is the estimator's reset):

    - ``slip_ratio_rmse``: RMS of est − true s_i over all wheels, on the rows where the wheel
      turns fast enough for its slip ratio to be defined (|ω_i| ≥
      ``MIN_SLIP_WHEEL_RATE_RADPS``), and ``slip_ratio_scored_frac``, the share of the turning
      wheel-rows (|ω_i| ≥ ``MIN_WHEEL_RATE_RADPS``) that were scored;
    - ``slip_angle_rmse_deg``: RMS of est − true β_i (:func:`slip_angle_error`) on the rows where the wheel
      also travels over the ground (true speed of its centre ≥ ``MIN_WHEEL_GROUND_SPEED_MPS``,
      column ``wheel_speed<i>_mps``: the slip angle of a wheel that does not travel is
      undefined) [deg], and ``slip_angle_scored_frac``, the share of the turning wheel-rows
      that were scored;
    - ``beta0_rmse_deg``: RMS of est − true β0 (alike) on the rows where the CG travels (true
      speed ≥ ``MIN_WHEEL_GROUND_SPEED_MPS``, the same rule as for β_i) [deg], and
      ``beta0_scored_frac``, the share of the rows that were scored;
    - ``heading_rmse_deg``: RMS of est − true heading (wrapped) [deg];
    - ``position_drift_pct``: final position error over the distance the rover travelled [%];
    - ``cross_track_estimate_rmse_m`` (when the series has the path's tangent, ``theta_d_rad``):
      RMS of the estimate's position error across the path, normal to its tangent at the
      rover's true projection [m]. A controller steers the *estimated* rover onto the path, so
      it leaves about this much true distance error however well it steers;
    - ``nees_in_band_frac``: share of rows whose NEES lies in the 95 % χ²(6) band
      (:data:`NEES_BAND_6`; rows without a finite NEES count as outside), with
      ``nees_below_band_frac`` and ``nees_above_band_frac`` the shares below it (the covariance
      larger than the errors: a cautious estimator) and above it (an overconfident one), and
      ``nees_mean``, the mean of the finite ones (6 for a consistent estimator).
    """
    w = (1, 2, 3, 4)
    k = slice(1, None)
    rates = np.stack([np.abs(np.asarray(ts[f"omega{i}_radps"])) for i in w])[:, k]
    turning = rates >= MIN_WHEEL_RATE_RADPS
    ds = np.stack([np.asarray(ts[f"est_slip{i}"]) - np.asarray(ts[f"slip{i}"]) for i in w])[:, k]
    db = np.stack([slip_angle_error(ts[f"est_beta{i}_rad"], ts[f"beta{i}_rad"])
                   for i in w])[:, k]
    travelling = np.stack([slip_angle_scored(ts, i) for i in w])[:, k]
    slip_rows = np.stack([slip_ratio_scored(ts, i) for i in w])[:, k]
    ds, db = ds[slip_rows], db[travelling]
    moving = body_moving(ts)[k]
    db0 = slip_angle_error(ts["est_beta0_rad"], ts["beta0_rad"])[k][moving]
    dyaw = wrap_angle(np.asarray(ts["est_yaw_rad"]) - np.asarray(ts["yaw_rad"]))[k]
    x, y = np.asarray(ts["x_m"]), np.asarray(ts["y_m"])
    travelled = float(np.sum(np.hypot(np.diff(x), np.diff(y))))
    err = math.hypot(float(ts["est_x_m"][-1]) - x[-1], float(ts["est_y_m"][-1]) - y[-1])
    nees = np.asarray(ts["nees"], float)[k]
    finite = np.isfinite(nees)
    lo, hi = NEES_BAND_6
    extra = {}
    if "theta_d_rad" in ts:
        extra["cross_track_estimate_rmse_m"] = rms(estimate_error_across_path(ts)[k])
    return extra | {
        "slip_ratio_rmse": rms(ds),
        "slip_ratio_scored_frac": float(slip_rows.sum() / turning.sum())
        if turning.any() else math.nan,
        "slip_angle_rmse_deg": float(np.degrees(rms(db))),
        "slip_angle_scored_frac": float(travelling.sum() / turning.sum())
        if turning.any() else math.nan,
        "beta0_rmse_deg": float(np.degrees(rms(db0))),
        "beta0_scored_frac": float(np.mean(moving)) if moving.size else math.nan,
        "heading_rmse_deg": float(np.degrees(rms(dyaw))),
        "position_drift_pct": 100.0 * err / travelled if travelled > 0 else math.nan,
        "nees_in_band_frac": float(np.mean(finite & (nees >= lo) & (nees <= hi)))
        if nees.size else math.nan,
        "nees_below_band_frac": float(np.mean(finite & (nees < lo))) if nees.size else math.nan,
        "nees_above_band_frac": float(np.mean(finite & (nees > hi))) if nees.size else math.nan,
        "nees_mean": float(np.mean(nees[finite])) if finite.any() else math.nan,
    }


def delayed_truth_metrics(ts: Mapping[str, np.ndarray], track_offset_m: float) -> dict[str, float]:
    """The estimate against the truth as the imprint camera sees it, late (docs/design.md §11.3).

    An imprint image shows the track laid when the wheel was ``track_offset_m`` back along it
    (:class:`sim.imprint.ImprintCameraSensor`), so it tells the slip of that moment, not of now.
    For reference, this scores the *delayed truth*: an estimate that knew every wheel's true
    slip ratio and slip angle of that moment and held them since. It is not a bound on every
    estimator (one that predicts how the slip changes can do better), but it says how much of an
    estimator's error the camera's delay alone explains when the slip changes along the path.

    Scored on the rows (after the reset row) where the wheel is scored by
    :func:`estimate_metrics` and has travelled ``track_offset_m`` since it started turning, so
    that the delayed truth exists; the wheel's travel is the integral of its centre's ground
    speed (``wheel_speed<i>_mps``). Returns ``delay_truth_slip_ratio_rmse`` and
    ``delay_truth_slip_angle_rmse_deg`` (the delayed truth), and
    ``delay_rows_slip_ratio_rmse`` and ``delay_rows_slip_angle_rmse_deg`` (the estimate on the
    same rows), all NaN where no row qualifies.
    """
    t = np.asarray(ts["t_s"], float)
    dt = np.diff(t, prepend=t[0])
    ds_truth, ds_est, db_truth, db_est = [], [], [], []
    for i in (1, 2, 3, 4):
        s, beta = np.asarray(ts[f"slip{i}"], float), np.asarray(ts[f"beta{i}_rad"], float)
        speed = np.asarray(ts[f"wheel_speed{i}_mps"], float)
        turning = np.abs(np.asarray(ts[f"omega{i}_radps"], float)) >= MIN_WHEEL_RATE_RADPS
        turning[0] = False
        if not turning.any():
            continue
        travel = np.cumsum(np.where(np.isfinite(speed), speed, 0.0) * dt)
        start = travel[int(np.argmax(turning))]
        then = np.searchsorted(travel, travel - track_offset_m, side="left")
        rows = turning & (travel - start >= track_offset_m)
        angle_rows = rows & slip_angle_scored(ts, i)
        slip_rows = rows & slip_ratio_scored(ts, i)
        ds_truth.append((s[then] - s)[slip_rows])
        ds_est.append((np.asarray(ts[f"est_slip{i}"], float) - s)[slip_rows])
        db_truth.append(slip_angle_error(beta[then], beta)[angle_rows])
        db_est.append(slip_angle_error(ts[f"est_beta{i}_rad"], beta)[angle_rows])

    def cat(parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(parts) if parts else np.zeros(0)

    return {"delay_truth_slip_ratio_rmse": rms(cat(ds_truth)),
            "delay_truth_slip_angle_rmse_deg": float(np.degrees(rms(cat(db_truth)))),
            "delay_rows_slip_ratio_rmse": rms(cat(ds_est)),
            "delay_rows_slip_angle_rmse_deg": float(np.degrees(rms(cat(db_est))))}


def reacquisition_metrics(reacquired: Mapping[str, int] | None) -> dict[str, float]:
    """How often an estimator re-opened its state to take a measurement it had refused, or
    re-opened its gyro bias (``reacquired_<what>``), from its ``reacquired[what]`` counts.

    ``reacquired_gyro_bias`` is always there (0 when the gyro-bias watch never acted): driving,
    the watch can take a lasting yaw of the body that the filter's model lacks for a bias
    step, and the heading then drifts at that false bias (docs/design.md §9.4).
    """
    if reacquired is None:
        return {}
    counts = {"gyro_bias": 0, **reacquired}
    return {f"reacquired_{what}": float(n) for what, n in counts.items()}


def rejection_metrics(rejections: Mapping[str, Mapping[str, int]] | None) -> dict[str, float]:
    """Rejected measurements by sensor (``rejected_<sensor>``) and by reason
    (``rejected_by_<reason>``), from an estimator's ``rejections[sensor][reason]`` counts."""
    if not rejections:
        return {}
    out: dict[str, float] = {}
    reasons: dict[str, float] = {}
    for sensor, counts in rejections.items():
        out[f"rejected_{sensor}"] = float(sum(counts.values()))
        for reason, n in counts.items():
            reasons[f"rejected_by_{reason}"] = reasons.get(f"rejected_by_{reason}", 0.0) + n
    out.update(reasons)
    return out
