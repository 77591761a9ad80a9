"""Closed-loop evaluation of the NMPC against the paper's law and no control.

Scenarios (each over ``--seeds`` seeds): the paper's straight side-slope traverse at 5, 7.5 and
10°; an arc (radius 1.5 m, turning up the slope) and an S-curve (a polyline with rounded
corners) across the slope at 10°; the straight traverse at 15 and 20°. Controllers: no control,
the paper's law, the NMPC with held slip and with predicted slip. The estimator and the plant
are whatever the configuration gives (``--set estimator.kind=ekf`` etc.); every table names them.

Prints one Markdown table per scenario group with, per controller: mean RMS distance error,
mean RMS orientation error, worst path completion, fallback fraction, NMPC step time, and the
checks of the acceptance criteria (RMS distance ≤ half the law's, orientation lower, completes
every path the law completes, never worse than no control, limits kept).

Run: ``python benchmarks/eval_nmpc.py --seeds 10 [--set key=value ...]``.
"""

from __future__ import annotations

import argparse  # noqa: E402
import math  # noqa: E402

import _common  # noqa: F401  (one thread per pool, repository on sys.path)
import numpy as np  # noqa: E402

from experiments.config import expand  # noqa: E402
from experiments.episode import run_episode  # noqa: E402

SCENARIOS = {
    "straight 5°": {"terrain": {"slope_deg": 5.0}},
    "straight 7.5°": {"terrain": {"slope_deg": 7.5}},
    "straight 10°": {"terrain": {"slope_deg": 10.0}},
    "arc up the slope 10°": {"terrain": {"slope_deg": 10.0},
                             "path": {"kind": "arc", "radius_m": 1.5, "length_m": 1.5},
                             "duration_s": 120.0},
    "S-curve 10°": {"terrain": {"slope_deg": 10.0},
                    "path": {"kind": "polyline", "corner_radius_m": 0.4,
                             "points": [[0.0, 0.0], [0.5, 0.0], [0.9, 0.35], [1.4, 0.35]]},
                    "duration_s": 120.0},
    "straight 15°": {"terrain": {"slope_deg": 15.0}},
    "straight 20°": {"terrain": {"slope_deg": 20.0}},
}
CONTROLLERS = {
    "none": {"controller": {"kind": "none"}},
    "paper": {"controller": {"kind": "paper"}},
    "nmpc hold": {"controller": {"kind": "nmpc", "nmpc": {"slip_mode": "hold"}}},
    "nmpc predict": {"controller": {"kind": "nmpc",
                                    "nmpc": {"slip_mode": "predict", "solver": "ipopt",
                                             "time_budget_s": 2.0}}},
}


def _limits_kept(ts: dict[str, np.ndarray], lim_steer: float, lim_omega: float) -> bool:
    steer = np.stack([ts[f"cmd_steer{w}_rad"] for w in (1, 2, 3, 4)])
    omega = np.stack([ts[f"cmd_omega{w}_radps"] for w in (1, 2, 3, 4)])
    return bool(np.all(np.abs(steer) <= lim_steer + 1e-9) and np.all(omega >= -1e-9)
                and np.all(omega <= lim_omega + 1e-9))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--set", action="append", default=[], help="config override key=value")
    ap.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    ap.add_argument("--controllers", nargs="*", default=list(CONTROLLERS))
    args = ap.parse_args()
    for name in args.scenarios:
        results: dict[str, list[dict[str, float]]] = {}
        est = plant = ""
        for ctrl in args.controllers:
            results[ctrl] = []
            for seed in range(1, args.seeds + 1):
                base = {**SCENARIOS[name], "seed": seed}
                base = {**base, "controller": CONTROLLERS[ctrl]["controller"]}
                spec = expand(base, args.set)[0]
                cfg = spec.config
                est = cfg["estimator"]["kind"]
                plant = cfg["sim"]["slip_model"]
                res = run_episode(cfg)
                m = dict(res.metrics)
                from experiments.scenario import build_scenario

                rover = build_scenario(cfg).rover
                m["limits_kept"] = float(_limits_kept(res.timeseries, rover.steer_limit_rad,
                                                      rover.omega_limit_radps))
                results[ctrl].append(m)
        print(f"\n### {name} — estimator {est}, plant {plant}, {args.seeds} seeds\n")
        print("| controller | RMS dist. [mm] | RMS orient. [deg] | path done (min) | "
              "fallback | step median / p99 [ms] | limits kept |")
        print("|---|---|---|---|---|---|---|")
        for ctrl, ms in results.items():
            def mean(k: str, ms: list[dict[str, float]] = ms) -> float:
                return float(np.mean([m[k] for m in ms]))
            step = (f"{mean('solve_time_median_ms'):.2f} / {mean('solve_time_p99_ms'):.2f}"
                    if "solve_time_median_ms" in ms[0] else "")
            print(f"| {ctrl} | {1e3 * mean('rms_distance_m'):.2f} | "
                  f"{mean('rms_orientation_deg'):.2f} | "
                  f"{min(m['path_completed'] for m in ms):.2f} | "
                  f"{mean('fallback_frac') if 'fallback_frac' in ms[0] else math.nan:.3f} | "
                  f"{step} | {all(m['limits_kept'] for m in ms)} |")
        if "paper" in results:
            law = results["paper"]
            for ctrl in [c for c in results if c.startswith("nmpc")]:
                ms = results[ctrl]
                half = all(a["rms_distance_m"] <= 0.5 * b["rms_distance_m"]
                           for a, b in zip(ms, law, strict=True))
                orient = all(a["rms_orientation_deg"] < b["rms_orientation_deg"]
                             for a, b in zip(ms, law, strict=True))
                done = all(a["path_completed"] >= b["path_completed"] - 1e-9
                           for a, b in zip(ms, law, strict=True))
                none_ok = "none" not in results or all(
                    a["rms_distance_m"] <= b["rms_distance_m"]
                    for a, b in zip(ms, results["none"], strict=True))
                print(f"\n{ctrl}: RMS ≤ ½ law on every run: {half}; orientation lower: {orient}; "
                      f"completes what the law completes: {done}; never worse than none: "
                      f"{none_ok}")


if __name__ == "__main__":
    main()
