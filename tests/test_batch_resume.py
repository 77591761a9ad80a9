"""Resume never reuses a stale result: a run's identity is its config, its files and the code."""

import csv
import json

import numpy as np
import pytest

import experiments.batch as batch
from experiments.batch import execute_run, make_tasks, run_batch
from experiments.config import expand, load_runs
from experiments.storage import source_hash


def header(path):
    with path.open() as fh:
        return next(csv.reader(fh))


def rows(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def heightmap_config(tmp_path, heights):
    np.save(tmp_path / "hills.npy", heights)
    cfg = tmp_path / "hm.toml"
    cfg.write_text('duration_s = 1.0\n[terrain]\nkind = "heightmap"\n'
                   'heightmap_file = "hills.npy"\ncell_m = 0.5\norigin_xy_m = [-1.0, -2.0]\n')
    return cfg


def test_relative_file_paths_are_taken_from_the_config_folder(tmp_path, monkeypatch):
    cfg = heightmap_config(tmp_path, np.zeros((9, 11)))
    monkeypatch.chdir("/")
    (spec,) = load_runs(cfg)
    assert spec.config["terrain"]["heightmap_file"] == str(tmp_path / "hills.npy")


def test_a_changed_height_map_gives_a_new_identity_and_reruns(tmp_path):
    cfg = heightmap_config(tmp_path, np.zeros((9, 11)))
    out = tmp_path / "out"
    logs = []
    first = run_batch(load_runs(cfg), out, log=logs.append)
    again = run_batch(load_runs(cfg), out, log=logs.append)
    assert again.skipped == 1 and again.records[0]["run_id"] == first.records[0]["run_id"]
    # Same config text, other heights: not the same run.
    np.save(tmp_path / "hills.npy", np.full((9, 11), 0.01))
    third = run_batch(load_runs(cfg), out, log=logs.append)
    assert third.skipped == 0 and third.records[0]["run_id"] != first.records[0]["run_id"]
    assert logs[1].startswith("skipping 1 of 1 runs already done")
    assert logs[2].startswith("skipping 0 of 1 runs")
    rec = third.records[0]
    assert list(rec["files"]) == [str(tmp_path / "hills.npy")]


def test_a_code_change_gives_a_new_identity_and_reruns(tmp_path, monkeypatch):
    specs = expand({"duration_s": 1.0})
    out = tmp_path / "out"
    first = run_batch(specs, out)
    assert run_batch(specs, out).skipped == 1
    changed = dict(batch.code_version(), source_sha256="0" * 64)
    monkeypatch.setattr(batch, "code_version", lambda: changed)
    monkeypatch.setattr(batch, "_worker_source_hash", lambda: "0" * 64)
    rerun = run_batch(specs, out)
    assert rerun.skipped == 0 and rerun.records[0]["status"] == "ok"
    assert rerun.records[0]["run_id"] != first.records[0]["run_id"]


def test_the_source_hash_follows_every_source_file(tmp_path, monkeypatch):
    pkg = tmp_path / "pkg_probe"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "mod.py").write_text("K = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    h0 = source_hash(["pkg_probe"])
    (pkg / "sub" / "mod.py").write_text("K = 2\n")
    h1 = source_hash(["pkg_probe"])
    (pkg / "extra.py").write_text("")
    h2 = source_hash(["pkg_probe"])
    (pkg / "__pycache__").mkdir()
    (pkg / "__pycache__" / "x.py").write_text("junk")
    h3 = source_hash(["pkg_probe"])
    assert len({h0, h1, h2}) == 3 and h3 == h2


def test_a_worker_with_other_code_refuses_to_run():
    (task,) = make_tasks(expand({"duration_s": 1.0}))
    other = batch.RunTask(task.run_id, task.config, task.varying, task.files,
                          dict(task.code, source_sha256="f" * 64))
    out = execute_run(other)
    assert out["record"]["status"] == "error" and "runs other code" in out["record"]["traceback"]
    assert out["tables"] == {}


def test_metrics_columns_do_not_depend_on_order_or_resume(tmp_path, monkeypatch):
    import experiments.episode

    real = experiments.episode.run_episode

    def crash_first(config):
        if config["seed"] == 1 and config["controller"]["kind"] == "none":
            raise RuntimeError("boom")
        return real(config)

    data = {"duration_s": 1.0, "grid": {"controller.kind": ["none", "paper"], "seed": [1, 2]}}
    out_a, out_b = tmp_path / "a", tmp_path / "b"
    monkeypatch.setattr(experiments.episode, "run_episode", crash_first)
    run_batch(expand(data), out_a)                   # the first run fails
    monkeypatch.setattr(experiments.episode, "run_episode", real)
    head_a = header(out_a / "metrics.csv")
    run_batch(expand(data), out_a)                   # resumed: 3 read back, 1 rerun
    head_resumed = header(out_a / "metrics.csv")
    run_batch(list(reversed(expand(data))), out_b)  # other order, nothing fails
    head_b = header(out_b / "metrics.csv")
    assert head_a == head_resumed == head_b
    assert head_a[:4] == ["run_id", "status", "controller.kind", "seed"]
    lead = head_a[4:11]
    assert lead == list(batch.METRIC_COLUMNS)
    assert [r["status"] for r in rows(out_a / "metrics.csv")] == ["ok"] * 4


def test_metrics_table_has_full_config_code_and_versions(tmp_path):
    import pandas as pd

    specs = expand({"duration_s": 1.0, "grid": {"seed": [3, 4]}})
    run_batch(specs, tmp_path)
    table = pd.read_parquet(tmp_path / "metrics.parquet")
    csv_rows = rows(tmp_path / "metrics.csv")
    assert list(table.columns) == header(tmp_path / "metrics.csv")
    assert list(table["seed"]) == [3, 4] and list(table["config.seed"]) == [3, 4]
    assert set(table["config.terrain.slope_deg"]) == {10.0}
    assert json.loads(table["config.terrain.extent_m"][0]) == [-1.0, 4.0, -2.5, 2.5]
    assert all(len(h) == 64 for h in table["source_sha256"])
    assert "version.numpy" in table.columns and "git_commit" in table.columns
    assert [r["run_id"] for r in csv_rows] == list(table["run_id"])
    # full precision in Parquet, the same numbers (to 6 digits) in the CSV
    for r, v in zip(csv_rows, table["rms_distance_m"], strict=True):
        assert float(r["rms_distance_m"]) == pytest.approx(v, rel=1e-5)


def test_duplicate_runs_keep_the_first_occurrence_labels():
    from experiments.config import RunSpec

    (spec,) = expand({"duration_s": 1.0})
    tasks = make_tasks([RunSpec(spec.config, {"seed": 1}, case="first"),
                        RunSpec(spec.config, {"seed": 2}, case="second")])
    assert len(tasks) == 1
    assert tasks[0].case == "first" and tasks[0].varying == {"seed": 1}


def test_progress_counts_failed_runs(tmp_path, seed_2_crashes):
    seed_2_crashes("boom")
    calls = []
    result = run_batch(expand({"duration_s": 1.0, "grid": {"seed": [1, 2, 3]}}), tmp_path,
                       progress=lambda *a: calls.append(a))
    assert calls == [(0, 3, 0), (1, 3, 0), (2, 3, 1), (3, 3, 1)]
    assert [r["seed"] for r in result.failed] == [2]
    assert rows(tmp_path / "metrics.csv")[1]["error"] == "RuntimeError: boom"


def test_a_sigint_after_the_last_run_still_marks_the_batch_interrupted(tmp_path):
    import os
    import signal

    class Finishes:
        name, workers = "probe", 1

        def run(self, fn, items, on_done, stop):
            for key, arg in items:
                on_done(key, True, fn(arg))
            os.kill(os.getpid(), signal.SIGINT)  # handled: sets stop, no KeyboardInterrupt
            return True

        def close(self):
            pass

    result = run_batch(expand({"duration_s": 1.0}), tmp_path, executor=Finishes())
    assert result.interrupted and result.done == 1 and not result.failed


def test_the_metrics_table_takes_labels_from_this_batch_not_the_stored_record(tmp_path):
    from experiments.config import RunSpec

    (spec,) = expand({"duration_s": 1.0})
    run_batch([RunSpec(spec.config, {}, case="before")], tmp_path)
    again = run_batch([RunSpec(spec.config, {}, case="after")], tmp_path)
    assert again.skipped == 1
    assert [r["case"] for r in rows(tmp_path / "metrics.csv")] == ["after"]
    assert again.records[0]["case"] == "after"


def test_an_empty_batch_has_the_table_ii_columns_and_logs_nothing(tmp_path):
    _, cols = batch.metrics_rows([], [])
    assert cols[:2] == ["run_id", "status"]
    assert cols[2:2 + len(batch.METRIC_COLUMNS)] == list(batch.METRIC_COLUMNS)
    logs = []
    result = run_batch([], tmp_path, log=logs.append)
    assert logs == [] and result.total == 0 and result.records == []
    assert header(tmp_path / "metrics.csv")[2:9] == list(batch.METRIC_COLUMNS)


def test_a_run_whose_time_series_was_not_written_has_no_record_and_is_run_again(tmp_path,
                                                                                monkeypatch):
    # The record marks a finished run, so it is written after the run's tables: a batch that
    # stops while writing them (a full disk, a kill) leaves no record, and resuming reruns the
    # run instead of skipping it with its time series missing.
    from experiments.batch import run_paths

    real = batch.atomic_write_bytes

    def disk_full_for_time_series(path, data):
        if path.parent.name == "runs" and path.suffix == ".parquet":
            raise OSError(28, "No space left on device")
        real(path, data)

    specs = expand({"duration_s": 1.0})
    monkeypatch.setattr(batch, "atomic_write_bytes", disk_full_for_time_series)
    with pytest.raises(OSError, match="No space left on device"):
        run_batch(specs, tmp_path)
    assert list((tmp_path / "runs").glob("*.json")) == []
    monkeypatch.setattr(batch, "atomic_write_bytes", real)
    again = run_batch(specs, tmp_path)
    assert again.skipped == 0 and again.records[0]["status"] == "ok"
    assert run_paths(tmp_path, again.records[0]["run_id"]).exists()


@pytest.mark.parametrize("content", [b"", b'{"status": "ok", "run_', b"\xff\xfe\x00"])
def test_a_record_that_cannot_be_read_is_run_again(tmp_path, content):
    # A damaged record (a copy cut short, a full disk) is not a finished run: the batch reruns
    # it and writes a good record, rather than failing or skipping it.
    from experiments.batch import run_paths
    from experiments.storage import read_record

    specs = expand({"duration_s": 1.0})
    (rec,) = run_batch(specs, tmp_path).records
    path = run_paths(tmp_path, rec["run_id"], "json")
    path.write_bytes(content)
    again = run_batch(specs, tmp_path)
    assert again.skipped == 0 and again.records[0]["status"] == "ok"
    assert read_record(path)["status"] == "ok" and read_record(path)["run_id"] == rec["run_id"]
