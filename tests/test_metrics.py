"""Path metrics [I Table II] and the energy proxy on hand-made trajectories, worked by hand."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from experiments.episode import _energy
from experiments.metrics import (
    MIN_WHEEL_GROUND_SPEED_MPS,
    estimate_metrics,
    path_metrics,
    slip_angle_error,
)
from slipctl.path import StraightPath

LENGTH = 1.07
PATH = StraightPath((0.0, 0.0), 0.0, LENGTH)


def trajectory(x, y, yaw_deg, beta0_deg, path=PATH):
    """A time series as the episode logs it, from CG positions, heading and β0 (degrees)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    n = x.size
    pps = [path.project(a, b) for a, b in zip(x, y, strict=True)]
    return {"l_e_m": np.array([p.l_e_m for p in pps]),
            "theta_d_rad": np.array([p.theta_d_rad for p in pps]),
            "progress_m": np.array([p.progress_m for p in pps]),
            "yaw_rad": np.radians(np.broadcast_to(yaw_deg, n)),
            "beta0_rad": np.radians(np.broadcast_to(beta0_deg, n))}


def test_parallel_offset():
    # 2 cm left of the path all the way, heading along it: every distance error is 0.02 m,
    # 0.02 / 1.07 = 1.8692 % of the path; no orientation error; the path is completed.
    x = np.linspace(0.0, LENGTH, 11)
    m = path_metrics(trajectory(x, np.full(11, 0.02), 0.0, 0.0), LENGTH)
    assert_allclose(m["rms_distance_m"], 0.02, rtol=1e-12)
    assert_allclose(m["final_distance_m"], 0.02, rtol=1e-12)
    assert_allclose(m["rms_distance_pct"], 1.869159, rtol=1e-6)
    assert_allclose(m["final_distance_pct"], 1.869159, rtol=1e-6)
    assert m["rms_orientation_deg"] == 0.0 and m["final_orientation_deg"] == 0.0
    assert m["path_completed"] == 1.0


def test_offset_to_the_right_counts_as_a_distance():
    x = np.linspace(0.0, LENGTH, 5)
    m = path_metrics(trajectory(x, np.full(5, -0.03), 0.0, 0.0), LENGTH)
    assert_allclose(m["final_distance_m"], 0.03, rtol=1e-12)   # a distance: |l_e|
    assert_allclose(m["final_lateral_m"], -0.03, rtol=1e-12)   # signed: right of the path
    assert_allclose(m["rms_distance_m"], 0.03, rtol=1e-12)


def test_constant_heading_error():
    # Driving straight at 3° to the path from its start: at the k-th of 11 equally spaced
    # samples (k = 0..10) the rover has gone d_k = k·D/10 and is d_k sin 3° left of the path.
    # RMS of k over 0..10 is sqrt(Σk² / 11) = sqrt(385 / 11) = sqrt(35) = 5.91608, so the RMS
    # distance is D sin 3° · 5.91608 / 10; the final distance D sin 3°.
    D = 1.0
    d = np.linspace(0.0, D, 11)
    th = math.radians(3.0)
    m = path_metrics(trajectory(d * math.cos(th), d * math.sin(th), 3.0, 0.0), LENGTH)
    assert_allclose(m["rms_distance_m"], D * 0.0523360 * 0.591608, rtol=1e-5)
    assert_allclose(m["final_distance_m"], D * 0.0523360, rtol=1e-5)
    assert_allclose(m["rms_orientation_deg"], 3.0, rtol=1e-12)
    assert_allclose(m["final_orientation_deg"], 3.0, rtol=1e-12)
    # Progress is the distance along the path: D cos 3° = 0.99863 of 1.07 m.
    assert_allclose(m["path_completed"], 0.998630 / 1.07, rtol=1e-5)


def test_vehicle_slip_angle_with_zero_heading_error():
    # Heading along the path but sliding downhill at β0 = −4°: the direction of travel is 4°
    # off the path, and that is the orientation error of [I Table II] (θ0 + β0).
    x = np.linspace(0.0, LENGTH, 6)
    m = path_metrics(trajectory(x, np.zeros(6), 0.0, -4.0), LENGTH)
    assert_allclose(m["rms_orientation_deg"], 4.0, rtol=1e-12)
    assert_allclose(m["final_orientation_deg"], 4.0, rtol=1e-12)


def test_crabbing_along_the_path_has_no_orientation_error():
    # Yawed 4° uphill and sliding 4° downhill: it travels along the path, θ0 + β0 = 0.
    x = np.linspace(0.0, LENGTH, 6)
    m = path_metrics(trajectory(x, np.zeros(6), 4.0, -4.0), LENGTH)
    assert_allclose(m["rms_orientation_deg"], 0.0, atol=1e-12)


def test_orientation_error_wraps_around():
    # θ0 = 179°, path heading −179° (a path toward −x, slightly turned): 2° apart, not 358°.
    path = StraightPath((0.0, 0.0), math.radians(-179.0), LENGTH)
    m = path_metrics(trajectory([0.0, -0.5], [0.0, 0.0], 179.0, 0.0, path), LENGTH)
    assert_allclose(m["final_orientation_deg"], 2.0, rtol=1e-9)


def test_a_run_that_stops_short():
    # The rover covers 0.4 m of the 1.07 m path and stops: 0.4 / 1.07 = 0.373832 done.
    x = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.4, 0.4])
    m = path_metrics(trajectory(x, np.zeros(7), 0.0, 0.0), LENGTH)
    assert_allclose(m["path_completed"], 0.373832, rtol=1e-6)
    assert m["path_completed"] < 1.0


@pytest.mark.parametrize(("x_end", "done"), [(1.3, 1.0), (-0.2, 0.0)])
def test_path_completed_is_clipped_to_the_path(x_end, done):
    m = path_metrics(trajectory([0.0, x_end], [0.0, 0.0], 0.0, 0.0), LENGTH)
    assert m["path_completed"] == done


def test_final_values_are_those_of_the_last_sample():
    # l_e = 0, 0.05, 0.01, 0.03 m: final 0.03 m (not the first sample's 0, nor the maximum);
    # RMS sqrt((0 + 0.0025 + 0.0001 + 0.0009) / 4) = sqrt(0.000875) = 0.0295804 m.
    # Orientation: θ0 + β0 = 1°, 5°, −2°, −3°: final 3°, RMS sqrt(39 / 4) = 3.1225°.
    ts = trajectory([0.0, 0.3, 0.6, 0.9], [0.0, 0.05, 0.01, 0.03],
                    [0.0, 6.0, -1.0, -2.0], [1.0, -1.0, -1.0, -1.0])
    m = path_metrics(ts, LENGTH)
    assert_allclose(m["final_distance_m"], 0.03, rtol=1e-12)
    assert_allclose(m["final_lateral_m"], 0.03, rtol=1e-12)
    assert_allclose(m["max_distance_m"], 0.05, rtol=1e-12)
    assert_allclose(m["rms_distance_m"], 0.0295804, rtol=1e-6)
    assert_allclose(m["final_orientation_deg"], 3.0, rtol=1e-12)
    assert_allclose(m["rms_orientation_deg"], 3.122499, rtol=1e-6)
    assert_allclose(m["final_distance_pct"], 100 * 0.03 / 1.07, rtol=1e-12)


def test_the_orientation_is_that_of_the_rows_in_which_the_body_moves():
    # At rest at the start (θ0 + β0 = 7°, the β0 of no motion), then θ0 + β0 = 1°, 2°, 3°
    # while the rover drives at 45 mm/s, then the wheels stop at the path's end and its last
    # creep (1 µm/s and 4 µm/s, below the 4.5 mm/s threshold) has a β0 of −50°. A standing
    # rover has no direction of travel: the final orientation is the 3° of the last row that
    # moves, not 50°, and the RMS is over the three moving rows, sqrt((1 + 4 + 9) / 3).
    ts = trajectory([0.0, 0.0, 0.3, 0.6, 0.9, 0.9], np.zeros(6), 0.0,
                    [7.0, 1.0, 2.0, 3.0, -50.0, -50.0])
    ts["vx_mps"] = np.array([0.0, 0.045, 0.045, 0.045, 1e-6, 0.0])
    ts["vy_mps"] = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 4e-6])
    m = path_metrics(ts, LENGTH)
    assert_allclose(m["final_orientation_deg"], 3.0, rtol=1e-12)
    assert_allclose(m["rms_orientation_deg"], math.sqrt(14 / 3), rtol=1e-12)
    # Moving fast downhill (v_y only) counts as moving, whatever its direction: a row at
    # 45 mm/s sideways joins the RMS with its own θ0 + β0.
    sideways = ts | {"vx_mps": np.array([0.0, 0.045, 0.045, 0.0, 1e-6, 0.0]),
                     "vy_mps": np.array([0.0, 0.0, 0.0, 0.045, 0.0, 4e-6])}
    assert_allclose(path_metrics(sideways, LENGTH)["rms_orientation_deg"], math.sqrt(14 / 3),
                    rtol=1e-12)
    # A body that never moves: every row, the last one final.
    ts["vx_mps"] = np.zeros(6)
    ts["vy_mps"] = np.zeros(6)
    m = path_metrics(ts, LENGTH)
    assert_allclose(m["final_orientation_deg"], 50.0, rtol=1e-12)
    assert_allclose(m["rms_orientation_deg"], math.sqrt((49 + 14 + 2 * 2500) / 6), rtol=1e-12)
    # A series without the twist (no way to tell): every row too.
    del ts["vx_mps"], ts["vy_mps"]
    assert_allclose(path_metrics(ts, LENGTH)["rms_orientation_deg"],
                    math.sqrt((49 + 14 + 2 * 2500) / 6), rtol=1e-12)


def test_the_orientation_after_the_start_leaves_out_the_lurch_of_the_first_second():
    # 0.1 s rows. At rest for 0.5 s (heading 1° off), then the body moves at 40 mm/s: the first
    # moving row (t = 0.5 s) lurches at θ0 + β0 = −40°, the next 0.2 s at −10°, then 5° to
    # t = 1.4 s and 2° from 1.5 s; at rest again in the last row (θ0 + β0 = 30°). Over the 15
    # moving rows: sqrt((1600 + 2·100 + 7·25 + 5·4) / 15) = sqrt(1995 / 15) = 11.5326°.
    # From 1 s after the first move (t ≥ 1.5 s, moving: rows 15..19, 2° each): exactly 2°.
    n = 21
    t = 0.1 * np.arange(n)
    speed = np.where((t >= 0.45) & (t < 1.95), 0.04, 0.0)
    x = np.concatenate([[0.0], np.cumsum(speed[1:] * 0.1)])
    o = np.array([1.0] * 5 + [-40.0, -10.0, -10.0] + [5.0] * 7 + [2.0] * 5 + [30.0])
    ts = trajectory(x, np.zeros(n), o, 0.0) | {"t_s": t, "vx_mps": speed, "vy_mps": 0.0 * t}
    m = path_metrics(ts, LENGTH)
    assert_allclose(m["rms_orientation_deg"], math.sqrt(1995 / 15), rtol=1e-12)
    assert_allclose(m["rms_orientation_after_start_deg"], 2.0, rtol=1e-12)
    # A creep below the moving threshold before it is no start (counted from t = 0 instead,
    # rows 10..19 would give sqrt((5·25 + 5·4) / 10) = 3.81°).
    creep = ts | {"vx_mps": np.where(t < 0.45, 0.5 * MIN_WHEEL_GROUND_SPEED_MPS, speed)}
    assert_allclose(path_metrics(creep, LENGTH)["rms_orientation_after_start_deg"], 2.0,
                    rtol=1e-12)
    # A body that never moves has no figure; nor does a series without the time and the twist.
    still = ts | {"vx_mps": np.zeros(n)}
    assert math.isnan(path_metrics(still, LENGTH)["rms_orientation_after_start_deg"])
    plain = path_metrics(trajectory(x, np.zeros(n), o, 0.0), LENGTH)
    assert "rms_orientation_after_start_deg" not in plain


# --- energy proxy Σ_i Σ_k |T_i ω_i| dt (docs/design.md §11) -------------------------------------


def _series(n, torque, omega):
    """Four-wheel torque/rate columns: row 0 is the start (before any step), rows 1..n the steps."""
    ts = {}
    for w in range(1, 5):
        ts[f"torque{w}_Nm"] = np.asarray(torque[w - 1], float) * np.ones(n + 1)
        ts[f"omega{w}_radps"] = np.asarray(omega[w - 1], float) * np.ones(n + 1)
    return ts


def test_energy_of_constant_wheel_power():
    # Torques 1, 2, −1, 0.5 N·m at 2, 1, 3, −2 rad/s: |T ω| = 2 + 2 + 3 + 1 = 8 W on every step
    # (a wheel braking, T ω < 0, still costs energy in this proxy). Ten steps of 0.1 s: 8 J.
    ts = _series(10, [1.0, 2.0, -1.0, 0.5], [2.0, 1.0, 3.0, -2.0])
    # The start row is not a step: a large value there must not count.
    for w in range(1, 5):
        ts[f"torque{w}_Nm"][0] = 100.0
        ts[f"omega{w}_radps"][0] = 100.0
    assert_allclose(_energy(ts, 0.1), 8.0, rtol=1e-12)


def test_energy_of_a_ramp_on_one_wheel():
    # Wheel 3 only: T = 2 N·m while ω rises 0.5, 1.0, 1.5, 2.0 rad/s over four steps of 0.25 s:
    # 2 · 0.25 · (0.5 + 1.0 + 1.5 + 2.0) = 2.5 J.
    ts = _series(4, [0.0, 0.0, 2.0, 0.0], [0.0, 0.0, 0.0, 0.0])
    ts["omega3_radps"] = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    assert_allclose(_energy(ts, 0.25), 2.5, rtol=1e-12)


def estimate_series(n=5):
    """A time series of a perfect estimate (every est_* equal to the truth), wheels rolling."""
    ts = {"x_m": np.linspace(0.0, 0.4, n), "y_m": np.zeros(n), "yaw_rad": np.zeros(n),
          "vx_mps": np.full(n, 0.04), "vy_mps": np.zeros(n), "beta0_rad": np.zeros(n),
          "nees": np.full(n, 6.0)}
    for k in ("x_m", "y_m", "yaw_rad", "beta0_rad"):
        ts[f"est_{k}"] = ts[k].copy()
    for i in (1, 2, 3, 4):
        ts[f"omega{i}_radps"] = np.full(n, 0.9)
        ts[f"wheel_speed{i}_mps"] = np.full(n, 0.04)
        ts[f"slip{i}"] = ts[f"est_slip{i}"] = np.full(n, 0.2)
        ts[f"beta{i}_rad"] = np.full(n, math.radians(-10.0))
        ts[f"est_beta{i}_rad"] = ts[f"beta{i}_rad"].copy()
    return ts


def test_slip_angle_errors_are_taken_modulo_180_degrees():
    # β = atan(v_lat / v_long) is the angle of a line: −89° and +89° are 2° apart.
    d = np.degrees(slip_angle_error(np.radians([89.0, 10.0, -170.0]), np.radians([-89.0, 5.0, 0.0])))
    assert_allclose(d, [-2.0, 5.0, 10.0], atol=1e-9)


def test_slip_angles_are_scored_only_where_the_wheel_travels():
    ts = estimate_series()
    # Wheel 1 digs in on the last two rows: it turns (its slip ratio counts) but its centre
    # stands; its slip angle there (any value: it is undefined) must not be scored.
    ts["wheel_speed1_mps"][3:] = 0.001
    ts["est_beta1_rad"][3:] = math.radians(80.0)
    # Wheel 2 travels slowly but above the threshold: its 3° error on one row counts.
    ts["wheel_speed2_mps"][2] = 2.0 * MIN_WHEEL_GROUND_SPEED_MPS
    ts["est_beta2_rad"][2] += math.radians(3.0)
    m = estimate_metrics(ts)
    # Rows 1..4 of 4 wheels (the first row is the reset): 16 turning, 14 travelling.
    assert m["slip_angle_scored_frac"] == pytest.approx(14 / 16)
    assert m["slip_angle_rmse_deg"] == pytest.approx(math.sqrt(9.0 / 14))
    assert m["slip_ratio_rmse"] == 0.0 and m["beta0_rmse_deg"] == 0.0


def test_the_commanded_toe_is_the_largest_left_right_difference_of_an_axle():
    from experiments.metrics import max_commanded_toe_deg

    d = np.radians
    ts = {"cmd_steer1_rad": d(np.array([0.0, 10.0, 3.0])), "cmd_steer4_rad": d(np.array([0.0, 8.0, 3.0])),
          "cmd_steer2_rad": d(np.array([0.0, -4.0, 5.0])), "cmd_steer3_rad": d(np.array([0.0, -4.0, -1.0]))}
    assert max_commanded_toe_deg(ts) == pytest.approx(6.0, abs=1e-12)  # rear, last sample
    ts["cmd_steer4_rad"] = d(np.array([0.0, 1.0, 3.0]))
    assert max_commanded_toe_deg(ts) == pytest.approx(9.0, abs=1e-12)  # front, second sample
    assert math.isnan(max_commanded_toe_deg({k: v[:0] for k, v in ts.items()}))
