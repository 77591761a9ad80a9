"""A 200-run sweep on a local process pool and on a Dask LocalCluster: the same results.

The sweep crosses two cases (the paper's law and no control, true slip) with five side slopes
(0-20 deg) and 20 Latin-hypercube samples of the law's gain k1 and of the seed: 2 x 5 x 20 =
200 runs of ``--duration`` simulated seconds on the default (realistic) plant. It runs twice
through the command line, ``slipctl sweep --workers N`` and ``slipctl sweep --local-cluster N``,
into fresh folders, and then checks that the two metrics tables agree number for number (the
metrics that time the computer aside, :func:`experiments.batch.is_wall_clock`), that the two
folders hold the same files, and that every time series is the same to the bit. It prints the
wall time of each sweep (a cluster's start-up included) and fails when anything differs.

The CI test ``tests/test_sweep_executors.py`` runs a 16-run version of this sweep on every
executor; this script is the full-size check.

Usage::

    python benchmarks/sweep_200.py [--duration 5] [--workers 2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from experiments.batch import is_wall_clock, read_metrics  # noqa: E402
from experiments.cli import main as slipctl  # noqa: E402
from experiments.storage import read_timeseries  # noqa: E402

SPEC = '''
name = "two hundred runs"
description = "The paper's law and no control on 0-20 deg, 20 LHS samples of k1 and the seed."
base = "{base}"
[set]
duration_s = {duration}
"estimator.kind" = "truth"
[[axes]]
path = "terrain.slope_deg"
values = [0.0, 5.0, 10.0, 15.0, 20.0]
[sample]
method = "lhs"
n = 20
seed = 200
[sample.bounds]
"controller.gains.k1" = [1.0, 50.0]
seed = [0, 100000]
[[cases]]
label = "paper's law"
"controller.kind" = "paper"
[[cases]]
label = "no control"
"controller.kind" = "none"
'''


def _same(x: np.ndarray, y: np.ndarray) -> bool:
    """Equal element by element, a NaN (a sample a sensor did not give) equal to a NaN."""
    nan_ok = x.dtype.kind in "fc" and y.dtype.kind in "fc"
    return bool(np.array_equal(x, y, equal_nan=nan_ok))


def differences(a: Path, b: Path) -> list[str]:
    """What differs between two sweep folders (empty when they agree)."""
    ta, tb = read_metrics(a), read_metrics(b)
    if list(ta.columns) != list(tb.columns):
        return ["the metrics tables have different columns"]
    cols = [c for c in ta.columns if not is_wall_clock(c) and not c.startswith("version.")]
    found = [f"metric {c} differs" for c in cols if not ta[c].equals(tb[c])]
    files = sorted(p.name for p in (a / "runs").iterdir())
    if files != sorted(p.name for p in (b / "runs").iterdir()):
        return [*found, "the run folders hold different files"]
    for name in files:
        if name.endswith(".parquet"):
            sa, sb = read_timeseries(a / "runs" / name), read_timeseries(b / "runs" / name)
            if sa.keys() != sb.keys() or not all(_same(sa[k], sb[k]) for k in sa):
                found.append(f"time series {name} differs")
    return found


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=5.0,
                    help="simulated seconds per run (default 5)")
    ap.add_argument("--workers", type=int, default=2,
                    help="pool processes and cluster workers (default 2)")
    ap.add_argument("--keep", type=Path, default=None,
                    help="write the two sweeps here and keep them (default: a temporary folder)")
    args = ap.parse_args(argv)

    root = args.keep or Path(tempfile.mkdtemp(prefix="sweep-200-"))
    root.mkdir(parents=True, exist_ok=True)
    base = Path(__file__).resolve().parent.parent / "experiments" / "configs" / "table2.toml"
    spec = root / "sweep_200.toml"
    spec.write_text(SPEC.format(base=base.as_posix(), duration=args.duration))
    n = str(args.workers)
    rows = []
    try:
        for label, flags in (("process pool", ["--workers", n]),
                             ("Dask LocalCluster", ["--local-cluster", n])):
            out = root / label.split()[0].lower()
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            rc = slipctl(["sweep", str(spec), "--out", str(out), "--quiet", "--no-resume",
                          *flags])
            elapsed = time.perf_counter() - t0
            if rc != 0:
                print(f"{label}: slipctl sweep exited with status {rc}", file=sys.stderr)
                return 1
            table = read_metrics(out)
            rows.append((label, out, elapsed, len(table), int((table["status"] == "ok").sum())))
        found = differences(rows[0][1], rows[1][1])
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    print(f"{rows[0][3]} runs of {args.duration:g} s simulated, {args.workers} workers; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the end")
    print()
    print("| executor | workers | runs ok | wall time [s] | runs/s |")
    print("|---|---|---|---|---|")
    for label, _, elapsed, total, ok in rows:
        print(f"| {label} | {args.workers} | {ok} of {total} | {elapsed:.1f} | "
              f"{total / elapsed:.2f} |")
    print()
    if found:
        print("The two sweeps differ:\n  " + "\n  ".join(found[:20]))
        return 1
    print("Both sweeps gave the same metrics table (wall-clock metrics aside), the same files "
          "and the same time series, bit for bit.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
