"""Accuracy of the trace-imprint pipeline on rendered images: a Markdown error table.

Grid s ∈ {0, 0.1, …, 0.6} × β ∈ {0, 5, 10, 20, 30}°, default noise and light, Ding's wheel
Wh2, for a nadir camera and for a 10° tilted camera corrected by its known homography. Each
cell is the largest absolute error over ``--seeds`` renders (different noise and lug phase).
Targets: |Δs| ≤ 0.02 and |Δβ| ≤ 1° (nadir), 1.5× that when tilted; the trace paper reports
0.03 and 3° [T Sec. VI].

    python benchmarks/imprint_accuracy.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import math

import cv2
import numpy as np

from estimation.trace_imprint import ImprintEstimator
from sim.imprint import render_imprint
from slipctl.params import WheelParams

SLIPS = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
BETAS_DEG = [0.0, 5.0, 10.0, 20.0, 30.0]


def run_grid(tilt_deg: float, seeds: int, wheel: WheelParams) -> tuple[np.ndarray, np.ndarray,
                                                                       np.ndarray, int]:
    """Max |Δs|, max |Δβ| [deg] and max |Δ(Δx_p) seg| / Δx_p per cell; failures count."""
    es = np.zeros((len(SLIPS), len(BETAS_DEG)))
    eb = np.zeros_like(es)
    eseg = np.zeros_like(es)
    fails = 0
    est = None
    for i, s in enumerate(SLIPS):
        for j, b in enumerate(BETAS_DEG):
            for seed in range(seeds):
                rng = np.random.default_rng([seed, i, j, int(tilt_deg * 10)])
                shot = render_imprint(s, math.radians(b), wheel,
                                      camera_tilt_rad=math.radians(tilt_deg), rng=rng)
                if est is None:
                    est = ImprintEstimator(wheel, shot.camera)
                r = est.estimate(shot.image)
                if not r.ok:
                    fails += 1
                    es[i, j] = eb[i, j] = math.inf
                    continue
                es[i, j] = max(es[i, j], abs(r.slip - s))
                eb[i, j] = max(eb[i, j], abs(math.degrees(r.side_slip_rad) - b))
                if math.isfinite(r.dx_p_segmentation_m):
                    eseg[i, j] = max(eseg[i, j], abs(r.dx_p_segmentation_m - shot.truth.dx_p_m)
                                     / shot.truth.dx_p_m)
                else:
                    eseg[i, j] = math.nan
    return es, eb, eseg, fails


def markdown(title: str, table: np.ndarray, fmt: str) -> str:
    """One Markdown table: rows s, columns β."""
    head = "| s \\ β | " + " | ".join(f"{b:g}°" for b in BETAS_DEG) + " |"
    sep = "|---|" + "---|" * len(BETAS_DEG)
    rows = [f"| {s:.1f} | " + " | ".join(
        "fail" if math.isinf(v) else ("—" if math.isnan(v) else format(v, fmt))
        for v in table[i]) + " |" for i, s in enumerate(SLIPS)]
    return "\n".join([f"**{title}**", "", head, sep, *rows, ""])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3, help="renders per cell (default 3)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    wheel = WheelParams.ding_wh2()
    for tilt, lim_s, lim_b in ((0.0, 0.02, 1.0), (10.0, 0.03, 1.5)):
        es, eb, eseg, fails = run_grid(tilt, args.seeds, wheel)
        view = "nadir camera" if tilt == 0 else f"camera tilted {tilt:g}°, view-corrected"
        print(f"### {view} (max over {args.seeds} renders per cell)\n")
        print(markdown("|Δs| (spectral Δx_p, phase-refined θ1)", es, ".4f"))
        print(markdown("|Δβ| [deg]", eb, ".3f"))
        print(markdown("|Δ(Δx_p)| / Δx_p of the segmentation estimate (— : < 3 units)", eseg,
                       ".4f"))
        ok = fails == 0 and es.max() <= lim_s and eb.max() <= lim_b
        print(f"worst |Δs| = {es.max():.4f} (limit {lim_s}), worst |Δβ| = {eb.max():.3f}° "
              f"(limit {lim_b}°), failures {fails}: {'PASS' if ok else 'FAIL'}\n")


if __name__ == "__main__":
    main()
