"""Atomic, resumable storage of run results.

Layout of an output directory::

    DIR/runs/<run_id>.parquet   time series of one run
    DIR/runs/<run_id>.json      its configuration, varying keys, metrics, versions, status
    DIR/metrics.csv             one row per run (varying config values + metrics)

Every file is written to a temporary name in the same directory and renamed into place, so an
interrupted batch never leaves a half-written file; a run whose JSON record exists is done and is
skipped when the batch is run again (resume by configuration hash).
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import subprocess
import tempfile
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        # mkstemp creates the file private (0600); give it the permissions of a normal file.
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def versions() -> dict[str, str]:
    """Versions of Python and of the packages a result depends on."""
    out = {"python": platform.python_version()}
    for pkg in ("slipctl", "numpy", "scipy", "casadi", "control", "filterpy", "opencv-python-headless"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def git_commit() -> str:
    """The git commit of the source tree, or ``"unknown"`` outside a checkout."""
    here = Path(__file__).resolve().parent
    try:
        res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return res.stdout.strip() if res.returncode == 0 else "unknown"


def write_timeseries(path: Path, ts: Mapping[str, np.ndarray]) -> None:
    """Write a time series as Parquet, atomically."""
    import pandas as pd

    buf = io.BytesIO()
    pd.DataFrame({k: np.asarray(v) for k, v in ts.items()}).to_parquet(buf, index=False)
    atomic_write_bytes(path, buf.getvalue())


def read_timeseries(path: Path) -> dict[str, np.ndarray]:
    """Read a time series written by :func:`write_timeseries`."""
    import pandas as pd

    df = pd.read_parquet(path)
    return {c: df[c].to_numpy() for c in df.columns}


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def write_record(path: Path, record: Mapping[str, Any]) -> None:
    """Write a run record as JSON, atomically."""
    atomic_write_text(path, json.dumps(_jsonable(dict(record)), indent=2, sort_keys=True))


def read_record(path: Path) -> dict[str, Any]:
    with path.open() as fh:
        return json.load(fh)


def write_csv(path: Path, rows: Iterable[Mapping[str, Any]], first: Iterable[str] = ()) -> None:
    """Write dict rows to CSV atomically; columns ``first`` lead, the rest follow in order seen."""
    rows = list(rows)
    cols: list[str] = list(first)
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r.get(k, "")) for k in cols})
    atomic_write_text(path, buf.getvalue())


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return "" if not np.isfinite(v) else f"{v:.6g}"
    return v
