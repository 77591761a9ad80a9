"""Sweep throughput: runs per second against worker count, local process pool and Dask.

Runs the same batch of short runs (the paper's scenario, ``--duration`` simulated seconds
each, ``--runs`` seeds) into fresh folders with

- this process alone (the baseline of the speed-ups),
- a local process pool of 1 and 2 workers,
- a Dask ``LocalCluster`` of 1 and 2 single-threaded workers,

``--repeats`` times each, and prints the median runs per second and the speed-up over the
baseline measured in the same run of this script. Pool and cluster start-up are timed apart
(a cluster is started once per size and reused for the repeats, as a user would keep one;
the pool is created per batch, as ``slipctl sweep`` does, so its figures include starting its
processes; this process and a new cluster's workers first run a warm-up batch, counted in the
cluster's start-up). Every batch must give the same
metrics as the baseline (the wall-clock metrics aside); the script fails otherwise.

The machine should be quiet: the figures are throughputs of the whole machine.

Usage::

    python benchmarks/bench_sweep.py [--runs 24] [--duration 8] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments.batch import is_wall_clock, prepare_batch, read_metrics, run_batch  # noqa: E402
from experiments.config import expand  # noqa: E402
from experiments.executors import (  # noqa: E402
    DaskExecutor,
    LocalPoolExecutor,
    SerialExecutor,
)


def timed_batch(batch, executor, root: Path, tag: str) -> tuple[float, object]:
    out = root / tag
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    result = run_batch(batch, out, executor=executor)
    elapsed = time.perf_counter() - t0
    assert not result.failed and not result.interrupted, tag
    return elapsed, read_metrics(out)


def same_metrics(a, b) -> bool:
    cols = [c for c in a.columns if not is_wall_clock(c) and not c.startswith("version.")]
    return a[cols].equals(b[cols])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=24, help="runs per batch (default 24)")
    ap.add_argument("--duration", type=float, default=8.0,
                    help="simulated seconds per run (default 8)")
    ap.add_argument("--repeats", type=int, default=3, help="batches per executor (default 3)")
    args = ap.parse_args(argv)

    specs = expand({"duration_s": args.duration, "terrain": {"slope_deg": 10.0},
                    "grid": {"seed": list(range(1, args.runs + 1))}})
    batch = prepare_batch(specs)
    warm = prepare_batch(expand({"duration_s": 0.5, "grid": {"seed": [10**6, 10**6 + 1]}}))
    root = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    print(f"{args.runs} runs of {args.duration:g} s simulated (paper's law, 10 deg), "
          f"{args.repeats} batches each; {os.cpu_count()} CPUs")
    rows = []
    try:
        times = []
        ref = None
        # Warm up this process too (imports, force table), as the cluster's workers are.
        timed_batch(warm, SerialExecutor(), root, "warm0")
        for k in range(args.repeats):
            t, table = timed_batch(batch, SerialExecutor(), root, f"serial{k}")
            times.append(t)
            ref = table if ref is None else ref
        base = statistics.median(times)
        rows.append(("this process", 1, base, "–"))
        for workers in (1, 2):
            times = []
            for k in range(args.repeats):
                t, table = timed_batch(batch, LocalPoolExecutor(workers), root, f"pool{workers}{k}")
                assert same_metrics(table, ref), "pool results differ"
                times.append(t)
            rows.append(("process pool", workers, statistics.median(times), "per batch"))
        for workers in (1, 2):
            t0 = time.perf_counter()
            ex = DaskExecutor(local_workers=workers)
            # Warm up: each fresh worker process imports the simulator on its first run.
            timed_batch(warm, ex, root, f"warm{workers}")
            start = time.perf_counter() - t0
            try:
                times = []
                for k in range(args.repeats):
                    t, table = timed_batch(batch, ex, root, f"dask{workers}{k}")
                    assert same_metrics(table, ref), "Dask results differ"
                    times.append(t)
            finally:
                ex.close()
            rows.append(("Dask LocalCluster", workers, statistics.median(times),
                         f"{start:.1f} s once"))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print()
    print("| executor | workers | batch time [s] | runs/s | speed-up vs this process | start-up |")
    print("|---|---|---|---|---|---|")
    for name, workers, t, start in rows:
        print(f"| {name} | {workers} | {t:.2f} | {args.runs / t:.2f} | {base / t:.2f} | {start} |")
    print("\nEvery batch gave the same metrics as the one run in this process.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
