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
import functools
import hashlib
import importlib.util
import io
import json
import os
import platform
import subprocess
import tempfile
from collections.abc import Iterable, Mapping, Sequence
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


def _git(*args: str) -> str | None:
    here = Path(__file__).resolve().parent
    try:
        res = subprocess.run(["git", *args], cwd=here, capture_output=True, text=True,
                             timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def git_commit() -> str:
    """The git commit of the source tree, or ``"unknown"`` outside a checkout."""
    return _git("rev-parse", "HEAD") or "unknown"


#: The packages whose source makes up the code version of a result.
CODE_PACKAGES = ("slipctl", "estimation", "sim", "experiments")


def source_hash(packages: Sequence[str] = CODE_PACKAGES) -> str:
    """SHA-256 over the Python source of ``packages`` (relative path and content of every
    ``.py`` file), as installed or checked out, committed or not."""
    h = hashlib.sha256()
    for name in packages:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.submodule_search_locations:
            h.update(f"{name}: missing\n".encode())
            continue
        root = Path(list(spec.submodule_search_locations)[0])
        for f in sorted(root.rglob("*.py")):
            if "__pycache__" in f.parts:
                continue
            h.update(f"{name}/{f.relative_to(root).as_posix()}\n".encode())
            h.update(f.read_bytes())
    return h.hexdigest()


@functools.lru_cache(maxsize=1)
def code_version() -> dict[str, Any]:
    """What code produced a result.

    ``source_sha256`` (:func:`source_hash`) identifies the code a run depends on, and it is the
    part of a run's identity; the package version, git commit and whether the checkout had
    uncommitted changes (``git_dirty``, None outside a checkout) are recorded beside it. A git
    commit alone would not do: an editable install with uncommitted changes runs code that no
    commit names, and an installed package has no commit at all.
    """
    try:
        version = metadata.version("slipctl")
    except metadata.PackageNotFoundError:
        version = "not installed"
    status = _git("status", "--porcelain", "--untracked-files=no", "--",
                  *(f":(top){p}" for p in CODE_PACKAGES))
    commit = git_commit()
    return {"slipctl": version, "git_commit": commit,
            "git_dirty": None if status is None or commit == "unknown" else bool(status),
            "source_sha256": source_hash()}


def file_hash(path: str | Path) -> str:
    """SHA-256 of a file's content."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def run_identity(config: Mapping[str, Any], files: Mapping[str, str], code: Mapping[str, Any]
                 ) -> str:
    """The id of a run: a hash of its resolved configuration, the content hashes of the files
    it names (``files``: path → SHA-256) and the code version (package version and source
    hash). Two runs with the same id give the same results."""
    key = {"config": config, "files": dict(sorted(files.items())),
           "code": {"slipctl": code.get("slipctl"), "source_sha256": code.get("source_sha256")}}
    text = json.dumps(_jsonable(key), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def parquet_bytes(ts: Mapping[str, np.ndarray]) -> bytes:
    """A table of equal-length columns as the bytes of a Parquet file."""
    import pandas as pd

    buf = io.BytesIO()
    pd.DataFrame({k: np.asarray(v) for k, v in ts.items()}).to_parquet(buf, index=False)
    return buf.getvalue()


def write_timeseries(path: Path, ts: Mapping[str, np.ndarray]) -> None:
    """Write a time series as Parquet, atomically."""
    atomic_write_bytes(path, parquet_bytes(ts))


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
