"""Faults against the slip EKF: each sensor broken in turn on a recorded run (replayed)."""

import math

import pytest

from experiments import ekf_faults as ef

RECOVERY_S = 5.0  # the stated recovery time


@pytest.fixture(scope="module")
def rows():
    # A 24 s traverse, faults from 8 s on (dropouts 4 s, imprint blind 10 s, bias step).
    return {r["fault"]: r for r in ef.evaluate(seed=1, seconds=24.0, fault_start_s=8.0)}


def test_every_fault_leaves_the_filter_finite_with_a_positive_definite_covariance(rows):
    assert len(rows) == 9
    for name, r in rows.items():
        assert r["finite"] and r["spd"], name


@pytest.mark.parametrize("fault", ["gyro dropout 4 s", "accel dropout 4 s",
                                   "wheel_encoders dropout 4 s", "steering_encoders dropout 4 s",
                                   "motor_torque dropout 4 s", "imprint blind 10 s",
                                   "gyro bias step +0.3 °/s for 4 s"])
def test_errors_are_back_within_bounds_soon_after_the_fault_ends(rows, fault):
    assert rows[fault]["recovery_s"] <= RECOVERY_S


def test_a_gyro_bias_step_for_good_while_driving_is_not_undone(rows):
    # The wheels alone cannot tell a gyro bias from a slow turn: while driving without an
    # absolute heading the filter does not learn a lasting bias step (at rest it does, see
    # test_ekf.py). Its bias estimate takes up almost none of the step, the heading drifts at
    # nearly the step, and the slip errors, which follow the mis-estimated yaw rate, stay
    # outside their bounds to the end of the record. (When undefined slip angles were still
    # scored, the unfaulted replay's error on a wheel dug in near the end — slip ≈ 1, its
    # centre barely moving — jumped to ~150° and took the bound with it: the faulted replay
    # then looked "recovered" 14.6 s after the step.)
    r = rows["gyro bias step +0.3 °/s for good"]
    assert r["recovery_s"] == math.inf
    assert abs(r["gyro_bias_learned"]) < 0.2
    assert 0.8 * 0.3 < r["heading_drift_degps"] < 1.2 * 0.3


def test_recovery_times_are_measured_against_the_unfaulted_run():
    # A fault that never ends does not recover; one that never mattered recovers at once.
    import numpy as np

    t = np.arange(0, 10, 0.1)
    zero = np.zeros_like(t)
    nominal = ef.Replay(t, zero, zero, zero, True, True)
    b = ef.bounds(nominal)
    late = ef.Replay(t, np.where(t > 6.0, 0.5, 0.0), zero, zero, True, True)
    assert ef.recovery_time(late, 3.0, b) == math.inf
    early = ef.Replay(t, np.where((t > 2.0) & (t < 4.0), 0.5, 0.0), zero, zero, True, True)
    # Back when the 2 s moving RMS has forgotten the bad stretch: 2 s after it ended.
    assert ef.recovery_time(early, 4.0, b) == pytest.approx(2.0, abs=0.15)
    assert ef.recovery_time(nominal, 3.0, b) == 0.0
