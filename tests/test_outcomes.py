"""Runs are classified by stated bounds; the fault campaign's spec runs, a two-run slice of it."""

import math
from pathlib import Path

import pytest

from experiments.batch import run_batch
from experiments.executors import SerialExecutor
from experiments.outcomes import OutcomeBounds, classify
from experiments.report import load_results, write_report
from experiments.sweep import load_sweep
from slipctl.errors import ConfigError

CAMPAIGN = Path(__file__).resolve().parent.parent / "experiments" / "configs" / "fault_campaign.toml"


def m(end, dist=0.05, done=1.0, trigger=""):
    return {"end_reason": end, "max_distance_m": dist, "path_completed": done,
            "supervisor_trigger": trigger}


@pytest.mark.parametrize(("metrics", "expected"), [
    (m("completed"), ("within bounds", "")),
    (m("path_end", done=0.97), ("within bounds", "")),
    (m("path_end", done=0.5), ("stopped safely", "path_end early")),
    (m("slip_check", done=0.2, trigger="slip_high"), ("stopped safely", "slip_high")),
    (m("controller_fault", done=0.2), ("stopped safely", "controller_fault")),
    (m("completed", dist=0.31), ("failed", "distance > 0.3 m")),
    (m("slip_check", dist=0.31, trigger="distance_error"), ("failed", "distance > 0.3 m")),
    (m("traction_lost"), ("failed", "traction_lost")),
    (m("dug_in"), ("failed", "dug_in")),
    (m("stuck"), ("failed", "stuck")),
    (m("tipped"), ("failed", "tipped")),
    (m("left_terrain"), ("failed", "left_terrain")),
    (m("timeout", done=0.6), ("failed", "timeout")),
    ({}, ("failed", "no known end reason (none)")),
    (m("completed", dist=math.nan), ("failed", "distance > 0.3 m")),
])
def test_classification(metrics, expected):
    assert classify(metrics, OutcomeBounds(max_distance_m=0.3)) == expected


def test_bounds_from_a_spec_table():
    assert OutcomeBounds.from_table(True) == OutcomeBounds()
    assert OutcomeBounds.from_table({"max_distance_m": 0.5}).max_distance_m == 0.5
    with pytest.raises(ConfigError, match="unknown key 'report.outcomes.max_dist'"):
        OutcomeBounds.from_table({"max_dist": 0.5})
    with pytest.raises(ConfigError, match="max_distance_m"):
        OutcomeBounds.from_table({"max_distance_m": -1.0})


SENSOR_FAULTS = ("gyro dropout", "accelerometer dropout", "wheel encoder dropout",
                 "steering encoder dropout", "motor torque dropout", "imprint camera dropout",
                 "blind imprint camera", "gyro bias step")
PLANT_FAULTS = ("stuck wheel", "actuator stall", "weaker soil")


def test_the_campaign_runs_every_fault_with_the_estimators_that_read_what_it_breaks():
    spec = load_sweep(CAMPAIGN, [])
    runs = spec.runs()
    axes = dict(spec.axes)
    assert set(axes["controller.kind"]) == {"none", "paper", "nmpc"}
    assert set(axes["controller.supervisor.enabled"]) == {False, True}
    assert len(axes["seed"]) >= 3
    estimators: dict[str, set[str]] = {}
    for r in runs:
        assert r.config["sim"]["plant"] == "realistic"
        estimators.setdefault(r.case, set()).add(r.config["estimator"]["kind"])
        if r.config["estimator"]["kind"] == "ekf":  # as the EKF is evaluated: camera on
            assert r.config["sensors"]["imprint"]["enabled"]
            assert r.config["estimator"]["calibration_s"] > 0
    # The truth estimator reads no sensor and mocap only the pose fix: a sensor fault must meet
    # the EKF, the pose fix's dropout mocap, a fault of the plant both realistic estimators.
    for fault in SENSOR_FAULTS:
        assert estimators[fault] == {"ekf"}, fault
    assert estimators["pose fix dropout"] == {"mocap"}
    for fault in PLANT_FAULTS:
        assert {"mocap", "ekf"} <= estimators[fault], fault
    assert estimators["no fault"] == {"truth", "mocap", "ekf"}
    # Each (fault, estimator) pair is crossed with every controller, supervisor and seed.
    n = len(axes["controller.kind"]) * len(axes["controller.supervisor.enabled"]) * len(
        axes["seed"])
    assert len(runs) == n * sum(len(e) for e in estimators.values())
    assert spec.report["outcomes"]["max_distance_m"] > 0


def test_a_two_run_slice_is_stopped_safely_with_and_fails_without_the_supervisor(tmp_path):
    # The seized wheel under the paper's law, truth fed: without the supervisor the rover stalls
    # and the run ends stuck; with it, the slip check stops the rover first.
    spec = load_sweep(CAMPAIGN, [])
    pick = [r for r in spec.runs() if r.case == "stuck wheel" and r.config["seed"] == 1
            and r.config["controller"]["kind"] == "paper"
            and r.config["estimator"]["kind"] == "truth"]
    assert len(pick) == 2
    result = run_batch(pick, tmp_path, executor=SerialExecutor(), progress=None)
    assert not result.failed
    import json

    (tmp_path / "sweep.json").write_text(json.dumps(spec.describe(), default=str))
    by_sup = {r["config"]["controller"]["supervisor"]["enabled"]: r["metrics"]
              for r in result.records}
    assert classify(by_sup[False]) == ("failed", "stuck")
    assert classify(by_sup[True]) == ("stopped safely", "slip_high")
    report = write_report(tmp_path).read_text()
    assert "## Outcomes: within bounds, stopped safely, failed" in report
    assert "| stuck wheel | slip compensation | on |" in report
    assert (tmp_path / "outcomes.csv").exists()
    assert len(load_results(tmp_path).records) == 2


def test_rows_keep_the_estimator_under_no_control():
    # The supervisor reads the estimate whatever the controller: two no-control runs of one
    # case with different estimators are two rows, each named by its estimator.
    from types import SimpleNamespace

    from experiments.outcomes import outcome_rows

    def rec(kind, end):
        return {"case": "no fault", "metrics": m(end, trigger="slip_invalid"),
                "config": {"controller": {"kind": "none", "supervisor": {"enabled": True}},
                           "estimator": {"kind": kind}, "sim": {"plant": "realistic"},
                           "sensors": {"imprint": {"enabled": True}}}}

    res = SimpleNamespace(ok=[rec("truth", "completed"), rec("ekf", "slip_check")])
    rows = outcome_rows(res, OutcomeBounds())
    assert [(r["estimator"], r["within bounds"], r["stopped safely"]) for r in rows] == [
        ("truth (ideal bound)", 1, 0), ("EKF", 0, 1)]
