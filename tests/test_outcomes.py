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


def test_a_path_end_at_exactly_the_required_fraction_is_within_bounds():
    bounds = OutcomeBounds(min_path_completed=0.75)
    assert classify(m("path_end", done=0.75), bounds) == ("within bounds", "")
    assert classify(m("path_end", done=0.74), bounds) == ("stopped safely", "path_end early")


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
    from experiments.outcomes import outcome_rows
    from experiments.report import Results

    def rec(kind, end):
        return {"case": "no fault", "status": "ok", "metrics": m(end, trigger="slip_invalid"),
                "config": {"controller": {"kind": "none", "supervisor": {"enabled": True}},
                           "estimator": {"kind": kind}, "sim": {"plant": "realistic"},
                           "sensors": {"imprint": {"enabled": True}}}}

    res = Results(Path("."), [rec("truth", "completed"), rec("ekf", "slip_check")],
                  ["estimator.kind"], {})
    rows = outcome_rows(res, OutcomeBounds())
    assert [(r["estimator"], r["within bounds"], r["stopped safely"]) for r in rows] == [
        ("truth (ideal bound)", 1, 0), ("EKF", 0, 1)]


# --- rows keep configurations apart ------------------------------------------------------------


def run(end="completed", *, seed=1, dt_s=0.1, k1=20.0, supervisor=False):
    """A finished run of the paper's law, truth fed, with the metrics of its end."""
    from experiments.config import expand

    (spec,) = expand({"seed": seed, "sim": {"dt_s": dt_s},
                      "controller": {"kind": "paper", "gains": {"k1": k1},
                                     "supervisor": {"enabled": supervisor}},
                      "estimator": {"kind": "truth"}})
    return {"run_id": f"{seed}-{dt_s}-{k1}-{supervisor}", "status": "ok", "case": "",
            "config": spec.config,
            "metrics": {**m(end, trigger="slip_high" if end == "slip_check" else ""),
                        "status_ok": 10}}


def results(tmp_path, records, varying, outcomes=True):
    from experiments.report import Results

    return Results(tmp_path, records, list(varying), {"report": {"outcomes": outcomes}})


def test_runs_of_two_steps_are_two_rows_and_their_seeds_one(tmp_path):
    # Two steps × two seeds × supervisor off and on: a row per step and supervisor, each
    # counting its two seeds; the step is a column, the supervisor already has one.
    from experiments.outcomes import outcome_rows

    recs = [run("completed" if dt == 0.05 else "timeout", seed=seed, dt_s=dt, supervisor=sup)
            for sup in (False, True) for dt in (0.05, 0.1) for seed in (1, 2)]
    rows = outcome_rows(results(tmp_path, recs,
                                ["controller.supervisor.enabled", "sim.dt_s", "seed"]),
                        OutcomeBounds())
    assert [r["runs"] for r in rows] == [2, 2, 2, 2]
    assert [(r["supervisor"], r["sim.dt_s"], r["runs"], r["within bounds"], r["failed"])
            for r in rows] == [("off", "0.05", 2, 2, 0), ("off", "0.1", 2, 0, 2),
                               ("on", "0.05", 2, 2, 0), ("on", "0.1", 2, 0, 2)]
    assert "controller.supervisor.enabled" not in rows[0] and "seed" not in rows[0]


def test_runs_of_two_gains_are_two_rows_of_the_classification(tmp_path):
    from experiments.outcomes import outcome_markdown, outcome_rows

    recs = [run("completed", seed=1, k1=20.0), run("completed", seed=2, k1=20.0),
            run("tipped", seed=1, k1=2000.0), run("slip_check", seed=2, k1=2000.0)]
    rows = outcome_rows(results(tmp_path, recs, ["controller.gains.k1", "seed"]),
                        OutcomeBounds())
    assert [r["runs"] for r in rows] == [2, 2]
    assert [(r["controller.gains.k1"], r["runs"], r["within bounds"], r["stopped safely"],
             r["failed"], r["failed because"]) for r in rows] == [
        ("20", 2, 2, 0, 0, ""), ("2000", 2, 0, 1, 1, "tipped 1")]
    md = outcome_markdown(rows, ["controller.gains.k1"]).splitlines()
    assert md[0].startswith("| case | controller | supervisor | estimator | plant | k1 [rad/m²] "
                            "| runs |")
    assert "| 20 | 2 | 2 | 0 | 0 |" in md[2] and "| 2000 | 2 | 0 | 1 | 1 |" in md[3]


def test_how_the_runs_ended_keeps_two_steps_apart(tmp_path):
    from experiments.outcomes import end_reasons_markdown

    recs = [run("completed", seed=s, dt_s=0.05) for s in (1, 2)] + [
        run("timeout", seed=s, dt_s=0.1) for s in (1, 2)]
    lines = [ln for ln in end_reasons_markdown(results(tmp_path, recs, ["sim.dt_s", "seed"]))
             if ln.startswith("| ")]
    assert lines[0] == ("| controller | supervisor | estimator | plant | sim.dt [s] | runs | "
                        "ended | statuses (control steps) |")
    assert lines[1].endswith("| 0.05 | 2 | completed 2 | ok 20 |")
    assert lines[2].endswith("| 0.1 | 2 | timeout 2 | ok 20 |")
    assert len(lines) == 3


def test_the_report_sections_and_csv_keep_two_gains_apart(tmp_path):
    # The summary sums over estimators and seeds, never over two gains; outcomes.csv has the
    # gain as a column after the plant.
    import csv

    from experiments.outcomes import report_sections

    recs = [run(end, seed=seed, k1=k1, supervisor=sup)
            for k1, end in ((20.0, "completed"), (2000.0, "tipped"))
            for sup in (False, True) for seed in (1, 2)]
    md = "\n".join(report_sections(results(tmp_path, recs, [
        "controller.gains.k1", "controller.supervisor.enabled", "seed"])))
    assert ("| case | slip compensation, supervisor off, k1=20 | slip compensation, supervisor "
            "on, k1=20 | slip compensation, supervisor off, k1=2000 | slip compensation, "
            "supervisor on, k1=2000 |") in md
    assert "| – | 2 / 0 / 0 | 2 / 0 / 0 | 0 / 0 / **2** | 0 / 0 / **2** |" in md
    with (tmp_path / "outcomes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:7] == ["case", "controller", "supervisor", "estimator", "plant",
                                 "controller.gains.k1", "runs"]
    assert [(r["controller.gains.k1"], r["supervisor"], r["runs"], r["failed"]) for r in rows] == [
        ("20", "off", "2", "0"), ("20", "on", "2", "0"), ("2000", "off", "2", "2"),
        ("2000", "on", "2", "2")]


def _summary_row(case, estimator, within, stopped, failed):
    return {"case": case, "controller": "slip compensation", "supervisor": "on",
            "estimator": estimator, "plant": "realistic", "runs": within + stopped + failed,
            "within bounds": within, "stopped safely": stopped, "failed": failed}


def test_each_line_of_the_outcome_summary_counts_only_its_own_case():
    from experiments.outcomes import outcome_summary_markdown

    md = outcome_summary_markdown([_summary_row("gyro dropout", "EKF", 2, 0, 0),
                                   _summary_row("stuck wheel", "EKF", 0, 1, 1)])
    assert md == ("| case | slip compensation, supervisor on |\n"
                  "|---|---|\n"
                  "| gyro dropout | 2 / 0 / 0 |\n"
                  "| stuck wheel | 0 / 1 / **1** |\n")


def test_the_outcome_summary_sums_the_estimators_of_one_case_and_column():
    from experiments.outcomes import outcome_summary_markdown

    md = outcome_summary_markdown([_summary_row("gyro dropout", "EKF", 1, 0, 0),
                                   _summary_row("gyro dropout", "truth (ideal bound)", 0, 1, 2)])
    assert md.splitlines()[2] == "| gyro dropout | 1 / 1 / **2** |"
    assert len(md.splitlines()) == 3
