"""Atomic writes, run records and the metrics table (experiments/storage.py)."""

import json
import math
import os

import numpy as np
import pytest

from experiments import storage
from experiments.storage import atomic_write_text, read_record, write_csv, write_record


def test_an_atomic_write_gives_the_file_the_permissions_of_a_normal_file(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o640


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary_one(tmp_path, monkeypatch):
    path = tmp_path / "a.txt"
    atomic_write_text(path, "old")

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(storage.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_text(path, "new")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_a_record_stores_numpy_numbers_as_numbers_and_non_finite_ones_as_null(tmp_path):
    path = tmp_path / "r.json"
    write_record(path, {"a": np.float64(0.5), "n": np.int64(3), "nan": math.nan,
                        "inf": [1.0, math.inf], "nested": {"x": -math.inf}})
    text = path.read_text()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in the record"))
    assert read_record(path) == {"a": 0.5, "n": 3, "nan": None, "inf": [1.0, None],
                                 "nested": {"x": None}}


def test_the_metrics_table_leaves_non_finite_cells_empty_and_rounds_to_six_digits(tmp_path):
    path = tmp_path / "m.csv"
    write_csv(path, [{"b": 1.0 / 3.0, "a": math.nan}, {"a": math.inf, "c": "x", "b": 2}],
              first=["a"])
    assert path.read_text() == "a,b,c\n,0.333333,\n,2,x\n"


@pytest.mark.parametrize("write", [
    lambda path: storage.write_record(path, {"status": "ok"}),
    lambda path: write_csv(path, [{"a": 1}]),
    lambda path: storage.write_timeseries(path, {"t_s": np.zeros(3)}),
], ids=["record", "csv", "timeseries"])
def test_every_results_file_is_written_atomically(tmp_path, monkeypatch, write):
    # A run's record, the metrics table and a time series are read back by resumed batches and
    # reports: a write that fails half-way must leave the previous file whole and no other.
    path = tmp_path / "result"
    path.write_bytes(b"previous")

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(storage.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        write(path)
    assert path.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["result"]
