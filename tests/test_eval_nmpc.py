"""The NMPC acceptance's verdict layer (`benchmarks/eval_nmpc.py`): the checks run by run, what
counts as a completed path, the limit check and the table rows, on hand-built metrics."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments.outcomes import OutcomeBounds

_BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.fixture(scope="module")
def ev():
    sys.path.insert(0, str(_BENCH))
    try:
        spec = importlib.util.spec_from_file_location("eval_nmpc", _BENCH / "eval_nmpc.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(_BENCH))
    return mod


def run(rms_mm, orient_deg, end="completed", done=1.0):
    return {"rms_distance_m": rms_mm / 1e3, "rms_orientation_deg": orient_deg,
            "end_reason": end, "path_completed": done}


def test_a_path_counts_as_completed_when_it_ended_so_or_stopped_at_its_end(ev):
    need = OutcomeBounds().min_path_completed
    assert ev.completed(run(1, 1, "completed", 0.5))
    assert ev.completed(run(1, 1, "path_end", need))
    assert not ev.completed(run(1, 1, "path_end", need - 0.01))
    assert not ev.completed(run(1, 1, "dug_in", 1.0))


def test_the_orientation_after_the_start_is_compared_where_both_runs_have_it(ev):
    key = "rms_orientation_after_start_deg"
    nmpc = [run(1, 5) | {key: 1.0}, run(1, 5) | {key: 3.0}, run(1, 5), run(1, 5) | {key: 1.0}]
    law = [run(2, 4) | {key: 2.0}, run(2, 4) | {key: 2.0}, run(2, 4) | {key: 0.5},
           run(2, 4) | {key: float("nan")}]
    # Pairs 1 and 2 have the figure on both sides (lower in the first only); 3 has none on the
    # NMPC's side (a run stored before the figure was kept), 4 a NaN on the law's.
    assert ("orientation lower: 0/4; orientation lower after the start: 1/2; completes"
            in ev.checks(nmpc, law, None))


def test_the_distance_on_the_estimate_is_compared_where_both_runs_have_it(ev):
    key = "measured_rms_distance_m"
    # True errors never halve the law's; on the estimates: 1 ≤ ½·3 in the first pair, 2 > ½·3
    # in the second, the third has no estimate on the law's side.
    nmpc = [run(2, 1) | {key: 1.0}, run(2, 1) | {key: 2.0}, run(2, 1) | {key: 1.0}]
    law = [run(3, 2) | {key: 3.0}, run(3, 2) | {key: 3.0}, run(3, 2) | {key: float("nan")}]
    assert ev.checks(nmpc, law, None).startswith(
        "RMS ≤ ½ law: 0/3 (mean ratio 0.67); on the estimate: 1/2; orientation lower: 3/3")


def test_the_checks_compare_run_by_run_on_the_same_seeds(ev):
    nmpc = [run(1, 1), run(3, 5, "dug_in", 0.3), run(2, 2, "dug_in", 0.4)]
    law = [run(2, 2), run(4, 4, "dug_in", 0.2), run(5, 2)]
    none = [run(0.5, 9), run(10, 9), run(2, 9)]
    # ≤ ½ law: 1 ≤ 1 (equal counts), 3 > 2, 2 ≤ 2.5; orientation strictly lower only in the
    # first; the second pair counts as completing what the law completes (the law did not),
    # the third does not; ≤ no control: 1 > 0.5, 3 ≤ 10, 2 ≤ 2.
    ratio = np.mean([1, 3, 2]) / np.mean([2, 4, 5])
    assert ev.checks(nmpc, law, none) == (
        f"RMS ≤ ½ law: 2/3 (mean ratio {ratio:.2f}); orientation lower: 1/3; "
        "completes what the law completes: 2/3; RMS ≤ no control: 2/3")
    assert ev.checks(nmpc, None, none) == "RMS ≤ no control: 2/3"
    with pytest.raises(ValueError):  # runs of different seeds are never paired
        ev.checks(nmpc, law[:2], none)


def test_the_mean_ratio_is_the_ratio_of_the_mean_distances(ev):
    # 1 and 3 mm against the law's 2 and 12 mm: the means are 2 and 7 mm, a ratio of 0.29
    # (the per-seed ratios 0.5 and 0.25 would average 0.38).
    nmpc = [run(1, 1), run(3, 5)]
    law = [run(2, 2), run(12, 4)]
    assert ev.checks(nmpc, law, None) == (
        "RMS ≤ ½ law: 2/2 (mean ratio 0.29); orientation lower: 1/2; "
        "completes what the law completes: 2/2")


def test_an_equal_orientation_after_the_start_is_not_lower(ev):
    key = "rms_orientation_after_start_deg"
    nmpc = [run(1, 5) | {key: 2.0}, run(1, 5) | {key: 1.0}]
    law = [run(2, 4) | {key: 2.0}, run(2, 4) | {key: 2.0}]
    assert "orientation lower after the start: 1/2;" in ev.checks(nmpc, law, None)


def test_the_limit_check_holds_at_the_limit_and_fails_just_beyond(ev):
    n = 5
    ts = {f"{p}{q}{w}_{u}": np.zeros(n) for p in ("", "cmd_") for q, u in
          (("steer", "rad"), ("omega", "radps")) for w in (1, 2, 3, 4)}
    ts["cmd_steer2_rad"][3] = -1.5
    ts["cmd_omega4_radps"][:] = 3.0
    assert ev.limits_kept(ts, 1.5, 3.0, "cmd_")
    ts["cmd_steer2_rad"][3] = -1.5 - 1e-4
    assert not ev.limits_kept(ts, 1.5, 3.0, "cmd_")
    assert ev.limits_kept(ts, 1.5, 3.0, "")  # the actual joints are another set of columns
    ts["omega1_radps"][0] = -1e-4  # a wheel turning backwards leaves 0 ≤ ω
    assert not ev.limits_kept(ts, 1.5, 3.0, "")


def _record(ctrl, seed, m):
    return {"scenario": "s", "controller": ctrl, "seed": seed, "estimator": "ekf",
            "plant": "realistic", "sets": [],
            "metrics": {**m, "fallback_frac": 0.0, "cmd_limits_kept": True,
                        "actual_limits_kept": seed != 2, "solve_time_median_ms": 2.0,
                        "solve_time_p99_ms": 4.0}}


def test_the_table_pairs_the_seeds_every_controller_ran(ev):
    recs = [_record("paper", 1, run(10, 2)), _record("paper", 2, run(20, 4, "dug_in", 0.5)),
            _record("paper", 3, run(99, 9)),  # no NMPC run on seed 3: left out
            _record("nmpc hold", 1, run(4, 1)), _record("nmpc hold", 2, run(8, 5, "path_end", 0.97))]
    rows, notes = ev.table(recs, "s", ["paper", "nmpc hold"], [1, 2, 3])
    assert rows[0] == ("| s | paper | ekf | realistic | 2 (1–2) | 15.0 (20.0) | 3.00 | 1/2, 0.50 | "
                       "completed 1, dug_in 1 | 0.000 | – | 2/2 / 1/2 |")
    assert rows[1] == ("| s | nmpc hold | ekf | realistic | 2 (1–2) | 6.0 (8.0) | 3.00 | 2/2, 0.97 | "
                       "completed 1, path_end 1 | 0.000 | 2.0 / 4.0 | 2/2 / 1/2 |")
    assert notes == ["s, nmpc hold: RMS ≤ ½ law: 2/2 (mean ratio 0.40); orientation lower: 1/2; "
                     "completes what the law completes: 2/2"]


def test_acceptance_notes_are_written_for_the_nmpc_controllers_only(ev):
    recs = [_record("none", 1, run(40, 9)), _record("none", 2, run(50, 9)),
            _record("paper", 1, run(10, 2)), _record("paper", 2, run(20, 4)),
            _record("nmpc hold", 1, run(4, 1)), _record("nmpc hold", 2, run(12, 5))]
    rows, notes = ev.table(recs, "s", ["none", "paper", "nmpc hold"], [1, 2])
    assert len(rows) == 3
    # ½ law: 4 ≤ 5, 12 > 10; mean ratio 8 / 15 = 0.53; orientation 1 < 2, 5 > 4; no control
    # 4 ≤ 40, 12 ≤ 50.
    assert notes == ["s, nmpc hold: RMS ≤ ½ law: 1/2 (mean ratio 0.53); orientation lower: 1/2; "
                     "completes what the law completes: 2/2; RMS ≤ no control: 2/2"]


@pytest.mark.parametrize(("fallbacks", "cell"), [((0.0, 0.2), "0.100"),
                                                 ((0.0, 0.0, 0.3), "0.100")])
def test_the_fallback_column_is_the_mean_over_the_runs(ev, fallbacks, cell):
    recs = []
    for seed, fb in enumerate(fallbacks, start=1):
        rec = _record("nmpc hold", seed, run(4, 1))
        rec["metrics"]["fallback_frac"] = fb
        recs.append(rec)
    rows, _ = ev.table(recs, "s", ["nmpc hold"], list(range(1, len(fallbacks) + 1)))
    assert rows[0].split(" | ")[9] == cell


def test_stored_runs_survive_a_write_cut_short(ev, tmp_path, capsys):
    store = tmp_path / "runs.jsonl"
    assert ev.read_runs(store) == []
    ev.append_run(store, {"seed": 1})
    ev.append_run(store, {"seed": 2})
    with store.open("a") as f:
        f.write('{"seed": 3, "metr')  # the process killed in the middle of a write
    assert ev.read_runs(store) == [{"seed": 1}, {"seed": 2}]
    assert "cut short" in capsys.readouterr().err
    # A broken line before the last is not a cut-short write: it is reported, not skipped.
    store.write_text('{"seed": 1}\n{"se\n{"seed": 2}\n')
    with pytest.raises(ValueError, match=":2 is not a JSON record"):
        ev.read_runs(store)


def test_the_estimator_column_says_which_sensors_fed_the_ekf(ev):
    from experiments.config import deep_merge, expand

    def name(est, sets=()):
        base = deep_merge(ev.ESTIMATORS[est], ev.SCENARIOS["straight 10°"])
        return ev.estimator_name(expand(base, list(sets))[0].config)

    assert name("ekf") == "ekf"  # the acceptance's standard set, as its tables have it
    assert name("truth") == "truth"
    assert name("ekf", ["sensors.config.visual_odometry.enabled=true"]) == \
        "ekf + visual odometry"


def test_runs_are_found_by_the_estimator_kind_they_were_asked_for(ev):
    vo = ["sensors.config.visual_odometry.enabled=true"]
    records = [{"seed": 1, "estimator": "ekf + visual odometry", "sets": vo},
               {"seed": 2, "estimator": "ekf", "sets": []},
               {"seed": 3, "estimator": "truth", "sets": vo}]
    # The column names the sensors; resuming and the tables select on the kind and overrides.
    assert [r["seed"] for r in ev.runs_of(records, "ekf", vo)] == [1]
    assert [r["seed"] for r in ev.runs_of(records, "ekf", [])] == [2]
    assert [r["seed"] for r in ev.runs_of(records, "truth", vo)] == [3]
    assert ev.runs_of(records, "truth", []) == []


def test_a_scenario_without_runs_gives_no_table_rows(ev):
    assert ev.table([], "straight 10°", ["paper", "nmpc hold"], [1, 2]) == ([], [])


def test_rescore_recomputes_what_the_kept_series_determines_and_keeps_the_rest(ev, tmp_path):
    import json

    # One short run kept with its time series (the straight traverse, 6 s, truth-fed law).
    sets = ["duration_s=6.0"]
    rec = ev.run_one("straight 5°", "paper", 1, "truth", sets, tmp_path / "series")
    assert (tmp_path / "series" / rec["series"]).is_file()
    spoiled = json.loads(json.dumps(rec))
    for key in ("rms_orientation_deg", "rms_distance_m", "max_abs_steer_deg"):
        spoiled["metrics"][key] = 999.0
    spoiled["metrics"]["cmd_limits_kept"] = False
    spoiled["metrics"]["wall_s"] = 12345.0   # timed, not in the series: kept
    # A run without a kept series is left as it is.
    bare = {**json.loads(json.dumps(spoiled)), "seed": 2}
    del bare["series"]
    store = tmp_path / "runs.jsonl"
    store.write_text(json.dumps(spoiled) + "\n" + json.dumps(bare) + "\n")
    assert ev.rescore(store) == (1, 1)
    got, kept = ev.read_runs(store)
    for key in ("rms_orientation_deg", "rms_distance_m", "max_abs_steer_deg", "cmd_limits_kept"):
        assert got["metrics"][key] == rec["metrics"][key], key
    assert got["metrics"]["wall_s"] == 12345.0
    assert "metrics_code_version" in got
    assert kept == bare
