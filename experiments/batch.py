"""Run a batch of configurations locally, resumably, one process per worker."""

from __future__ import annotations

import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from experiments.config import RunSpec
from experiments.episode import run_episode
from experiments.storage import git_commit, read_record, versions, write_csv, write_record, write_timeseries

METRIC_COLUMNS = ("rms_distance_m", "rms_distance_pct", "final_distance_m", "final_distance_pct",
                  "rms_orientation_deg", "final_orientation_deg", "path_completed")


def _run_one(spec: RunSpec, out_dir: str, commit: str) -> dict[str, Any]:
    runs = Path(out_dir) / "runs"
    record: dict[str, Any] = {"run_id": spec.run_id, "varying": spec.varying,
                              "config": spec.config, "versions": versions(), "git_commit": commit}
    try:
        result = run_episode(spec.config)
        write_timeseries(runs / f"{spec.run_id}.parquet", result.timeseries)
        for name, table in result.tables.items():
            write_timeseries(runs / f"{spec.run_id}.{name}.parquet", table)
        record.update(status="ok", metrics=result.metrics)
    except Exception:  # a crashing run is recorded and the batch goes on
        record.update(status="error", metrics={}, traceback=traceback.format_exc())
    write_record(runs / f"{spec.run_id}.json", record)
    return record


def run_batch(specs: Sequence[RunSpec], out_dir: str | Path, *, workers: int = 1,
              resume: bool = True,
              progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """Run every spec (skipping those already recorded when ``resume``) and write metrics.csv.

    Returns the run records in the order of ``specs``.
    """
    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    commit = git_commit()
    records: dict[str, dict[str, Any]] = {}
    todo = []
    for spec in specs:
        path = out / "runs" / f"{spec.run_id}.json"
        if resume and path.exists():
            rec = read_record(path)
            if rec.get("status") == "ok":
                records[spec.run_id] = rec
                continue
        todo.append(spec)
    done = len(specs) - len(todo)
    if progress:
        progress(done, len(specs))
    if workers <= 1 or len(todo) <= 1:
        for spec in todo:
            records[spec.run_id] = _run_one(spec, str(out), commit)
            done += 1
            if progress:
                progress(done, len(specs))
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(_run_one, s, str(out), commit): s for s in todo}
            for fut in as_completed(futures):
                spec = futures[fut]
                records[spec.run_id] = fut.result()
                done += 1
                if progress:
                    progress(done, len(specs))
    ordered = [records[s.run_id] for s in specs]
    write_metrics_csv(out / "metrics.csv", ordered)
    return ordered


def write_metrics_csv(path: Path, records: Sequence[dict[str, Any]]) -> None:
    """One row per run: run id, status, the varying config values, then the metrics."""
    rows = []
    varying_keys: list[str] = []
    for rec in records:
        varying_keys += [k for k in rec["varying"] if k not in varying_keys]
    for rec in records:
        row: dict[str, Any] = {"run_id": rec["run_id"], "status": rec["status"]}
        row.update({k: rec["varying"].get(k, "") for k in varying_keys})
        row.update(rec.get("metrics", {}))
        rows.append(row)
    write_csv(path, rows, first=["run_id", "status", *varying_keys, *METRIC_COLUMNS])
