"""Do the paper's gains matter? The law with [I Table I]'s gains against the law with k1–k6 = 0.

The paper's side-slope traverse (experiments/configs/table2.toml), slopes 5, 7.5, 10°, on the
realistic and on the quasi-static plant, fed by true slip (``truth``) and by the paper's camera
(``mocap`` as the demo configures it). With all six gains zero the law keeps only its
feedforward: every wheel steered along the path against its own measured slip angle [I eq 10]
and driven by [I eqs 12–16]. Prints RMS distance and orientation errors (mean and median over
seeds and slopes) and the ratio zero gains / Table I gains.

    python benchmarks/plant_gains.py [--seeds 10] [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments.cli import packaged_config  # noqa: E402
from experiments.config import load_runs  # noqa: E402
from experiments.episode import run_episode  # noqa: E402

ZERO = [f"controller.gains.k{i}=0.0" for i in range(1, 7)]
PLANTS = {"realistic": ["sim.plant='realistic'"], "quasi-static": ["sim.plant='quasi_static'"]}
FEEDS = {"truth": ["estimator.kind='truth'"], "mocap": []}


def one(job: tuple[str, str, bool, float, int]) -> dict[str, Any]:
    plant, feed, zero, slope, seed = job
    over = (PLANTS[plant] + FEEDS[feed] + (ZERO if zero else [])
            + ["controller.kind='paper'", f"terrain.slope_deg={slope}", f"seed={seed}"])
    (spec,) = load_runs(packaged_config("table2.toml"), over)
    m = run_episode(spec.config).metrics
    return {"plant": plant, "feed": feed, "zero": zero, "dist": m["rms_distance_pct"],
            "orient": m["rms_orientation_deg"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    jobs = [(p, f, z, s, seed) for p in PLANTS for f in FEEDS for z in (False, True)
            for s in (5.0, 7.5, 10.0) for seed in range(1, args.seeds + 1)]
    with ProcessPoolExecutor(args.workers) as ex:
        rows = list(ex.map(one, jobs))
    print(f"the paper's law, slopes 5/7.5/10° × {args.seeds} seeds: RMS distance [% of path] and "
          "orientation [deg], mean (median)")
    print("| plant | slip fed back | Table I gains: dist. | orient. | k1–k6 = 0: dist. | orient. "
          "| ratio of mean dist. (median) |")
    print("|---|---|---|---|---|---|---|")
    for p in PLANTS:
        for f in FEEDS:
            cell = {}
            for z in (False, True):
                sel = [r for r in rows if r["plant"] == p and r["feed"] == f and r["zero"] == z]
                cell[z] = {k: np.array([r[k] for r in sel]) for k in ("dist", "orient")}
            g, o = cell[False], cell[True]

            def fmt(v: np.ndarray) -> str:
                return f"{v.mean():.2f} ({np.median(v):.2f})"

            ratio = o["dist"].mean() / g["dist"].mean()
            ratio_med = np.median(o["dist"]) / np.median(g["dist"])
            print(f"| {p} | {f} | {fmt(g['dist'])} | {fmt(g['orient'])} | {fmt(o['dist'])} | "
                  f"{fmt(o['orient'])} | {ratio:.2f} ({ratio_med:.2f}) |")


if __name__ == "__main__":
    main()
