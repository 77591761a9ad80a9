"""Ablation of the realistic plant: each realism feature alone and all together (docs/design.md §8).

The paper's side-slope traverse (experiments/configs/table2.toml: straight 1.07 m path, slopes
5, 7.5, 10°) with no control and with the paper's law fed by true slip (``truth``, an ideal bound)
and by the paper's camera (``mocap`` as the demo configures it). Plants: the quasi-static one,
the quasi-static one with one feature of the realistic plant switched on (with the realistic
plant's values), and the realistic one (all features). Prints a Markdown table of RMS distance
error [% of the path] and RMS orientation error [deg], mean over seeds and slopes, with the median
in brackets (a few runs of the law go unstable and dominate a mean), and writes every run's
metrics to a CSV.

    python benchmarks/plant_ablation.py [--seeds 5] [--workers 2] [--csv FILE]
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments.cli import packaged_config  # noqa: E402
from experiments.config import load_runs  # noqa: E402
from experiments.episode import run_episode  # noqa: E402
from sim.actuators import ActuatorConfig  # noqa: E402
from sim.slip_dynamics import WheelSoilConfig  # noqa: E402
from sim.terrain import SoilFieldConfig  # noqa: E402

WS, ACT, FIELD = WheelSoilConfig.testbed(), ActuatorConfig.testbed(), SoilFieldConfig.testbed()
QUASI = ["sim.plant='quasi_static'"]
PLANTS: dict[str, list[str]] = {
    "quasi-static": QUASI,
    "+ slip dynamics": QUASI + [f"sim.wheel_soil.relaxation_long_m={WS.relaxation_long_m}",
                                f"sim.wheel_soil.relaxation_lat_m={WS.relaxation_lat_m}",
                                f"sim.wheel_soil.sinkage_relaxation_m={WS.sinkage_relaxation_m}"],
    "+ combined slip, bulldozing": QUASI + ["sim.wheel_soil.combined_slip=true",
                                            "sim.wheel_soil.bulldozing=true"],
    "+ actuators": QUASI + [f"sim.actuators.{k}={getattr(ACT, k)}" for k in (
        "wheel_lag_s", "steer_lag_s", "steer_backlash_rad", "motor_stall_torque_Nm",
        "motor_no_load_radps", "steer_offset_std_rad")],
    "+ soil field": QUASI + [f"terrain.soil_field.std={FIELD.std}",
                             f"terrain.soil_field.correlation_length_m={FIELD.correlation_length_m}"],
    "realistic (all)": ["sim.plant='realistic'"],
}
FEEDS = {"no control": ["controller.kind='none'"],
         "law, truth": ["controller.kind='paper'", "estimator.kind='truth'"],
         "law, mocap": ["controller.kind='paper'"]}


def one(job: tuple[str, str, float, int]) -> dict[str, Any]:
    plant, feed, slope, seed = job
    over = PLANTS[plant] + FEEDS[feed] + [f"terrain.slope_deg={slope}", f"seed={seed}"]
    (spec,) = load_runs(packaged_config("table2.toml"), over)  # the overrides empty the grid
    m = run_episode(spec.config).metrics
    return {"plant": plant, "feed": feed, "slope_deg": slope, "seed": seed,
            **{k: m[k] for k in ("rms_distance_pct", "rms_orientation_deg", "path_completed",
                                 "traction_lost_fraction")}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--csv", default="results/plant_ablation.csv")
    args = ap.parse_args()
    jobs = [(p, f, s, seed) for p in PLANTS for f in FEEDS for s in (5.0, 7.5, 10.0)
            for seed in range(1, args.seeds + 1)]
    with ProcessPoolExecutor(args.workers) as ex:
        rows = list(ex.map(one, jobs))
    out = Path(args.csv)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    head = ["plant"] + [f"{f}: {q}" for f in FEEDS for q in ("dist. [%]", "orient. [deg]")]
    print(f"RMS errors, mean (median) over slopes 5/7.5/10° × {args.seeds} seeds; "
          "law on mocap as the demo configures the camera")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for p in PLANTS:
        cells = [p]
        for f in FEEDS:
            sel = [r for r in rows if r["plant"] == p and r["feed"] == f]
            for key in ("rms_distance_pct", "rms_orientation_deg"):
                v = np.array([r[key] for r in sel], dtype=float)
                v = v[np.isfinite(v)]
                cells.append(f"{v.mean():.2f} ({np.median(v):.2f})" if v.size else "–")
        print("| " + " | ".join(cells) + " |")
    done = [r["path_completed"] for r in rows]
    print(f"\nruns: {len(rows)}; path completed in {100 * np.mean(np.array(done) >= 1.0):.0f} % "
          f"of them (worst {100 * min(done):.0f} %); metrics per run in {out}")
    bad = [r for r in rows if not math.isfinite(r["rms_distance_pct"])]
    if bad:
        print(f"{len(bad)} runs without a finite distance error")


if __name__ == "__main__":
    main()
