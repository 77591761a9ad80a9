"""Run a batch of configurations: validated first, resumable, interruptible.

:func:`run_batch` does, in order:

1. validates every run configuration by building its objects
   (:func:`experiments.scenario.check_config`) — nothing runs unless every run can be built;
2. gives each run its identity (:func:`experiments.storage.run_identity`: configuration,
   content of the files it names, code version) and skips the runs already finished with that
   identity in the output folder (resume);
3. runs the rest on an executor (:mod:`experiments.executors`): each run computes its episode
   in a worker and sends back its record and tables, which this process writes atomically
   (``runs/<id>.parquet`` and further tables, then ``runs/<id>.json``, the mark of a finished
   run), so a remote worker needs no access to the output folder;
4. writes the merged metrics table ``metrics.csv`` and ``metrics.parquet``, and
   ``batch.json`` (the batch's run ids, varying keys and case labels, for reports).

The first Ctrl-C (SIGINT) stops the batch within a fraction of a second: pending runs are
cancelled, running ones abandoned (their worker processes terminated), every finished run
kept, the metrics table written for what finished; :attr:`BatchResult.interrupted` says so.
A second Ctrl-C leaves at once (exit status 130) without cleaning up.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from experiments.config import PATH_KEYS, RunSpec, config_hash, flatten_keys
from experiments.executors import Executor, SerialExecutor, make_executor
from experiments.storage import (
    atomic_write_bytes,
    code_version,
    file_hash,
    parquet_bytes,
    read_record,
    run_identity,
    source_hash,
    versions,
    write_csv,
    write_record,
)
from slipctl.errors import ConfigError

#: The leading metric columns of ``metrics.csv`` (the Table II quantities), in this order.
METRIC_COLUMNS = ("rms_distance_m", "rms_distance_pct", "final_distance_m", "final_distance_pct",
                  "rms_orientation_deg", "final_orientation_deg", "path_completed")

Progress = Callable[[int, int, int], None]  # (runs done, runs in the batch, runs failed)


def is_wall_clock(metric: str) -> bool:
    """Whether a metric measures computing time (step times, real-time factor): the one part
    of a run's results that depends on the machine and its load, not on the configuration."""
    return metric == "realtime_factor" or metric.endswith("_ms") or metric.startswith("wall_")


@dataclasses.dataclass(frozen=True)
class RunTask:
    """What a worker needs for one run (picklable)."""

    run_id: str
    config: dict[str, Any]
    varying: dict[str, Any]
    files: dict[str, str]
    code: dict[str, Any]
    case: str = ""


@dataclasses.dataclass
class BatchResult:
    """The outcome of :func:`run_batch`.

    ``records`` are the records of the finished runs (done now or before) in the order of the
    specs; ``total`` counts the distinct runs of the batch, ``skipped`` those found finished,
    ``failed`` the finished runs that raised; ``interrupted`` is true after a Ctrl-C.
    """

    records: list[dict[str, Any]]
    total: int
    skipped: int
    interrupted: bool
    out_dir: Path

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r.get("status") != "ok"]

    @property
    def done(self) -> int:
        return len(self.records)


# --- preparing ----------------------------------------------------------------------------


def prepare_out_dir(out_dir: str | Path) -> Path:
    """Create the output folder (and ``runs/``), or raise a one-line :class:`ConfigError`."""
    out = Path(out_dir)
    for p in (out, out / "runs"):
        if p.exists() and not p.is_dir():
            raise ConfigError(f"output path {p} is a file, not a folder")
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the output folder {out}: {exc.strerror or exc}") from None
    if not os.access(out / "runs", os.W_OK | os.X_OK):
        raise ConfigError(f"the output folder {out} is not writable")
    return out


def _describe(spec: RunSpec) -> str:
    if not spec.varying:
        return ""
    return " (" + ", ".join(f"{k} = {v!r}" for k, v in spec.varying.items()) + ")"


def validate_specs(specs: Sequence[RunSpec]) -> None:
    """Build every run's objects without running it; the first that cannot be built raises
    :class:`ConfigError` naming the run, the key and the valid range.

    Runs that differ only in their seed are built once (the seed does not decide validity; its
    own range is checked with the keys).
    """
    from experiments.scenario import check_config

    seen: set[str] = set()
    for i, spec in enumerate(specs):
        key = config_hash({k: v for k, v in spec.config.items() if k != "seed"})
        if key in seen:
            continue
        seen.add(key)
        try:
            check_config(spec.config)
        except ConfigError as exc:
            where = f"run {i + 1} of {len(specs)}{_describe(spec)}: " if len(specs) > 1 else ""
            raise ConfigError(f"{where}{exc}") from None


def _files_of(config: Mapping[str, Any], cache: dict[str, str]) -> dict[str, str]:
    flat = flatten_keys(config)
    files = {}
    for key in PATH_KEYS:
        path = flat.get(key)
        if isinstance(path, str) and path:
            if path not in cache:
                try:
                    cache[path] = file_hash(path)
                except OSError as exc:
                    raise ConfigError(f"'{key}' = {path!r} cannot be read: "
                                      f"{exc.strerror or exc}") from None
            files[path] = cache[path]
    return files


@dataclasses.dataclass(frozen=True)
class Batch:
    """Validated runs with their identities, ready to run (:func:`prepare_batch`)."""

    tasks: list[RunTask]
    varying: list[str]


def prepare_batch(specs: Sequence[RunSpec]) -> Batch:
    """Validate every run and give each its identity; raises :class:`ConfigError` first."""
    return Batch(make_tasks(specs), varying_keys(specs))


def make_tasks(specs: Sequence[RunSpec]) -> list[RunTask]:
    """Validate the specs and give each distinct run its identity (first occurrence kept)."""
    validate_specs(specs)
    code = code_version()
    cache: dict[str, str] = {}
    tasks: dict[str, RunTask] = {}
    for spec in specs:
        files = _files_of(spec.config, cache)
        run_id = run_identity(spec.config, files, code)
        if run_id not in tasks:
            tasks[run_id] = RunTask(run_id, spec.config, dict(spec.varying), files, code,
                                    spec.case)
    return list(tasks.values())


# --- one run (in a worker) -----------------------------------------------------------------


_WORKER_SOURCE: list[str] = []


def _worker_source_hash() -> str:
    if not _WORKER_SOURCE:
        _WORKER_SOURCE.append(source_hash())
    return _WORKER_SOURCE[0]


def execute_run(task: RunTask) -> dict[str, Any]:
    """Run one episode and return its record and its tables as Parquet bytes.

    A run that raises gives a record with ``status = "error"`` and the traceback; a worker whose
    code differs from the batch's refuses to run (the results would not be those of the id).
    """
    from experiments.episode import run_episode

    record: dict[str, Any] = {
        "run_id": task.run_id, "case": task.case, "varying": task.varying, "config": task.config,
        "seed": task.config.get("seed"), "files": task.files, "code_version": task.code,
        "git_commit": task.code.get("git_commit"), "versions": versions(),
        "host": os.uname().nodename, "pid": os.getpid()}
    tables: dict[str, bytes] = {}
    t0 = time.perf_counter()
    here = _worker_source_hash()
    if here != task.code.get("source_sha256"):
        record.update(status="error", metrics={},
                      traceback=f"this worker runs other code (source hash {here[:12]}, the "
                                f"batch's is {str(task.code.get('source_sha256'))[:12]}): "
                                f"install the same version on every worker\n")
        return {"record": record, "tables": tables}
    try:
        result = run_episode(task.config)
        tables[""] = parquet_bytes(result.timeseries)
        for name, table in result.tables.items():
            tables[name] = parquet_bytes(table)
        record.update(status="ok", metrics=result.metrics)
    except Exception:  # a crashing run is recorded and the batch goes on
        record.update(status="error", metrics={}, traceback=traceback.format_exc())
    record["wall_time_s"] = time.perf_counter() - t0
    return {"record": record, "tables": tables}


def run_paths(out_dir: Path, run_id: str, table: str = "") -> Path:
    """Where a run's time series (``table = ""``), further table or record (``"json"``) is."""
    runs = Path(out_dir) / "runs"
    if table == "json":
        return runs / f"{run_id}.json"
    return runs / (f"{run_id}.parquet" if not table else f"{run_id}.{table}.parquet")


def _store(out: Path, output: Mapping[str, Any]) -> dict[str, Any]:
    record = dict(output["record"])
    for name, data in output["tables"].items():
        atomic_write_bytes(run_paths(out, record["run_id"], name), data)
    path = run_paths(out, record["run_id"], "json")
    write_record(path, record)
    return read_record(path)  # as a resumed batch will see it


def _failed_record(task: RunTask, text: str) -> dict[str, Any]:
    return {"record": {"run_id": task.run_id, "case": task.case, "varying": task.varying,
                       "config": task.config,
                       "seed": task.config.get("seed"), "files": task.files,
                       "code_version": task.code, "git_commit": task.code.get("git_commit"),
                       "versions": versions(), "status": "error", "metrics": {},
                       "traceback": text},
            "tables": {}}


# --- Ctrl-C ----------------------------------------------------------------------------------


def _leave_now(signum: int, frame: Any) -> None:
    os.write(2, b"\nslipctl: interrupted again, leaving now\n")
    for child in multiprocessing.active_children():
        child.kill()
    os._exit(130)


@contextmanager
def leave_on_sigint() -> Iterator[None]:
    """While inside: a SIGINT kills this process's children and leaves at once (status 130).

    For clean-up after a first Ctrl-C (closing a cluster, say), so a second one never hangs.
    Nothing changes where SIGINT is ignored (a job started in the background, ``nohup``).
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) == signal.SIG_IGN):
        yield
        return
    old = signal.signal(signal.SIGINT, _leave_now)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextmanager
def _sigint(stop: threading.Event, interrupt_main: bool) -> Iterator[None]:
    """First SIGINT: set ``stop`` (and raise KeyboardInterrupt in this thread when the runs
    execute here); a second SIGINT while inside: leave at once (:func:`leave_on_sigint`).
    Where SIGINT is ignored (a background job), it stays ignored."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) == signal.SIG_IGN):
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        if stop.is_set():
            _leave_now(signum, frame)
        stop.set()
        if interrupt_main:
            raise KeyboardInterrupt

    old = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


# --- the batch -------------------------------------------------------------------------------


def run_batch(specs: Sequence[RunSpec] | Batch, out_dir: str | Path, *, workers: int = 1,
              executor: Executor | None = None, resume: bool = True,
              progress: Progress | None = None,
              log: Callable[[str], None] | None = None) -> BatchResult:
    """Validate, then run every spec not finished yet, then write the metrics table.

    Parameters
    ----------
    specs
        The runs (e.g. from :func:`experiments.config.load_runs`), or a :class:`Batch`
        already prepared from them.
    out_dir
        Output folder (created).
    workers
        Size of the local process pool when no ``executor`` is given (1: in this process).
    executor
        Where to run (:mod:`experiments.executors`); not closed here.
    resume
        Skip runs whose record with the same identity says they finished ``ok``.
    progress
        Called with (done, total, failed) as runs finish.
    log
        Called with a line to show the user (how many runs are skipped as already done).

    Raises
    ------
    ConfigError
        Before any run, if a run cannot be built or the output folder cannot be used.
    """
    batch = specs if isinstance(specs, Batch) else prepare_batch(specs)
    tasks = batch.tasks
    out = prepare_out_dir(out_dir)
    finished: dict[str, dict[str, Any]] = {}
    todo = []
    for task in tasks:
        path = run_paths(out, task.run_id, "json")
        if resume and path.exists():
            try:
                rec = read_record(path)
            except (OSError, ValueError):
                rec = {}
            if rec.get("status") == "ok":
                finished[task.run_id] = rec
                continue
        todo.append(task)
    skipped = len(finished)
    if log is not None and resume and tasks:
        log(f"skipping {skipped} of {len(tasks)} runs already done in {out} (same "
            f"configuration, files and code); {len(todo)} to run")
    failed = 0
    if progress:
        progress(len(finished), len(tasks), failed)
    by_id = {t.run_id: t for t in todo}

    def on_done(run_id: str, ok: bool, value: Any) -> None:
        nonlocal failed
        output = value if ok else _failed_record(by_id[run_id], value)
        rec = _store(out, output)
        finished[run_id] = rec
        failed += rec.get("status") != "ok"
        if progress:
            progress(len(finished), len(tasks), failed)

    import pandas  # noqa: F401  (needed for the metrics table; imported now, not after a Ctrl-C)

    own = executor is None
    ex = executor if executor is not None else make_executor(workers)
    stop = threading.Event()
    completed = True
    try:
        with _sigint(stop, interrupt_main=isinstance(ex, SerialExecutor)):
            try:
                completed = ex.run(execute_run, [(t.run_id, t) for t in todo], on_done, stop)
            except KeyboardInterrupt:
                stop.set()
                completed = False
            # The table describes this batch: its varying values and case labels.
            records = [dict(finished[t.run_id], varying=t.varying, case=t.case)
                       for t in tasks if t.run_id in finished]
            write_metrics(out, records, batch.varying)
            atomic_write_bytes(out / "batch.json", json.dumps(
                {"varying": batch.varying, "run_ids": [t.run_id for t in tasks],
                 "cases": {t.run_id: t.case for t in tasks if t.case}}, indent=1).encode())
    finally:
        if own:
            ex.close()
    return BatchResult(records, len(tasks), skipped, not completed or stop.is_set(), out)


# --- the metrics table ---------------------------------------------------------------------


def varying_keys(specs: Sequence[RunSpec]) -> list[str]:
    """The varying keys of a batch in the order they first appear."""
    keys: list[str] = []
    for s in specs:
        keys += [k for k in s.varying if k not in keys]
    return keys


def _cell(v: Any) -> Any:
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v, sort_keys=True)
    if v is None:
        return math.nan
    return v


def metrics_rows(records: Sequence[Mapping[str, Any]], varying: Sequence[str]
                 ) -> tuple[list[dict[str, Any]], list[str]]:
    """Rows of the metrics table and its columns, in a fixed order: ``run_id, status``, the
    varying keys (batch order), the Table II metrics (:data:`METRIC_COLUMNS`), the other
    metrics (sorted), ``seed, error``, the full configuration as ``config.<key>`` (sorted),
    then the code version and package versions."""
    rows = []
    has_case = any(r.get("case") for r in records)
    metric_keys: set[str] = set()
    config_keys: set[str] = set()
    version_keys: set[str] = set()
    for rec in records:
        flat = flatten_keys(rec.get("config", {}))
        metrics = rec.get("metrics") or {}
        metric_keys |= set(metrics)
        config_keys |= set(flat)
        version_keys |= set(rec.get("versions") or {})
        tb = (rec.get("traceback") or "").strip().splitlines()
        code = rec.get("code_version") or {}
        row: dict[str, Any] = {"run_id": rec["run_id"], "status": rec.get("status", "")}
        if has_case:
            row["case"] = rec.get("case", "")
        row.update({k: _cell(rec.get("varying", {}).get(k, flat.get(k))) for k in varying})
        row.update({k: _cell(v) for k, v in metrics.items()})
        row["seed"] = rec.get("config", {}).get("seed")
        row["error"] = tb[-1] if rec.get("status") != "ok" and tb else ""
        row.update({f"config.{k}": _cell(v) for k, v in flat.items()})
        row.update({"git_commit": rec.get("git_commit", ""), "git_dirty": code.get("git_dirty"),
                    "source_sha256": code.get("source_sha256", ""),
                    "files": json.dumps(rec.get("files") or {}, sort_keys=True)})
        row.update({f"version.{k}": v for k, v in (rec.get("versions") or {}).items()})
        rows.append(row)
    lead = [c for c in METRIC_COLUMNS if c in metric_keys] if records else list(METRIC_COLUMNS)
    cols = ["run_id", "status"] + (["case"] if has_case else [])
    cols += list(varying)
    cols += [c for c in [*lead, *sorted(metric_keys - set(lead)), "seed", "error"]
             if c not in cols]
    cols += sorted(f"config.{k}" for k in config_keys)
    cols += ["git_commit", "git_dirty", "source_sha256", "files"]
    cols += sorted(f"version.{k}" for k in version_keys)
    return rows, cols


def write_metrics(out_dir: Path, records: Sequence[Mapping[str, Any]],
                  varying: Sequence[str]) -> None:
    """Write ``metrics.csv`` and ``metrics.parquet`` (same rows and columns), atomically."""
    rows, cols = metrics_rows(records, varying)
    write_csv(out_dir / "metrics.csv", rows, first=cols)
    atomic_write_bytes(out_dir / "metrics.parquet", _table_parquet(rows, cols))


def _table_parquet(rows: Sequence[Mapping[str, Any]], cols: Sequence[str]) -> bytes:
    import io

    import pandas as pd

    data = {}
    for c in cols:
        vals = [r.get(c, None) for r in rows]
        numeric = all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))
                      for v in vals)
        flags = all(v is None or isinstance(v, bool) for v in vals)
        if numeric:
            data[c] = pd.array([math.nan if v is None else float(v) if isinstance(v, float)
                                else v for v in vals],
                               dtype="float64" if any(isinstance(v, float) or v is None
                                                      for v in vals) else "int64")
        elif flags:
            data[c] = pd.array(vals, dtype="boolean")
        else:
            data[c] = pd.array(["" if v is None or (isinstance(v, float) and math.isnan(v))
                                else str(v) for v in vals], dtype="string")
    buf = io.BytesIO()
    pd.DataFrame(data, columns=list(cols)).to_parquet(buf, index=False)
    return buf.getvalue()


def read_metrics(out_dir: str | Path) -> Any:
    """The metrics table of an output folder as a pandas DataFrame."""
    import pandas as pd

    return pd.read_parquet(Path(out_dir) / "metrics.parquet")
