"""The safety supervisor: each check trips where the hand-worked timeline says, and nowhere else."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from slipctl.controllers import (
    Controller,
    NoControl,
    SafetySupervisor,
    SlipCompensationController,
    SupervisorLimits,
)
from slipctl.errors import ConfigError
from slipctl.params import PaperGains, RoverParams
from slipctl.path import StraightPath
from slipctl.types import SlipState, StepInfo, VehicleState, WheelCommand

ROVER = RoverParams.ishigami_testbed()  # l = 0.22, d = 0.15, h = 0.12
PATH = StraightPath((0.0, 0.0), 0.0, 5.0)
DT = 0.5


def state(x=1.0, y=0.0, roll=None, pitch=None):
    return VehicleState(x, y, 0.0, 0.045, 0.0, 0.0, roll_rad=roll, pitch_rad=pitch)


def slip(s):
    return SlipState(np.broadcast_to(s, 4), np.zeros(4), 0.0)


INVALID = SlipState(np.zeros(4), np.zeros(4), 0.0, valid=False, reason="no data")


def run(sup, slips):
    """Step at t = 0, 0.5, 1.0, ... with the given slip estimates, the rover moving along the
    path at 2 cm per step; return the (command, StepInfo) pairs."""
    return [sup.step(state(x=1.0 + 0.02 * k), sl, PATH, k * DT) for k, sl in enumerate(slips)]


def first_stop(results):
    return next((k for k, (_, info) in enumerate(results) if info.status == "slip_check"), None)


def paper_sup(**limits):
    # No grace for unusable slip unless a test asks for one: the timelines below count from
    # the first step (the grace has its own tests).
    limits.setdefault("invalid_slip_grace_s", 0.0)
    return SafetySupervisor(SlipCompensationController(ROVER, PaperGains.table1()),
                            SupervisorLimits(**limits))


def test_is_a_controller_with_the_mer_defaults():
    sup = paper_sup()
    assert isinstance(sup, Controller)
    lim = sup.limits
    assert lim.slip_limit == 0.40 and lim.slip_measure == "mean"
    assert SupervisorLimits().invalid_slip_grace_s == 0.0


def test_opportunity_slip_stops_after_the_window_and_stays_stopped():
    # The MER case: 0.445 against 0.40. Above from t = 0; the window of 2 s has passed at
    # t = 2.0, the fifth step (index 4), with a mean of 0.445. Afterwards the slip drops, but
    # the stop is latched.
    sup = paper_sup(slip_window_s=2.0)
    res = run(sup, [slip(0.445)] * 5 + [slip(0.1)] * 3)
    assert [info.status for _, info in res[:4]] == ["ok"] * 4
    assert first_stop(res) == 4
    for cmd, info in res[4:]:
        assert info.status == "slip_check" and info.fallback
        assert_allclose(cmd.omega_radps, 0.0)
        assert info.supervisor.latched and info.supervisor.trigger == "slip_high"
        assert info.supervisor.action == "stop" and info.supervisor.inner_status == ""
        assert "0.445" in info.message and "last 2 s" in info.message
    assert sup.latched and sup.trigger == "slip_high"


def test_resume_is_the_only_way_out():
    sup = paper_sup(slip_window_s=0.0)
    _, info = sup.step(state(), slip(0.5), PATH, 0.0)
    assert info.status == "slip_check"
    _, info = sup.step(state(), slip(0.1), PATH, 0.5)
    assert info.status == "slip_check"
    sup.resume()
    assert not sup.latched
    cmd, info = sup.step(state(), slip(0.1), PATH, 1.0)
    assert info.status == "ok" and info.supervisor.action == "pass"
    assert np.all(cmd.omega_radps > 0)


def test_slip_at_the_limit_is_not_above_it():
    res = run(paper_sup(slip_window_s=0.0), [slip(0.40)] * 6)
    assert first_stop(res) is None
    assert_allclose(res[-1][1].supervisor.slip, 0.40)


def test_the_mean_over_the_window_decides():
    # Noisy estimates that dip below the limit every other step: at t = 2.0 the window holds
    # 0.7, 0.05, 0.7, 0.05, 0.7, mean 0.44 > 0.4.
    res = run(paper_sup(slip_window_s=2.0), [slip(0.7), slip(0.05)] * 4)
    assert first_stop(res) == 4
    assert_allclose(res[4][1].supervisor.slip_window_mean, 0.44, rtol=1e-12)
    # One spike does not stop the rover: 0.1, 0.1, 0.9, 0.1, ... never averages above 0.26.
    res = run(paper_sup(slip_window_s=2.0), [slip(0.1)] * 2 + [slip(0.9)] + [slip(0.1)] * 7)
    assert first_stop(res) is None
    assert_allclose(res[4][1].supervisor.slip_window_mean, 0.26, rtol=1e-12)
    # Before a whole window has passed there is no mean.
    assert math.isnan(res[3][1].supervisor.slip_window_mean)


def test_unusable_estimates_do_not_end_the_time_above_the_limit():
    # High, unusable, high, unusable, high: the window keeps counting through the gaps.
    res = run(paper_sup(slip_window_s=2.0, invalid_slip_window_s=None),
              [slip(0.5), INVALID, slip(0.5), INVALID, slip(0.5)])
    assert first_stop(res) == 4
    assert res[4][1].supervisor.trigger == "slip_high"


def test_mean_or_largest_wheel():
    one_wheel = SlipState([0.9, 0.1, 0.1, 0.1], np.zeros(4), 0.0)  # mean 0.3, max 0.9
    assert first_stop(run(paper_sup(slip_window_s=0.0), [one_wheel] * 3)) is None
    res = run(paper_sup(slip_window_s=0.0, slip_measure="max"), [one_wheel])
    assert first_stop(res) == 0
    assert_allclose(res[0][1].supervisor.slip, 0.9)


def test_unusable_slip_for_too_long_stops():
    # The paper's law runs on zero slip (degraded) meanwhile; at t = 2.0 the window is full.
    res = run(paper_sup(invalid_slip_window_s=2.0), [INVALID] * 6)
    assert [info.status for _, info in res[:4]] == ["degraded"] * 4
    assert first_stop(res) == 4
    assert res[4][1].supervisor.trigger == "slip_invalid"
    assert_allclose(res[3][1].supervisor.slip_invalid_s, 1.5)


def test_unusable_slip_in_the_first_seconds_of_driving_is_forgiven():
    # Grace 1.0 s, window 2.0 s, steps of 0.5 s. Driving (the previous command turned the
    # wheels) from index 1: 0.5, 1.0 s of driving are the grace, so time unusable counts from
    # index 3 (0.5, 1.0, 1.5 s) and reaches the window at index 6, two steps later than
    # without the grace.
    res = run(paper_sup(invalid_slip_window_s=2.0, invalid_slip_grace_s=1.0), [INVALID] * 8)
    assert [round(info.supervisor.slip_invalid_s, 9) for _, info in res[:6]] == [
        0.0, 0.0, 0.0, 0.5, 1.0, 1.5]
    assert first_stop(res) == 6
    assert res[6][1].supervisor.trigger == "slip_invalid"


def test_the_grace_starts_again_after_a_resume():
    sup = paper_sup(invalid_slip_window_s=1.0, invalid_slip_grace_s=1.0)
    res = run(sup, [INVALID] * 6)
    stop = first_stop(res)
    assert stop == 4  # 1.0 s of grace, then 1.0 s counted
    sup.resume()
    again = [sup.step(state(x=2.0 + 0.02 * k), INVALID, PATH, 10.0 + k * DT) for k in range(6)]
    assert first_stop(again) == 4


def test_the_grace_does_not_hold_back_the_other_checks():
    # Far from the path with unknown slip at the start: the distance check stops at once.
    sup = paper_sup(invalid_slip_grace_s=100.0, max_distance_error_m=0.2)
    _, info = sup.step(state(y=0.5), INVALID, PATH, 0.0)
    assert info.status == "slip_check" and info.supervisor.trigger == "distance_error"


def test_a_negative_grace_is_refused():
    with pytest.raises(ConfigError, match="invalid_slip_grace_s"):
        SupervisorLimits(invalid_slip_grace_s=-1.0)


def test_a_usable_estimate_ends_the_time_unusable():
    res = run(paper_sup(invalid_slip_window_s=2.0), [INVALID] * 4 + [slip(0.1)] + [INVALID] * 4)
    assert first_stop(res) is None
    assert_allclose(res[-1][1].supervisor.slip_invalid_s, 1.5)


def test_standing_still_does_not_count_as_time_unusable():
    # A controller that commands no wheel rate: slip is undefined and the estimator says so
    # for 3 s; nothing counts. The same with the wheels driven stops at t = 2.0 (index 4).
    still = SafetySupervisor(NoControl(ROVER, omega_radps=0.0),
                             SupervisorLimits(invalid_slip_window_s=2.0, invalid_slip_grace_s=0.0,
                                              stall_window_s=None))
    res = run(still, [INVALID] * 7)
    assert first_stop(res) is None
    assert_allclose(res[-1][1].supervisor.slip_invalid_s, 0.0)
    driven = SafetySupervisor(NoControl(ROVER, omega_radps=0.9),
                              SupervisorLimits(invalid_slip_window_s=2.0, invalid_slip_grace_s=0.0,
                                              stall_window_s=None))
    res = run(driven, [INVALID] * 7)
    assert first_stop(res) == 4
    assert res[4][1].supervisor.trigger == "slip_invalid"


def test_standing_still_after_driving_does_not_count_as_time_unusable():
    # 2 s of driving with usable slip (the start's grace long past), then the rover waits at
    # the end of the path (no wheel turned) while the estimator reports no slip for 4 s, twice
    # the window: nothing counts and nothing stops.
    sup = SafetySupervisor(NoControl(ROVER, omega_radps=0.9),
                           SupervisorLimits(invalid_slip_window_s=2.0, invalid_slip_grace_s=0.0,
                                            stall_window_s=None))
    res = [sup.step(state(x=1.0 + 0.02 * k), slip(0.1), PATH, k * DT) for k in range(4)]
    res += [sup.step(state(x=5.5), INVALID, PATH, k * DT) for k in range(4, 13)]
    assert [info.status for _, info in res] == ["ok"] * 4 + ["path_end"] * 9
    assert [info.supervisor.slip_invalid_s for _, info in res] == [0.0] * 13


@pytest.mark.parametrize("bad", [
    SlipState(np.full(4, math.nan), np.zeros(4), 0.0),
    SlipState(np.zeros(4), np.full(4, 3.0), 0.0),   # outside the slip-angle domain
    SlipState(np.full(4, 1.5), np.zeros(4), 0.0),   # outside the slip-ratio domain
    None,
])
def test_every_kind_of_unusable_slip_counts(bad):
    res = run(paper_sup(invalid_slip_window_s=1.0), [bad] * 3)
    assert first_stop(res) == 2


def test_distance_error_beyond_the_bound_stops_at_once():
    sup = paper_sup(max_distance_error_m=0.2)
    _, info = sup.step(state(y=0.19), slip(0.1), PATH, 0.0)
    assert info.status == "ok"
    assert_allclose(info.supervisor.distance_error_m, 0.19)
    cmd, info = sup.step(state(y=-0.21), slip(0.1), PATH, 0.5)
    assert info.status == "slip_check" and info.supervisor.trigger == "distance_error"
    assert_allclose(cmd.omega_radps, 0.0)


def test_a_distance_error_equal_to_the_bound_does_not_stop():
    sup = paper_sup(max_distance_error_m=0.25)
    for k, y in enumerate((0.25, -0.25)):
        _, info = sup.step(state(y=y), slip(0.1), PATH, k * DT)
        assert info.supervisor.distance_error_m == 0.25
        assert info.status == "ok"


def test_tipping_margin_from_the_geometry():
    # Side tipping angle atan(d/h) = atan(0.15/0.12) = 51.34°; nose atan(l/h) = 61.39°.
    roll_tip, pitch_tip = math.atan2(0.15, 0.12), math.atan2(0.22, 0.12)
    sup = paper_sup(tip_margin_rad=math.radians(10.0))
    _, info = sup.step(state(roll=roll_tip - math.radians(11.0), pitch=0.0), slip(0.1), PATH, 0.0)
    assert info.status == "ok"
    assert_allclose(info.supervisor.tip_margin_rad, math.radians(11.0), rtol=1e-12)
    _, info = sup.step(state(roll=-(roll_tip - math.radians(9.0)), pitch=0.0), slip(0.1),
                       PATH, 0.5)
    assert info.status == "slip_check" and info.supervisor.trigger == "tipping"
    sup = paper_sup(tip_margin_rad=math.radians(10.0))
    _, info = sup.step(state(roll=0.0, pitch=pitch_tip - math.radians(9.0)), slip(0.1), PATH, 0.0)
    assert info.supervisor.trigger == "tipping"


def test_without_attitude_the_tipping_check_cannot_act():
    sup = paper_sup()
    _, info = sup.step(state(roll=None, pitch=None), slip(0.1), PATH, 0.0)
    assert info.status == "ok" and math.isnan(info.supervisor.tip_margin_rad)
    _, info = sup.step(state(roll=math.nan, pitch=0.0), slip(0.1), PATH, 0.5)
    assert info.status == "ok" and math.isnan(info.supervisor.tip_margin_rad)


def test_switched_off_checks_never_trip():
    sup = paper_sup(slip_limit=None, invalid_slip_window_s=None, max_distance_error_m=None,
                    tip_margin_rad=None, stall_window_s=None)
    for k, sl in enumerate([slip(0.9), INVALID] * 5):
        _, info = sup.step(state(y=3.0, roll=1.2, pitch=0.0), sl, PATH, k * DT)
        assert info.status != "slip_check"


def test_driving_without_moving_stops_after_the_window():
    # Moving 1.9 cm in each 3 s (< 2 cm) while the wheels turn: at t = 3.0 (index 6) the window
    # has passed. 2.1 cm per 3 s goes on (the check against the commanded travel switched off).
    sup = paper_sup(stall_window_s=3.0, stall_distance_m=0.02, stall_fraction=0.0)
    infos = [sup.step(state(x=1.0 + 0.019 * k / 6), slip(0.1), PATH, k * DT)[1] for k in range(9)]
    assert [i.status for i in infos[:6]] == ["ok"] * 6
    assert infos[6].status == "slip_check" and infos[6].supervisor.trigger == "stalled"
    assert_allclose(infos[6].supervisor.moved_m, 0.019, rtol=1e-9)
    sup = paper_sup(stall_window_s=3.0, stall_distance_m=0.02, stall_fraction=0.0)
    infos = [sup.step(state(x=1.0 + 0.021 * k / 6), slip(0.1), PATH, k * DT)[1] for k in range(9)]
    assert all(i.status == "ok" for i in infos)


def test_standing_still_on_command_is_not_a_stall():
    # The wrapped controller stops at the end of the path: no driving, no stall.
    sup = SafetySupervisor(NoControl(ROVER), SupervisorLimits(stall_window_s=1.0))
    for k in range(8):
        _, info = sup.step(state(x=5.5), slip(0.1), PATH, k * DT)
        assert info.status == "path_end"


@pytest.mark.parametrize(("per_step_m", "stops"), [(0.009, True), (0.010, False)])
def test_moving_less_than_a_fraction_of_the_commanded_travel_stops(per_step_m, stops):
    # Wheels commanded at 0.9 rad/s: each 0.5 s step commands r_s · 0.9 · 0.5 of travel, 3 s
    # (six steps) six times that. With stall_fraction = 0.4 the bound over the window is
    # 0.4 · 6 · 0.45 r_s = 1.08 r_s = 5.67 cm for r_s = 5.25 cm, against 5.4 cm moved (0.9 cm a
    # step: stop at t = 3.0, index 6) or 6.0 cm (1.0 cm a step: goes on).
    r_s = ROVER.wheel.shearing_radius_m
    assert_allclose(r_s, 0.0525)
    sup = SafetySupervisor(NoControl(ROVER, omega_radps=0.9),
                           SupervisorLimits(stall_window_s=3.0, stall_fraction=0.4,
                                            slip_limit=None, invalid_slip_window_s=None))
    infos = [sup.step(state(x=1.0 + per_step_m * k), slip(0.1), PATH, k * DT)[1]
             for k in range(9)]
    assert [i.status for i in infos[:6]] == ["ok"] * 6
    assert_allclose(infos[6].supervisor.commanded_m, 6 * 0.45 * r_s, rtol=1e-9)
    assert_allclose(infos[6].supervisor.moved_m, 6 * per_step_m, rtol=1e-9)
    if stops:
        assert infos[6].status == "slip_check" and infos[6].supervisor.trigger == "stalled"
        assert "commanded" in infos[6].message
    else:
        assert all(i.status == "ok" for i in infos)


class _Fixed:
    """A controller that always commands the same wheel rates, wheels straight."""

    def __init__(self, omega):
        self.rover = ROVER
        self.omega = np.asarray(omega, dtype=float)

    def reset(self):
        pass

    def step(self, state, slip, path, t_s):
        return WheelCommand(np.zeros(4), self.omega.copy()), StepInfo("ok", False, 0.0)


def test_the_commanded_travel_is_taken_at_the_mean_wheel_rate():
    # Two wheels at 0.9 rad/s and two at rest: mean |ω| = 0.45 rad/s, so 3 s of driving command
    # r_s · 0.45 · 3 = 0.0525 · 1.35 = 0.070875 m, and 0.4 of it is 2.835 cm. Moving 0.7 cm a
    # step (4.2 cm in the window) goes on; against the fastest wheel (5.67 cm) it would stop.
    sup = SafetySupervisor(_Fixed([0.9, 0.9, 0.0, 0.0]),
                           SupervisorLimits(stall_window_s=3.0, stall_fraction=0.4,
                                            slip_limit=None, invalid_slip_window_s=None))
    infos = [sup.step(state(x=1.0 + 0.007 * k), slip(0.1), PATH, k * DT)[1] for k in range(9)]
    assert_allclose(infos[6].supervisor.commanded_m, 0.070875, rtol=1e-9)
    assert_allclose(infos[6].supervisor.moved_m, 0.042, rtol=1e-9)
    assert all(i.status == "ok" for i in infos)


def test_stop_holds_the_last_steering():
    sup = paper_sup(max_distance_error_m=0.2)
    first, _ = sup.step(state(y=0.1), slip(0.1), PATH, 0.0)
    assert np.any(first.steer_rad != 0.0)
    cmd, info = sup.step(state(y=0.5), slip(0.1), PATH, 0.5)
    assert info.status == "slip_check"
    assert_allclose(cmd.steer_rad, first.steer_rad)
    assert_allclose(cmd.omega_radps, 0.0)


def test_time_going_back_adds_nothing():
    # 5.0, 5.5, then back: the supervisor's clock stays at 5.5, half of the 1 s window.
    sup = paper_sup(slip_window_s=1.0, invalid_slip_window_s=1.0)
    for t in (5.0, 5.5, 4.0, 4.2, 4.4):
        _, info = sup.step(state(), slip(0.5), PATH, t)
    assert info.status == "ok" and math.isnan(info.supervisor.slip_window_mean)
    sup.reset()
    for t in (5.0, 5.5, 4.0, 4.2, 4.4):
        _, info = sup.step(state(), INVALID, PATH, t)
    assert info.status == "degraded"
    assert_allclose(info.supervisor.slip_invalid_s, 0.5)


def test_bad_state_is_invalid_input_and_not_latched():
    sup = paper_sup()
    for bad_state, t in ((None, 0.0), (state(x=math.nan), 0.0), (state(), math.inf)):
        cmd, info = sup.step(bad_state, slip(0.1), PATH, t)
        assert info.status == "invalid_input" and info.fallback
        assert_allclose(cmd.omega_radps, 0.0)
    assert not sup.latched
    _, info = sup.step(state(), slip(0.1), PATH, 1.0)
    assert info.status == "ok"


class _Broken:
    """A controller that fails in a chosen way."""

    def __init__(self, how):
        self.rover = ROVER
        self.how = how
        self.resets = 0

    def reset(self):
        self.resets += 1

    def step(self, state, slip, path, t_s):
        if self.how == "raise":
            raise RuntimeError("boom")
        if self.how == "nan":
            return WheelCommand(np.zeros(4), np.full(4, math.nan)), StepInfo("ok", False, 0.0)
        if self.how == "garbage":
            return None
        # Beyond the test bed's limits (±90°, 3 rad/s).
        return WheelCommand(np.full(4, 2.0), np.full(4, 5.0)), StepInfo("ok", False, 0.0)


@pytest.mark.parametrize("how", ["raise", "nan", "garbage"])
def test_a_failing_controller_is_stopped_and_latched(how):
    sup = SafetySupervisor(_Broken(how))
    cmd, info = sup.step(state(), slip(0.1), PATH, 0.0)
    assert info.status == "controller_fault" and info.fallback
    assert info.supervisor.trigger == "controller_fault" and sup.latched
    assert_allclose(cmd.omega_radps, 0.0)
    assert cmd.is_finite()


def test_commands_beyond_the_limits_are_clamped():
    sup = SafetySupervisor(_Broken("over"))
    cmd, info = sup.step(state(), slip(0.1), PATH, 0.0)
    assert info.status == "ok" and info.supervisor.clamped
    assert_allclose(cmd.steer_rad, ROVER.steer_limit_rad)
    assert_allclose(cmd.omega_radps, ROVER.omega_limit_radps)
    assert "clamped" in info.message


def test_resume_and_reset_reset_the_wrapped_controller():
    inner = _Broken("over")
    sup = SafetySupervisor(inner)
    n = inner.resets
    sup.resume()
    sup.reset()
    assert inner.resets == n + 2


def test_the_inner_status_passes_through():
    sup = SafetySupervisor(NoControl(ROVER))
    _, info = sup.step(state(x=5.5), slip(0.1), PATH, 0.0)
    assert info.status == "path_end" and info.supervisor.inner_status == "path_end"


def test_caller_errors_at_construction():
    with pytest.raises(ConfigError, match="must be a Controller"):
        SafetySupervisor(object())
    with pytest.raises(ConfigError, match="SupervisorLimits"):
        SafetySupervisor(NoControl(ROVER), limits={"slip_limit": 0.4})
    with pytest.raises(ConfigError, match="pass rover="):
        SafetySupervisor(type("C", (), {"step": lambda *a: None, "reset": lambda s: None})())
    with pytest.raises(ConfigError, match=r"SupervisorLimits.slip_limit = 1.5 is out of range"):
        SupervisorLimits(slip_limit=1.5)
    with pytest.raises(ConfigError, match="SupervisorLimits.slip_window_s"):
        SupervisorLimits(slip_window_s=-1.0)
    with pytest.raises(ConfigError, match="slip_measure"):
        SupervisorLimits(slip_measure="median")
    with pytest.raises(ConfigError, match="tip_margin_rad"):
        SupervisorLimits(tip_margin_rad=math.pi)
