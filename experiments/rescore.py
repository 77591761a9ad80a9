"""Recompute the metrics of stored runs from their time series (``slipctl rescore DIR``).

A run's metrics are computed when it ends. When a metric's definition changes (say, which rows
an orientation error is taken over), the runs of a results folder need not be run again: every
metric that the time series alone determines (:func:`experiments.episode.trajectory_metrics`)
is recomputed from the stored series with the installed code, the others (step times,
fallbacks, rejection counts, how the run ended) are kept, and the metrics table is written
again. A rescored record keeps the ``code_version`` of the code that ran it and gains
``metrics_code_version``, the code that scored it; the run's identity, and so what a resumed
batch skips, does not change (docs/design.md §11.3).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experiments.batch import run_paths, write_metrics
from experiments.episode import estimate_path_errors, trajectory_metrics
from experiments.scenario import build_path
from experiments.storage import code_version, read_record, read_timeseries, write_record
from slipctl.errors import ConfigError


@dataclass
class RescoreResult:
    """What :func:`rescore_dir` did: how many runs it rescored, which metrics changed in how
    many runs, and the runs it left as they were (no time series, or not ``ok``)."""

    rescored: int = 0
    changed: dict[str, int] = field(default_factory=dict)
    kept: list[str] = field(default_factory=list)


def _same(stored: Any, fresh: Any) -> bool:
    """Whether a recomputed metric equals the stored one; a record stores NaN as null."""
    def missing(v: Any) -> bool:
        return v is None or (isinstance(v, float) and math.isnan(v))

    if missing(stored) or missing(fresh):
        return missing(stored) and missing(fresh)
    return bool(stored == fresh)


def rescore_record(record: dict[str, Any], ts: dict[str, Any],
                   scorer: dict[str, Any] | None = None) -> dict[str, Any]:
    """The record with the metrics its time series determines recomputed (a new dict).

    Parameters
    ----------
    record
        A run record as stored (``config`` and ``metrics`` are read).
    ts
        The run's time series.
    scorer
        The code version that scores it (:func:`experiments.storage.code_version`, taken
        here when not given).
    """
    cfg = record["config"]
    estimated = cfg["estimator"]["kind"] != "truth"
    offset = record.get("metrics", {}).get("imprint_track_offset_m")
    offset = float(offset) if offset is not None and math.isfinite(offset) else None
    path = build_path(cfg)
    if estimated and "est_x_m" in ts and "est_l_e_m" not in ts:
        # A series stored before the episode logged the estimate's path errors: project the
        # estimated positions as the episode now does.
        ts = dict(ts)
        pe = [estimate_path_errors(path, float(x), float(y))
              for x, y in zip(ts["est_x_m"], ts["est_y_m"], strict=True)]
        ts["est_l_e_m"] = np.array([p[0] for p in pe])
        ts["est_theta_d_rad"] = np.array([p[1] for p in pe])
    fresh = trajectory_metrics(ts, path.length_m, float(cfg["sim"]["dt_s"]),
                               estimated=estimated, track_offset_m=offset)
    return {**record, "metrics": {**record.get("metrics", {}), **fresh},
            "metrics_code_version": scorer if scorer is not None else code_version()}


def _read(path: Path, what: str, reader: Any) -> Any:
    """``reader(path)``, or a :class:`ConfigError` that names the file and what it is."""
    try:
        return reader(path)
    except (OSError, ValueError) as exc:  # a damaged JSON or Parquet file included
        raise ConfigError(f"{what} cannot be read ({path}): {exc}") from exc


def rescore_dir(out_dir: str | Path) -> RescoreResult:
    """Rescore every run of a results folder written by ``slipctl run``, ``sweep`` or
    ``demo``, then rewrite each rescored record and the metrics table (each file atomically).

    Everything is read and computed before anything is written: a missing or damaged file stops
    it with the folder as it was.

    Raises
    ------
    ConfigError
        If ``out_dir`` is not such a folder (no readable ``batch.json``), a listed run has no
        record, or a record or time series cannot be read.
    """
    out = Path(out_dir)
    batch_file = out / "batch.json"
    if not batch_file.is_file():
        raise ConfigError(f"{out} is not a results folder of slipctl run, sweep or demo "
                          f"(it has no batch.json)")
    batch = _read(batch_file, "the batch file", lambda f: json.loads(f.read_text()))
    if not isinstance(batch, dict) or not {"run_ids", "varying"} <= set(batch):
        raise ConfigError(f"{batch_file} lists no runs (keys run_ids and varying)")
    cases = batch.get("cases", {})
    scorer = code_version()  # hashes the source: once, not per run
    result = RescoreResult()
    plan: list[tuple[Path, dict[str, Any], bool]] = []  # record file, its record, rescored?
    for run_id in batch["run_ids"]:
        path = run_paths(out, run_id, "json")
        if not path.is_file():
            raise ConfigError(f"run {run_id} of {batch_file} has no record ({path})")
        rec = _read(path, f"the record of run {run_id}", read_record)
        series = run_paths(out, run_id)
        if rec.get("status") == "ok" and series.is_file():
            ts = _read(series, f"the time series of run {run_id}", read_timeseries)
            new = rescore_record(rec, ts, scorer)
            for key, value in new["metrics"].items():
                if key not in rec["metrics"] or not _same(rec["metrics"][key], value):
                    result.changed[key] = result.changed.get(key, 0) + 1
            plan.append((path, new, True))
            result.rescored += 1
        else:
            plan.append((path, rec, False))
            result.kept.append(run_id)
    records = []
    for run_id, (path, rec, rescored) in zip(batch["run_ids"], plan, strict=True):
        if rescored:
            write_record(path, rec)
            rec = read_record(path)  # as a resumed batch will see it
        records.append(dict(rec, case=cases.get(run_id, rec.get("case"))))
    write_metrics(out, records, batch["varying"])
    return result
