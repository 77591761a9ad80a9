"""The EKF evaluation's run list and its table (experiments/ekf_evaluation.py)."""

import numpy as np
import pytest

from experiments import ekf_evaluation as ev
from slipctl.errors import ConfigError


def test_overrides_reach_every_run_on_top_of_scenario_and_variant():
    runs = ev.specs([1, 2], ["slope 5°"], ["full", "no imprint"],
                    ["estimator.ekf.twist_walk_mps_per_sqrt_s=0.003"])
    assert len(runs) == 4
    for r in runs:
        assert r.config["estimator"]["ekf"]["twist_walk_mps_per_sqrt_s"] == 0.003
        assert r.config["estimator"]["kind"] == "ekf"
    # The variant still applies beside the override.
    assert {r.config["estimator"]["ekf"].get("use_imprint", True) for r in runs} == {True, False}
    with pytest.raises(ConfigError, match="no_such_key"):
        ev.specs([1], ["slope 5°"], ["full"], ["estimator.ekf.no_such_key=1"])


def record(seed, **metrics):
    base = {"slip_ratio_rmse": 0.01, "slip_angle_rmse_deg": 0.5, "beta0_rmse_deg": 0.5,
            "heading_rmse_deg": 0.5, "position_drift_pct": 1.0, "nees_in_band_frac": 0.95,
            "nees_below_band_frac": 0.04, "nees_above_band_frac": 0.01,
            "rms_distance_pct": 1.0, "path_completed": True}
    return {"case": "slope 5° | full", "status": "ok", "seed": seed, "metrics": {**base, **metrics}}


def test_table_marks_missed_targets_and_says_which_way_the_nees_leaves_its_band():
    recs = [record(1, nees_in_band_frac=0.7, nees_below_band_frac=0.3, nees_above_band_frac=0.0),
            record(2, nees_in_band_frac=0.9, nees_below_band_frac=0.0, nees_above_band_frac=0.1),
            record(3, slip_ratio_rmse=0.05)]
    row = [line for line in ev.table(recs, ["slope 5°"], ["full"]).splitlines()
           if line.startswith("| slip compensation")][0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    # slip: mean 0.0233 > 0.02, bold, worst seed 0.05; NEES in band: mean 0.85 < 0.9, worst 0.7.
    assert cells[5] == "**0.023** (0.050)"
    assert cells[10] == "**0.850** (0.700)"
    assert cells[11] == "0.113 / 0.037"
    assert cells[6] == "0.50 (0.50)"   # β_i met: not bold


def test_delay_table_sets_the_estimate_beside_the_delayed_truth():
    delay = {"delay_rows_slip_ratio_rmse": 0.03, "delay_truth_slip_ratio_rmse": 0.02,
             "delay_rows_slip_angle_rmse_deg": 1.0, "delay_truth_slip_angle_rmse_deg": 0.5}
    recs = [record(1, **delay),
            record(2, **{**delay, "delay_rows_slip_ratio_rmse": 0.05,
                         "delay_truth_slip_angle_rmse_deg": 1.5})]
    row = [line for line in ev.delay_table(recs, ["slope 5°"], ["full"]).splitlines()
           if line.startswith("| slip compensation")][0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[4] == "2 (1–2)"
    assert cells[5:] == ["0.040 (0.050)", "0.020 (0.020)", "1.00 (1.00)", "1.00 (1.50)"]
    # Runs without an imprint camera have no delayed truth: no table at all.
    assert ev.delay_table([record(1)], ["slope 5°"], ["full"]) == ""


def row_cells(md, start="| slip compensation"):
    rows = [line for line in md.splitlines() if line.startswith(start)]
    return [[c.strip() for c in row.strip("|").split("|")] for row in rows]


def test_a_mean_exactly_at_its_target_meets_it():
    at = {"slip_ratio_rmse": 0.02, "slip_angle_rmse_deg": 1.0, "beta0_rmse_deg": 1.0,
          "heading_rmse_deg": 1.0, "position_drift_pct": 2.0, "nees_in_band_frac": 0.9}
    (cells,) = row_cells(ev.table([record(1, **at), record(2, **at)], ["slope 5°"], ["full"]))
    assert cells[5:11] == ["0.020 (0.020)", "1.00 (1.00)", "1.00 (1.00)", "1.00 (1.00)",
                           "2.00 (2.00)", "0.900 (0.900)"]


def test_the_path_columns_give_the_worst_distance_and_the_share_of_runs_that_completed():
    recs = [record(1, rms_distance_pct=1.0, path_completed=True),
            record(2, rms_distance_pct=3.0, path_completed=False)]
    (cells,) = row_cells(ev.table(recs, ["slope 5°"], ["full"]))
    assert cells[12:] == ["2.00 (3.00)", "50 %"]


def test_failed_runs_are_left_out_of_both_tables():
    delay = {"delay_rows_slip_ratio_rmse": 0.03, "delay_truth_slip_ratio_rmse": 0.02,
             "delay_rows_slip_angle_rmse_deg": 1.0, "delay_truth_slip_angle_rmse_deg": 0.5}
    wild = {k: 9.0 for k in delay}
    failed = {**record(3, slip_ratio_rmse=0.9, rms_distance_pct=50.0, **wild), "status": "failed"}
    recs = [record(1, **delay), record(2, **delay), failed]
    (cells,) = row_cells(ev.table(recs, ["slope 5°"], ["full"]))
    assert cells[4] == "2 (1–2)"
    assert cells[5] == "0.010 (0.010)" and cells[12] == "1.00 (1.00)"
    (cells,) = row_cells(ev.delay_table(recs, ["slope 5°"], ["full"]))
    assert cells[4:] == ["2 (1–2)", "0.030 (0.030)", "0.020 (0.020)", "1.00 (1.00)",
                         "0.50 (0.50)"]


def test_the_seed_range_of_a_row_runs_from_its_lowest_to_its_highest_seed():
    (cells,) = row_cells(ev.table([record(3), record(1), record(2)], ["slope 5°"], ["full"]))
    assert cells[4] == "3 (1–3)"


@pytest.mark.parametrize(("scenario", "head"), [
    ("slope 10°", ["slip compensation [I]", "ekf (full)", "realistic"]),
    ("slope 10°, quasi-static plant", ["slip compensation [I]", "ekf (full)", "quasi-static"]),
    ("slope 10°, no steering zero errors",
     ["slip compensation [I]", "ekf (full)", "realistic, no steering zero errors"]),
    ("curve 10° (NMPC)", ["NMPC", "ekf (full)", "realistic"]),
])
def test_each_row_names_its_controller_and_plant(scenario, head):
    rec = {**record(1), "case": f"{scenario} | full"}
    (cells,) = row_cells(ev.table([rec], [scenario], ["full"]), "| ")[1:]
    assert cells[:4] == [*head, scenario]


def test_rescoring_recomputes_every_stored_run_and_keeps_one_record_per_case_and_seed(
        tmp_path):
    import json
    import os

    from experiments.batch import run_batch, run_paths
    from experiments.config import expand

    # Short EKF-fed runs of the law: seeds 1 and 2 with the imprint camera, seed 3 without
    # (4 s, so that the wheels pass the imprint camera's offset and the delayed truth exists).
    base = {"duration_s": 4.0, "terrain": {"slope_deg": 7.5}, "controller": {"kind": "paper"},
            "estimator": {"kind": "ekf"}}
    ran = run_batch(expand({**base, "sensors": {"imprint": {"enabled": True, "wheel": 2}},
                            "grid": {"seed": [1, 2]}}), tmp_path).records
    ran += run_batch(expand({**base, "seed": 3}), tmp_path).records
    by_seed = {r["config"]["seed"]: r for r in ran}
    # Seed 1's stored estimate score spoiled; seed 3 stored once more, earlier, under other code.
    path1 = run_paths(tmp_path, by_seed[1]["run_id"], "json")
    spoiled = json.loads(path1.read_text())
    spoiled["metrics"]["slip_ratio_rmse"] = 1.0
    path1.write_text(json.dumps(spoiled))
    old = {**by_seed[3], "run_id": "older", "code_version": {"git_commit": "c0"},
           "metrics": {**by_seed[3]["metrics"], "slip_ratio_rmse": 7.0}}
    older = run_paths(tmp_path, "older", "json")
    older.write_text(json.dumps(old))
    os.utime(older, ns=(10 ** 9, 10 ** 9))
    out = {r["seed"]: r for r in ev.rescore(tmp_path)}
    assert sorted(out) == [1, 2, 3]
    for seed in (1, 2, 3):
        assert out[seed]["metrics"]["slip_ratio_rmse"] == by_seed[seed]["metrics"]["slip_ratio_rmse"]
    assert out[3]["run_id"] == by_seed[3]["run_id"]
    delayed = by_seed[1]["metrics"]["delay_truth_slip_ratio_rmse"]
    assert isinstance(delayed, float) and np.isfinite(delayed)
    assert out[1]["metrics"]["delay_truth_slip_ratio_rmse"] == delayed
    # No imprint camera: no delayed truth.
    assert "delay_truth_slip_ratio_rmse" not in out[3]["metrics"]
    # The stored records are left as they are.
    assert json.loads(path1.read_text())["metrics"]["slip_ratio_rmse"] == 1.0


def test_rescoring_keeps_the_record_written_last_whatever_its_commit_hash(tmp_path):
    # Seed 3 stored under commit "ffff" and later again under "0000": the later run counts,
    # though its hash sorts first (hashes are not ordered in time).
    import os

    from experiments.storage import write_record

    runs = tmp_path / "runs"
    for run_id, commit, rmse, when in (("old", "ffff", 0.5, 1_000), ("new", "0000", 0.1, 2_000)):
        path = runs / f"{run_id}.json"
        write_record(path, {**record(3, slip_ratio_rmse=rmse), "run_id": run_id,
                            "code_version": {"git_commit": commit}})
        os.utime(path, ns=(when * 10 ** 9, when * 10 ** 9))
    (out,) = ev.rescore(tmp_path)
    assert out["run_id"] == "new" and out["metrics"]["slip_ratio_rmse"] == 0.1
