"""The estimate metrics behind the estimator's acceptance table, on hand-made time series.

Each case is built so that the expected value is a closed form; the first row of every series
is the estimator's reset and is not scored."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from experiments.config import expand
from experiments.episode import run_episode, vehicle_nees
from experiments.metrics import (
    NEES_BAND_6,
    delayed_truth_metrics,
    estimate_metrics,
    measured_path_metrics,
    reacquisition_metrics,
    rejection_metrics,
)
from slipctl.types import VehicleState

N = 5  # rows, the first one the reset


def series(**over):
    """Truth and estimate identical, the rover moving along +x from 0 to 1 m, wheels turning."""
    ts = {"x_m": np.linspace(0.0, 1.0, N), "y_m": np.zeros(N), "yaw_rad": np.zeros(N),
          "vx_mps": np.full(N, 0.05), "vy_mps": np.zeros(N), "beta0_rad": np.zeros(N),
          "nees": np.full(N, 6.0)}
    for i in (1, 2, 3, 4):
        ts[f"slip{i}"] = np.full(N, 0.2)
        ts[f"beta{i}_rad"] = np.full(N, -0.1)
        ts[f"omega{i}_radps"] = np.full(N, 0.9)
        ts[f"wheel_speed{i}_mps"] = np.full(N, 0.05)  # wheel centres travel: β_i is defined
    for key in ("x_m", "y_m", "yaw_rad", "beta0_rad"):
        ts[f"est_{key}"] = ts[key].copy()
    for i in (1, 2, 3, 4):
        ts[f"est_slip{i}"] = ts[f"slip{i}"].copy()
        ts[f"est_beta{i}_rad"] = ts[f"beta{i}_rad"].copy()
    ts.update(over)
    return ts


def test_a_perfect_estimate_scores_zero():
    m = estimate_metrics(series())
    for key in ("slip_ratio_rmse", "slip_angle_rmse_deg", "beta0_rmse_deg", "heading_rmse_deg",
                "position_drift_pct"):
        assert m[key] == 0.0, key
    assert m["nees_in_band_frac"] == 1.0 and m["nees_mean"] == 6.0


def test_slip_error_of_one_wheel_is_averaged_over_all_four():
    ts = series()
    ts["est_slip1"] = ts["slip1"] + 0.1
    # RMS over 4 wheels × 4 rows with one wheel off by 0.1: sqrt(0.1² / 4) = 0.05.
    assert_allclose(estimate_metrics(ts)["slip_ratio_rmse"], 0.05, rtol=1e-12)


def test_a_stopped_wheel_is_not_scored():
    ts = series()
    ts["omega2_radps"] = np.zeros(N)
    ts["est_slip2"] = ts["slip2"] + 1.0            # a stopped wheel has no slip ratio
    ts["est_beta2_rad"] = ts["beta2_rad"] + 2.0    # nor a slip angle
    ts["est_slip1"] = ts["slip1"] + 0.1
    # Three turning wheels, one off by 0.1: sqrt(0.1² / 3).
    m = estimate_metrics(ts)
    assert_allclose(m["slip_ratio_rmse"], 0.1 / math.sqrt(3.0), rtol=1e-12)
    assert m["slip_angle_rmse_deg"] == 0.0


def test_slip_angle_and_heading_errors_are_wrapped():
    ts = series()
    ts["beta3_rad"] = np.full(N, math.pi - 0.01)
    ts["est_beta3_rad"] = np.full(N, -math.pi + 0.01)   # 0.02 rad away across ±π
    ts["yaw_rad"] = np.full(N, math.pi - 0.005)
    ts["est_yaw_rad"] = np.full(N, -math.pi + 0.005)    # 0.01 rad away
    m = estimate_metrics(ts)
    assert_allclose(m["slip_angle_rmse_deg"], math.degrees(0.02 / 2.0), rtol=1e-9)
    assert_allclose(m["heading_rmse_deg"], math.degrees(0.01), rtol=1e-9)


def test_slip_ratio_is_scored_only_where_the_wheel_turns_fast_enough_to_have_one():
    # Wheel 1 stops at the path's end (last row, 0.005 rad/s: r ω = 0.25 mm/s, where 1 mm/s
    # of velocity error moves s by 4) and spins up on row 1 (0.05 rad/s): neither slip is
    # scored, by the rule for slip angles (a tenth of the test bed's wheel speed). Wheel 2
    # turns slowly but above it (0.1 rad/s): its 0.05 error counts.
    ts = series()
    ts["omega1_radps"][[1, -1]] = [0.05, 0.005]
    ts["est_slip1"][[1, -1]] = [0.9, 0.95]
    ts["omega2_radps"][2] = 0.1
    ts["est_slip2"][2] += 0.05
    m = estimate_metrics(ts)
    # Rows 1..4 of 4 wheels (row 0 is the reset): 15 turning (row 4 of wheel 1 stopped), 14 scored.
    assert m["slip_ratio_scored_frac"] == pytest.approx(14 / 15)
    assert m["slip_ratio_rmse"] == pytest.approx(math.sqrt(0.05 ** 2 / 14))


def test_vehicle_slip_angle_is_scored_only_while_moving():
    # Standing, β0 is undefined; creeping at 2 mm/s (starting off), 1 mm/s of velocity error
    # turns it by 30°: neither is scored, by the rule for the wheels' slip angles.
    ts = series()
    ts["vx_mps"] = np.array([0.05, 0.0, 0.002, 0.05, 0.05])
    ts["est_beta0_rad"] = np.array([0.0, 1.0, 1.0, 0.03, -0.03])
    m = estimate_metrics(ts)
    assert_allclose(m["beta0_rmse_deg"], math.degrees(0.03), rtol=1e-12)
    assert m["beta0_scored_frac"] == pytest.approx(2 / 4)


def test_position_drift_is_the_final_error_over_the_distance_travelled():
    ts = series()
    ts["y_m"] = np.array([0.0, 0.0, 0.0, 0.0, 0.0])
    ts["est_x_m"] = ts["x_m"] + np.array([0.0, 0.2, -0.1, 0.0, 0.03])
    ts["est_y_m"] = np.array([0.0, 0.0, 0.0, 0.0, 0.04])
    # Travelled 1 m along x; the final estimate is (0.03, 0.04) off: 5 cm, 5 %.
    assert_allclose(estimate_metrics(ts)["position_drift_pct"], 5.0, rtol=1e-12)


def test_position_drift_is_taken_over_the_distance_travelled_along_a_curved_track():
    # A quarter circle of radius 1 m in four equal chords: travelled 4 · 2 sin(π/16) ≈ 1.5607 m,
    # while the start and end are only √2 m apart. The final estimate is 5 cm off.
    phi = np.linspace(0.0, 0.5 * math.pi, N)
    x, y = np.sin(phi), 1.0 - np.cos(phi)
    ts = series(x_m=x, y_m=y, est_x_m=x + np.array([0.0, 0.0, 0.0, 0.0, 0.03]),
                est_y_m=y + np.array([0.0, 0.0, 0.0, 0.0, 0.04]))
    travelled = 8.0 * math.sin(math.pi / 16.0)
    assert_allclose(estimate_metrics(ts)["position_drift_pct"], 5.0 / travelled, rtol=1e-12)
    assert abs(5.0 / travelled - 5.0 / math.sqrt(2.0)) > 0.3  # 3.20 % against 3.54 %


def test_the_cross_track_error_of_the_estimate_is_its_error_normal_to_the_path():
    # A path along +45°: an estimate 3 mm ahead along it and 4 mm to its left is 4 mm across it.
    ts = series(theta_d_rad=np.full(N, math.pi / 4))
    along, left = np.array([1.0, 1.0]) / math.sqrt(2.0), np.array([-1.0, 1.0]) / math.sqrt(2.0)
    off = 0.003 * along + 0.004 * left
    ts["est_x_m"] = ts["x_m"] + off[0]
    ts["est_y_m"] = ts["y_m"] + off[1]
    ts["est_x_m"][0] += 1.0  # the reset row is not scored
    assert_allclose(estimate_metrics(ts)["cross_track_estimate_rmse_m"], 0.004, rtol=1e-9)
    assert "cross_track_estimate_rmse_m" not in estimate_metrics(series())


def path_series(**over):
    """:func:`series` on a straight path along +x (θ_d = 0), 2 cm to its left, valid estimate."""
    ts = series(theta_d_rad=np.zeros(N), l_e_m=np.full(N, 0.02), y_m=np.full(N, 0.02),
                est_valid=np.ones(N))
    ts["est_y_m"] = ts["y_m"].copy()
    ts.update(over)
    return ts


def test_a_perfect_estimate_measures_the_true_path_errors():
    ts = path_series(yaw_rad=np.full(N, 0.1), est_yaw_rad=np.full(N, 0.1))
    m = measured_path_metrics(ts, 2.0)
    assert_allclose(m["measured_rms_distance_m"], 0.02, rtol=1e-12)
    assert_allclose(m["measured_rms_distance_pct"], 1.0, rtol=1e-12)  # 2 cm of a 2 m path
    assert_allclose(m["measured_rms_orientation_deg"], math.degrees(0.1), rtol=1e-12)


def test_the_measured_errors_are_those_of_the_estimate():
    # The estimate 1 cm right of the truth (y − 0.01) and its direction of travel off by
    # est θ0 + est β0 = 0.03 + 0.02 rad: the camera sees 1 cm and 0.05 rad.
    ts = path_series(est_y_m=np.full(N, 0.01), est_yaw_rad=np.full(N, 0.03),
                     est_beta0_rad=np.full(N, 0.02))
    m = measured_path_metrics(ts, 1.0)
    assert_allclose(m["measured_rms_distance_m"], 0.01, rtol=1e-12)
    assert_allclose(m["measured_rms_orientation_deg"], math.degrees(0.05), rtol=1e-12)


def test_the_measured_distance_is_taken_across_the_path():
    # A path along +90°: an estimate 3 mm ahead along it and 4 mm to its left (−x) measures
    # l_e + 4 mm, whatever its error along the path.
    ts = path_series(theta_d_rad=np.full(N, math.pi / 2), l_e_m=np.full(N, 0.01))
    ts["est_x_m"] = ts["x_m"] - 0.004
    ts["est_y_m"] = ts["y_m"] + 0.003
    assert_allclose(measured_path_metrics(ts, 1.0)["measured_rms_distance_m"], 0.014,
                    rtol=1e-9)


def test_the_measured_errors_leave_out_invalid_estimates_and_a_standing_rover():
    # Row 0: the estimate not yet valid; row 4: the body stands. Rows 1–3 measure 0.03 rad.
    est_beta0 = np.array([1.0, 0.03, 0.03, 0.03, -1.0])
    ts = path_series(est_beta0_rad=est_beta0, est_valid=np.array([0.0, 1, 1, 1, 1]),
                     vx_mps=np.array([0.05, 0.05, 0.05, 0.05, 0.0]))
    assert_allclose(measured_path_metrics(ts, 1.0)["measured_rms_orientation_deg"],
                    math.degrees(0.03), rtol=1e-12)
    ts["est_valid"] = np.zeros(N)
    assert math.isnan(measured_path_metrics(ts, 1.0)["measured_rms_orientation_deg"])


def test_on_a_curve_the_measured_errors_are_those_of_the_estimates_own_projection():
    # An arc of 1 m radius about the origin, driven counter-clockwise: the rover on it at
    # polar angle 0, heading along it (+90°); the estimate 0.2 rad further along, on the arc
    # and heading along it there. Measured at its own projection it is on the path and
    # travels along it: no error. Taken at the rover's true projection instead (a series
    # stored without the estimate's path errors), it reads 1 − cos 0.2 = 2 cm off the path
    # and 0.2 rad off its direction.
    a = 0.2
    ts = path_series(x_m=np.ones(N), y_m=np.zeros(N), l_e_m=np.zeros(N),
                     yaw_rad=np.full(N, math.pi / 2), theta_d_rad=np.full(N, math.pi / 2),
                     est_x_m=np.full(N, math.cos(a)), est_y_m=np.full(N, math.sin(a)),
                     est_yaw_rad=np.full(N, math.pi / 2 + a))
    ts["est_l_e_m"], ts["est_theta_d_rad"] = np.zeros(N), np.full(N, math.pi / 2 + a)
    m = measured_path_metrics(ts, 1.0)
    assert m["measured_rms_distance_m"] == 0.0 and m["measured_rms_orientation_deg"] == 0.0
    del ts["est_l_e_m"], ts["est_theta_d_rad"]
    m = measured_path_metrics(ts, 1.0)
    assert_allclose(m["measured_rms_distance_m"], 1.0 - math.cos(a), rtol=1e-9)
    assert_allclose(m["measured_rms_orientation_deg"], math.degrees(a), rtol=1e-9)


def test_an_episode_logs_the_path_errors_of_its_estimate():
    from experiments.scenario import build_path

    (spec,) = expand({"seed": 2, "duration_s": 4.0, "estimator": {"kind": "mocap"},
                      "path": {"kind": "arc", "radius_m": 1.0}}, [])
    ts = run_episode(spec.config).timeseries
    path = build_path(spec.config)
    for k in (5, 20, len(ts["t_s"]) - 1):
        pe = path.project(ts["est_x_m"][k], ts["est_y_m"][k])
        assert ts["est_l_e_m"][k] == pe.l_e_m and ts["est_theta_d_rad"][k] == pe.theta_d_rad
    assert not np.allclose(ts["est_l_e_m"], ts["l_e_m"])  # the camera's, not the truth's


def test_a_camera_fed_run_reports_what_the_camera_measured():
    (spec,) = expand({"seed": 1, "duration_s": 6.0, "terrain": {"slope_deg": 10.0},
                      "estimator": {"kind": "mocap"}}, [])
    m = run_episode(spec.config).metrics
    # The camera's velocity noise adds to the direction of travel it measures; its positions
    # lie within a centimetre of the truth.
    assert m["measured_rms_orientation_deg"] > m["rms_orientation_deg"]
    assert abs(m["measured_rms_distance_m"] - m["rms_distance_m"]) < 0.01
    (truth,) = expand({"seed": 1, "duration_s": 2.0, "estimator": {"kind": "truth"}}, [])
    assert "measured_rms_orientation_deg" not in run_episode(truth.config).metrics


def test_nees_band_counts_both_edges_and_missing_values():
    lo, hi = NEES_BAND_6
    ts = series(nees=np.array([100.0, 0.5 * lo, 0.5 * (lo + hi), 2.0 * hi, math.nan]))
    m = estimate_metrics(ts)
    # Scored rows: below the band, inside, above, missing: one in four.
    assert m["nees_in_band_frac"] == 0.25
    # ... one below (cautious), one above (overconfident); the missing row is neither.
    assert m["nees_below_band_frac"] == 0.25 and m["nees_above_band_frac"] == 0.25
    assert_allclose(m["nees_mean"], (0.5 * lo + 0.5 * (lo + hi) + 2.0 * hi) / 3.0, rtol=1e-12)
    # Two below, one inside, one above: which way the NEES leaves its band is told apart.
    ts = series(nees=np.array([100.0, 0.5 * lo, 0.9 * lo, 1.1 * lo, 1.1 * hi]))
    m = estimate_metrics(ts)
    assert (m["nees_below_band_frac"], m["nees_in_band_frac"], m["nees_above_band_frac"]) == (
        0.5, 0.25, 0.25)


class _Truth:
    x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps = 1.0, 2.0, math.pi - 0.01, 0.04, 0.0, 0.0


def test_vehicle_nees_by_hand():
    std = np.array([0.01, 0.02, 0.01, 0.005, 0.005, 0.001])
    est = VehicleState(x_m=1.01, y_m=1.98, yaw_rad=-math.pi + 0.01, vx_mps=0.045, vy_mps=0.0,
                       yaw_rate_radps=0.002, cov=np.diag(std ** 2))
    e = np.array([0.01, -0.02, 0.02, 0.005, 0.0, 0.002])  # the yaw error wrapped: 0.02 rad
    assert_allclose(vehicle_nees(est, _Truth()), float(np.sum((e / std) ** 2)), rtol=1e-9)
    assert math.isnan(vehicle_nees(VehicleState(x_m=1.0, y_m=2.0, yaw_rad=0.0, vx_mps=0.0,
                                                vy_mps=0.0, yaw_rate_radps=0.0), _Truth()))
    not_pd = np.diag([1.0, 1.0, 1.0, 1.0, 1.0, -1.0])
    assert math.isnan(vehicle_nees(VehicleState(x_m=1.0, y_m=2.0, yaw_rad=0.0, vx_mps=0.0,
                                                vy_mps=0.0, yaw_rate_radps=0.0, cov=not_pd),
                                   _Truth()))


@pytest.mark.parametrize("budget_s, expected", [(1e-9, 1.0), (5.0, 0.0)])
def test_fallback_fraction_of_an_episode(budget_s, expected):
    # A time budget no solver can keep makes every control step the fallback; a generous one
    # none. 2 s at a 0.5 s control period: control steps at 0, 0.5, 1 and 1.5 s.
    cfg = expand({"controller": {"kind": "nmpc", "nmpc": {"time_budget_s": budget_s}},
                  "terrain": {"slope_deg": 7.5}, "duration_s": 2.0, "seed": 2})[0].config
    m = run_episode(cfg).metrics
    assert m["fallback_frac"] == expected
    assert m["fallback_steps"] == expected * 4


# The delayed truth. Rows every 0.125 s, wheel centres at 0.5 m/s: 0.0625 m per row, so a
# track offset of 0.25 m is exactly four rows (binary-exact numbers, no rounding at the edge).
DT, SPEED, OFFSET, M = 0.125, 0.5, 0.25, 12


def ramp_series(**over):
    n = np.arange(M, dtype=float)
    ts = {"t_s": DT * n}
    for i in (1, 2, 3, 4):
        ts[f"slip{i}"] = 0.2 + 0.01 * n          # slip climbs 0.01 per row
        ts[f"beta{i}_rad"] = -0.1 + 0.02 * n     # slip angle 0.02 rad per row
        ts[f"omega{i}_radps"] = np.full(M, 0.9)
        ts[f"wheel_speed{i}_mps"] = np.full(M, SPEED)
        ts[f"est_slip{i}"] = ts[f"slip{i}"] + 0.03
        ts[f"est_beta{i}_rad"] = ts[f"beta{i}_rad"] - 0.05
    ts.update(over)
    return ts


def test_the_delayed_truth_is_the_truth_of_four_rows_back():
    # Wheels turn from row 1 (row 0 is the reset): from row 5 on they have travelled 0.25 m
    # since, and the delayed truth is the truth of row n − 4, four steps of the ramp behind.
    m = delayed_truth_metrics(ramp_series(), OFFSET)
    assert_allclose(m["delay_truth_slip_ratio_rmse"], 0.04, rtol=1e-12)
    assert_allclose(m["delay_truth_slip_angle_rmse_deg"], math.degrees(0.08), rtol=1e-12)
    assert_allclose(m["delay_rows_slip_ratio_rmse"], 0.03, rtol=1e-12)
    assert_allclose(m["delay_rows_slip_angle_rmse_deg"], math.degrees(0.05), rtol=1e-12)


def test_the_delayed_truth_scores_only_rows_whose_track_was_laid_after_the_start():
    # Wheel 1 starts turning at row 4: it qualifies from row 8 on. Its estimate is off by 0.3
    # on rows 5-7, before it qualifies, and by 0.03 after, as the other wheels' all along: a
    # metric that took the start at the reset would score those 0.3 errors too.
    n = np.arange(M)
    omega = np.where(n >= 4, 0.9, 0.0)
    est = 0.2 + 0.01 * n + np.where(n < 8, 0.3, 0.03)
    m = delayed_truth_metrics(ramp_series(omega1_radps=omega, est_slip1=est), OFFSET)
    assert_allclose(m["delay_rows_slip_ratio_rmse"], 0.03, rtol=1e-12)
    assert_allclose(m["delay_truth_slip_ratio_rmse"], 0.04, rtol=1e-12)


def test_the_delayed_truth_follows_a_slip_that_stops_changing():
    # The slip climbs to 0.26 at row 6 and stays: the delayed truth lags it by four rows and
    # catches up at row 10.
    flat = np.minimum(0.2 + 0.01 * np.arange(M), 0.26)
    m = delayed_truth_metrics(ramp_series(**{f"slip{i}": flat for i in (1, 2, 3, 4)}), OFFSET)
    lag = np.array([flat[k - 4] - flat[k] for k in range(5, M)])
    assert lag[-1] == 0.0 and lag[0] < 0.0
    assert_allclose(m["delay_truth_slip_ratio_rmse"], math.sqrt(np.mean(lag ** 2)), rtol=1e-12)


def test_no_row_qualifies_when_the_offset_is_longer_than_the_run():
    m = delayed_truth_metrics(ramp_series(), SPEED * DT * M + 1.0)
    assert all(math.isnan(v) for v in m.values())


def test_a_run_with_the_imprint_camera_reports_the_delayed_truth():
    from experiments.ekf_evaluation import specs

    (spec,) = specs([1], ["slope 5°"], ["full"], ["duration_s=8.0"])
    m = run_episode(spec.config).metrics
    assert m["imprint_track_offset_m"] > 0.05
    assert m["estimator_restores"] == 0.0  # a healthy run: the filter never fell back
    assert m["reacquired_gyro_bias"] == 0.0  # ... nor took a yaw for a gyro bias step
    for key in ("delay_truth_slip_ratio_rmse", "delay_rows_slip_ratio_rmse"):
        assert math.isfinite(m[key]), key


def test_reacquisitions_are_counted_by_what_and_the_gyro_bias_always():
    m = reacquisition_metrics({"visual_odometry": 3, "gyro_bias": 2, "gyro_start": 1})
    assert m == {"reacquired_gyro_bias": 2.0, "reacquired_visual_odometry": 3.0,
                 "reacquired_gyro_start": 1.0}
    # A watch that never acted still has its column (0), so batches can be compared on it.
    assert reacquisition_metrics({"imprint": 4}) == {"reacquired_gyro_bias": 0.0,
                                                    "reacquired_imprint": 4.0}
    assert reacquisition_metrics({}) == {"reacquired_gyro_bias": 0.0}
    assert reacquisition_metrics(None) == {}  # an estimator that counts none reports none


def test_rejections_are_counted_by_sensor_and_summed_by_reason_over_the_sensors():
    m = rejection_metrics({"imprint": {"gate": 2, "stale": 1}, "visual_odometry": {"gate": 3}})
    assert m == {"rejected_imprint": 3.0, "rejected_visual_odometry": 3.0,
                 "rejected_by_gate": 5.0, "rejected_by_stale": 1.0}
    assert rejection_metrics({"a": {"gate": 2}, "b": {"gate": 3}}) == {
        "rejected_a": 2.0, "rejected_b": 3.0, "rejected_by_gate": 5.0}
    assert rejection_metrics({}) == {} and rejection_metrics(None) == {}
