"""``slipctl rescore``: stored runs get the metrics their time series determine, the rest stays."""

import json
import math

import pandas as pd
import pytest

from experiments.batch import run_batch, run_paths
from experiments.config import expand
from experiments.rescore import rescore_dir
from slipctl.errors import ConfigError

# Two short runs of the paper's law on its traverse with the imprint camera on, one fed by the
# true slip, one by the slip EKF (so that the estimate and delayed-truth metrics are there).
BATCH = {"duration_s": 4.0, "terrain": {"slope_deg": 7.5}, "controller": {"kind": "paper"},
         "sensors": {"imprint": {"enabled": True, "wheel": 2}},
         "grid": {"estimator.kind": ["truth", "ekf"]}}
# Metrics the time series determines, of either run, and of the EKF-fed one.
FROM_SERIES = ("rms_orientation_deg", "rms_distance_m", "final_orientation_deg", "mean_slip",
               "energy_J", "max_commanded_toe_deg")
FROM_ESTIMATE = ("slip_ratio_rmse", "nees_in_band_frac", "delay_truth_slip_ratio_rmse")


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    out = tmp_path_factory.mktemp("rescore")
    result = run_batch(expand(BATCH), out)
    assert all(r["status"] == "ok" for r in result.records)
    return out, {r["config"]["estimator"]["kind"]: r for r in result.records}


def copy_of(stored, tmp_path):
    import shutil

    out, recs = stored
    dst = tmp_path / "results"
    shutil.copytree(out, dst)
    return dst, recs


def edit_record(out, run_id, edit):
    path = run_paths(out, run_id, "json")
    rec = json.loads(path.read_text())
    edit(rec["metrics"])
    path.write_text(json.dumps(rec))


def test_a_stored_batch_rescores_to_its_own_metrics(stored, tmp_path):
    # The episode and the rescore compute the series' metrics in one function: nothing moves.
    out, recs = copy_of(stored, tmp_path)
    before = pd.read_csv(out / "metrics.csv")
    res = rescore_dir(out)
    assert res.rescored == 2 and res.changed == {} and res.kept == []
    after = pd.read_csv(out / "metrics.csv")
    assert list(after.columns) == list(before.columns)
    pd.testing.assert_frame_equal(after, before)


def test_metrics_from_the_time_series_are_recomputed_and_the_others_kept(stored, tmp_path):
    out, recs = copy_of(stored, tmp_path)
    ekf, cam = recs["ekf"], recs["truth"]

    def spoil(m):
        for k in FROM_SERIES:
            m[k] = 999.0
        m.pop("mean_slip")
        m["control_steps"] = 12345.0          # counted in the loop: not in the time series
        if "slip_ratio_rmse" in m:
            for k in FROM_ESTIMATE:
                m[k] = -1.0

    for rec in (ekf, cam):
        edit_record(out, rec["run_id"], spoil)
    res = rescore_dir(out)
    assert res.rescored == 2
    assert res.changed == {**{k: 2 for k in FROM_SERIES}, **{k: 1 for k in FROM_ESTIMATE}}
    for rec in (ekf, cam):
        new = json.loads(run_paths(out, rec["run_id"], "json").read_text())
        for k in FROM_SERIES + (FROM_ESTIMATE if rec is ekf else ()):
            assert new["metrics"][k] == pytest.approx(rec["metrics"][k], rel=0, abs=0), k
        assert new["metrics"]["control_steps"] == 12345.0
        # Who ran it and who scored it.
        assert new["code_version"] == rec["code_version"]
        assert new["metrics_code_version"]["source_sha256"] == rec["code_version"]["source_sha256"]
        assert new["run_id"] == rec["run_id"]
    table = pd.read_csv(out / "metrics.csv").set_index("estimator.kind")
    assert table.loc["ekf", "rms_orientation_deg"] == pytest.approx(
        ekf["metrics"]["rms_orientation_deg"])
    assert table.loc["truth", "control_steps"] == 12345.0
    assert math.isnan(table.loc["truth", "slip_ratio_rmse"])  # no estimate to score


def test_a_run_without_its_time_series_is_kept_as_it_was(stored, tmp_path):
    out, recs = copy_of(stored, tmp_path)
    cam = recs["truth"]
    edit_record(out, cam["run_id"], lambda m: m.update(rms_orientation_deg=999.0))
    run_paths(out, cam["run_id"]).unlink()
    res = rescore_dir(out)
    assert res.rescored == 1 and res.kept == [cam["run_id"]]
    table = pd.read_csv(out / "metrics.csv").set_index("estimator.kind")
    assert table.loc["truth", "rms_orientation_deg"] == 999.0
    assert "metrics_code_version" not in json.loads(
        run_paths(out, cam["run_id"], "json").read_text())


def test_a_folder_that_is_not_a_batch_is_refused(tmp_path, cli):
    with pytest.raises(ConfigError, match="batch.json"):
        rescore_dir(tmp_path)
    rc, out, err = cli("rescore", tmp_path)
    assert rc == 2 and out == ""
    assert len(err) == 1 and "is not a results folder" in err[0], err


def test_the_command_says_what_changed(stored, tmp_path, cli):
    out, recs = copy_of(stored, tmp_path)
    edit_record(out, recs["truth"]["run_id"], lambda m: m.update(energy_J=0.0))
    rc, text, err = cli("rescore", out)
    assert rc == 0 and err == []
    assert "rescored 2 runs" in text and "energy_J (1)" in text


@pytest.mark.parametrize("damage", ["record", "series", "batch"])
def test_a_damaged_file_is_named_and_nothing_is_rewritten(stored, tmp_path, cli, damage):
    # The first listed run (truth) is spoiled; the second's file, or the batch file, damaged.
    out, recs = copy_of(stored, tmp_path)
    edit_record(out, recs["truth"]["run_id"], lambda m: m.update(rms_orientation_deg=999.0))
    bad = {"record": run_paths(out, recs["ekf"]["run_id"], "json"),
           "series": run_paths(out, recs["ekf"]["run_id"]),
           "batch": out / "batch.json"}[damage]
    bad.write_bytes(b"{ not what it was")
    table = (out / "metrics.csv").read_bytes()
    rc, text, err = cli("rescore", out)
    assert rc == 2 and len(err) == 1 and str(bad) in err[0] and "cannot be read" in err[0], err
    kept = json.loads(run_paths(out, recs["truth"]["run_id"], "json").read_text())
    assert kept["metrics"]["rms_orientation_deg"] == 999.0
    assert (out / "metrics.csv").read_bytes() == table


def test_a_listed_run_without_a_record_is_refused_before_anything_is_rewritten(stored, tmp_path):
    # The first listed run (truth) would be rescored before the second's record is missed.
    out, recs = copy_of(stored, tmp_path)
    edit_record(out, recs["truth"]["run_id"], lambda m: m.update(rms_orientation_deg=999.0))
    run_paths(out, recs["ekf"]["run_id"], "json").unlink()
    with pytest.raises(ConfigError, match=f"run {recs['ekf']['run_id']} .* has no record"):
        rescore_dir(out)
    kept = json.loads(run_paths(out, recs["truth"]["run_id"], "json").read_text())
    assert kept["metrics"]["rms_orientation_deg"] == 999.0


def test_a_metric_stored_as_null_is_the_nan_it_was():
    # JSON has no NaN: a record stores one as null, and recomputing it is no change.
    from experiments.rescore import _same

    assert _same(None, math.nan) and _same(math.nan, math.nan) and _same(0.5, 0.5)
    assert not _same(None, 0.5) and not _same(0.5, math.nan) and not _same(0.5, 0.25)


def test_a_series_stored_without_the_estimates_path_errors_is_scored_at_its_projection():
    # On an arc the measured errors depend on where the estimate lies on the path: a series
    # stored before the episode logged the estimate's path errors is rescored to the live
    # run's figures, its estimated positions projected on the path as the episode does.
    from experiments.episode import run_episode
    from experiments.rescore import rescore_record

    (spec,) = expand({"seed": 3, "duration_s": 5.0, "estimator": {"kind": "mocap"},
                      "path": {"kind": "arc", "radius_m": 0.8}}, [])
    res = run_episode(spec.config)
    old = {k: v for k, v in res.timeseries.items() if k not in ("est_l_e_m", "est_theta_d_rad")}
    fresh = rescore_record({"config": spec.config, "metrics": {}}, old)["metrics"]
    for key in ("measured_rms_distance_m", "measured_rms_orientation_deg"):
        assert fresh[key] == res.metrics[key], key
    assert "est_l_e_m" not in old  # the stored series is left as it was
