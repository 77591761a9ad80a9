"""Runs end honestly: each end reason fires where the hand-worked timeline says."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from experiments.config import expand
from experiments.episode import run_episode
from experiments.episode_end import EndCriteria, EpisodeEnd, terrain_extent
from sim.terrain import HeightMapTerrain, PatchedTerrain, PlaneTerrain
from slipctl.errors import ConfigError
from slipctl.types import StepInfo, SupervisorReport, WheelCommand

DT = 0.1
DRIVE = WheelCommand(np.zeros(4), np.full(4, 0.9))
STOP = WheelCommand.stop()


def truth(t, x=0.0, y=0.0, lost=False, tipped=False, slip=0.1):
    return SimpleNamespace(t_s=t, x_m=x, y_m=y, traction_lost=lost, tipped=tipped,
                           slip_ratio=np.full(4, slip))


def watcher(**criteria):
    criteria = {"traction_lost_window_s": 2.0, "dig_in_window_s": 2.0, **criteria}
    end = EpisodeEnd(EndCriteria(**criteria), path_length_m=1.0, extent_m=(-1.0, 2.0, -1.0, 1.0))
    end.start(truth(0.0))
    return end


def first_end(end, samples, command=DRIVE):
    """Step through (t, truth kwargs, progress); return (index, reason) of the first end."""
    for k, (t, kw, progress) in enumerate(samples):
        reason = end.step(truth(t, **kw), progress, command)
        if reason:
            return k, reason
    return None, ""


def times(n):
    return [round(DT * (k + 1), 10) for k in range(n)]


def test_traction_lost_for_the_window_ends_the_run():
    # Lost from the first step on: 20 steps of 0.1 s make the 2 s window (t = 2.0, index 19).
    k, reason = first_end(watcher(), [(t, {"x": t * 0.01, "lost": True}, 0.0) for t in times(40)])
    assert (k, reason) == (19, "traction_lost")


def test_a_step_with_traction_restarts_the_window():
    lost = [True] * 15 + [False] + [True] * 30
    samples = [(t, {"x": t * 0.01, "lost": lo}, 0.0) for t, lo in zip(times(46), lost, strict=True)]
    end = watcher()
    k, reason = first_end(end, samples)
    assert (k, reason) == (35, "traction_lost")  # 16 + 20 steps
    assert end.metrics()["traction_lost_longest_s"] == pytest.approx(2.0)


def test_slip_above_the_dig_in_limit_for_the_window_ends_the_run():
    # Mean slip 0.65 > 0.6 from the first step: 20 steps make 2 s. Exactly 0.6 is not above.
    k, reason = first_end(watcher(), [(t, {"x": t * 0.01, "slip": 0.65}, 0.0) for t in times(40)])
    assert (k, reason) == (19, "dug_in")
    assert first_end(watcher(), [(t, {"x": t * 0.01, "slip": 0.6}, 0.0)
                                 for t in times(40)]) == (None, "")


def test_the_defaults():
    c = EndCriteria()
    assert (c.traction_lost_window_s, c.dig_in_slip, c.dig_in_window_s) == (5.0, 0.6, 5.0)
    assert (c.stuck_window_s, c.stuck_distance_m, c.stop_settle_s) == (5.0, 0.01, 1.0)


def test_tipping_ends_at_once_and_before_anything_else():
    k, reason = first_end(watcher(), [(0.1, {"lost": True, "tipped": True}, 5.0)])
    assert (k, reason) == (0, "tipped")


@pytest.mark.parametrize(("x", "y"), [(2.01, 0.0), (-1.01, 0.0), (0.5, 1.2), (0.5, -1.01)])
def test_leaving_the_terrain(x, y):
    k, reason = first_end(watcher(), [(0.1, {"x": 0.0}, 0.0), (0.2, {"x": x, "y": y}, 0.0)])
    assert (k, reason) == (1, "left_terrain")


def test_stuck_after_the_window_of_driving_without_moving():
    # 9 mm in 5 s while driving: stuck at t = 5.0 (index 49). 11 mm: not stuck.
    slow = [(t, {"x": 0.009 * t / 5.0}, 0.0) for t in times(60)]
    assert first_end(watcher(), slow) == (49, "stuck")
    moving = [(t, {"x": 0.011 * t / 5.0}, 0.0) for t in times(60)]
    assert first_end(watcher(), moving) == (None, "")


def test_standing_still_when_told_to_stop_is_not_stuck():
    assert first_end(watcher(), [(t, {}, 0.0) for t in times(80)], STOP) == (None, "")


def test_completed_when_the_true_progress_reaches_the_end():
    assert first_end(watcher(), [(0.1, {}, 0.99), (0.2, {}, 1.0)]) == (1, "completed")


def test_a_final_stop_ends_the_run_after_it_has_settled():
    end = watcher(stop_settle_s=1.0)
    end.control(StepInfo("path_end", False, 0.0), 3.0)
    samples = [(3.0 + t, {"x": 0.5}, 0.9) for t in times(15)]
    assert first_end(end, samples, STOP) == (9, "path_end")  # t = 4.0


def test_a_path_end_that_the_controller_takes_back_does_not_end_the_run():
    end = watcher(stop_settle_s=1.0)
    end.control(StepInfo("path_end", False, 0.0), 3.0)
    end.step(truth(3.1, x=0.5), 0.9, STOP)
    end.control(StepInfo("ok", False, 0.0), 3.5)
    assert first_end(end, [(3.5 + t, {"x": 0.5 + 0.05 * t}, 0.9) for t in times(20)]) == (None, "")


def test_a_supervisor_stop_ends_with_its_trigger_and_the_statuses_are_counted():
    end = watcher(stop_settle_s=0.5)
    report = SupervisorReport(action="stop", latched=True, trigger="slip_high", reason="",
                              inner_status="", slip=0.5, slip_window_mean=0.5, slip_invalid_s=0.0,
                              distance_error_m=0.0, tip_margin_rad=1.0)
    for _ in range(3):
        end.control(StepInfo("ok", False, 0.0), 0.0)
    end.control(StepInfo("degraded", False, 0.0), 0.5)
    end.control(StepInfo("slip_check", True, 0.0, "", report), 1.0)
    assert first_end(end, [(1.0 + t, {}, 0.2) for t in times(10)], STOP) == (4, "slip_check")
    m = end.metrics()
    assert m["end_reason"] == "slip_check" and m["supervisor_trigger"] == "slip_high"
    assert (m["status_ok"], m["status_degraded"], m["status_slip_check"]) == (3, 1, 1)
    assert m["status_path_end"] == 0 and m["control_steps"] == 5


def test_time_running_out():
    end = watcher()
    assert end.timeout() == "timeout" and end.metrics()["end_reason"] == "timeout"


def test_extent_of_the_terrain():
    plane = PlaneTerrain(slope_rad=0.1, downhill_rad=0.0)
    assert terrain_extent(plane) is None
    assert terrain_extent(plane, [0, 1, 2, 3]) == (0.0, 1.0, 2.0, 3.0)
    hm = HeightMapTerrain.from_plane(0.1, 0.0, (0.0, 1.0, -0.5, 0.5), 0.1)
    assert terrain_extent(PatchedTerrain(base=hm), [0, 9, 0, 9]) == pytest.approx(hm.extent_m)


def test_criteria_are_validated():
    with pytest.raises(ConfigError, match="EndCriteria.stuck_distance_m"):
        EndCriteria(stuck_distance_m=0.0)
    with pytest.raises(ConfigError, match="EndCriteria.traction_lost_window_s"):
        EndCriteria(traction_lost_window_s=-1.0)


# --- whole runs ------------------------------------------------------------------------------


def _run(**over):
    cfg = {"duration_s": 30.0, "seed": 1, "terrain": {"slope_deg": 45.0},
           "controller": {"kind": "none"}}
    for k, v in over.items():
        cfg[k] = {**cfg.get(k, {}), **v}
    (spec,) = expand(cfg)
    return run_episode(spec.config).metrics


def test_a_45_degree_slope_is_no_longer_a_completed_run():
    # No control on 45°: the rover slides from the first step and never finds an equilibrium.
    m = _run()
    assert m["end_reason"] == "traction_lost"
    assert m["duration_s"] == pytest.approx(5.0)
    assert m["path_completed"] < 0.5 and m["traction_lost_fraction"] == 1.0


def test_the_supervisor_stops_the_rover_before_it_slides():
    # 45° is 6.3° from the test bed's static tipping angle (51.3°), inside the 10° margin.
    m = _run(controller={"supervisor": {"enabled": True}})
    assert m["end_reason"] == "slip_check" and m["supervisor_trigger"] == "tipping"
    assert m["status_slip_check"] >= 1 and m["status_ok"] == 0
    assert m["max_distance_m"] < 0.01 and math.isclose(m["duration_s"], 1.0)


def test_supervisor_config_keys():
    (spec,) = expand({"controller": {"supervisor": {"enabled": True, "slip_limit": False,
                                                    "tip_margin_deg": 5.0,
                                                    "invalid_slip_grace_s": 3.0}}})
    from experiments.scenario import build_run

    c = build_run(spec.config).controller
    assert c.limits.slip_limit is None
    assert c.limits.tip_margin_rad == pytest.approx(math.radians(5.0))
    assert c.limits.invalid_slip_grace_s == 3.0
    with pytest.raises(ConfigError, match="controller.supervisor.invalid_slip_grace_s"):
        expand({"controller": {"supervisor": {"invalid_slip_grace_s": -1.0}}})
    with pytest.raises(ConfigError, match="controller.supervisor.slip_limit"):
        expand({"controller": {"supervisor": {"slip_limit": 1.5}}})
    with pytest.raises(ConfigError, match="give a number, or false"):
        build_run(expand({"controller": {"supervisor": {"enabled": True,
                                                        "max_distance_error_m": True}}})[0].config)


def test_the_edge_of_the_terrain_is_still_on_it():
    samples = [(0.1, {"x": 2.0}, 0.0), (0.2, {"x": -1.0, "y": 1.0}, 0.0),
               (0.3, {"x": 0.5, "y": -1.0}, 0.0)]
    assert first_end(watcher(), samples) == (None, "")


def test_slip_below_the_limit_restarts_the_dig_in_window():
    slip = [0.65] * 15 + [0.1] + [0.65] * 30
    samples = [(t, {"x": t * 0.01, "slip": s}, 0.0) for t, s in zip(times(46), slip, strict=True)]
    assert first_end(watcher(), samples) == (35, "dug_in")  # 16 + 20 steps


def test_the_longest_stretches_outlast_shorter_later_ones():
    # 1.5 s of lost traction and of slip above the limit, a step of neither, then 0.3 s again.
    bad = [True] * 15 + [False] + [True] * 3
    end = watcher()
    samples = [(t, {"x": t * 0.01, "lost": b, "slip": 0.65 if b else 0.1}, 0.0)
               for t, b in zip(times(19), bad, strict=True)]
    assert first_end(end, samples) == (None, "")
    m = end.metrics()
    assert m["traction_lost_longest_s"] == pytest.approx(1.5)
    assert m["dig_in_longest_s"] == pytest.approx(1.5)


def test_moving_exactly_the_stuck_distance_is_not_stuck():
    # 10 mm in the 5 s window, the limit itself: the rover is moving, if barely.
    samples = [(t, {"x": 0.01 * t / 5.0}, 0.0) for t in times(50)]
    assert samples[-1][0] == 5.0 and samples[-1][1]["x"] == 0.01
    assert first_end(watcher(), samples) == (None, "")


def test_a_stop_restarts_the_stuck_window():
    # Driving without moving for 3 s, told to stop for 1 s, then driving again: the window of
    # commanded driving starts anew at t = 4.0, so the rover is stuck at t = 9.0, not 5.0.
    end = watcher()
    reasons = [end.step(truth(t), 0.0, STOP if 3.0 < t <= 4.0 + 1e-9 else DRIVE)
               for t in times(100)]
    k = next(i for i, r in enumerate(reasons) if r)
    assert (k, reasons[k]) == (89, "stuck")


def test_on_uneven_steps_the_stuck_window_reaches_back_to_the_sample_before_it():
    # Steps of 0.3 s: no sample lies exactly 5 s back. At t = 5.1 the latest sample at or
    # before t − 5 = 0.1 is the start (t = 0): 5.1 s of driving without moving, stuck.
    samples = [(round(0.3 * (k + 1), 10), {}, 0.0) for k in range(30)]
    assert first_end(watcher(), samples) == (16, "stuck")
    assert samples[16][0] == 5.1


def test_a_report_without_a_trigger_keeps_the_trigger_seen_before():
    end = watcher()
    report = SupervisorReport(action="stop", latched=True, trigger="slip_high", reason="",
                              inner_status="", slip=0.5, slip_window_mean=0.5, slip_invalid_s=0.0,
                              distance_error_m=0.0, tip_margin_rad=1.0)
    quiet = SupervisorReport(action="pass", latched=False, trigger="", reason="",
                             inner_status="", slip=0.1, slip_window_mean=0.1, slip_invalid_s=0.0,
                             distance_error_m=0.0, tip_margin_rad=1.0)
    end.control(StepInfo("slip_check", True, 0.0, "", report), 0.0)
    end.control(StepInfo("ok", False, 0.0, "", quiet), 0.1)
    assert end.metrics()["supervisor_trigger"] == "slip_high"


def test_unknown_statuses_are_counted_among_the_control_steps():
    end = watcher()
    end.control(StepInfo("ok", False, 0.0), 0.0)
    for t in (0.1, 0.2):
        end.control(StepInfo("made_up", False, 0.0), t)
    m = end.metrics()
    assert (m["control_steps"], m["status_ok"], m["status_unknown"]) == (3.0, 1.0, 2.0)
