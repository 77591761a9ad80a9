"""Path-following metrics of an episode, as reported in [I Table II]."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from slipctl.kinematics import wrap_angle


def rms(x: np.ndarray) -> float:
    """Root mean square (NaN for an empty array)."""
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def path_metrics(ts: Mapping[str, np.ndarray], path_length_m: float) -> dict[str, float]:
    """Distance and orientation errors of a time series, in the units of [I Table II].

    - distance error: |l_e|, RMS over the samples and the final value, in m and in % of the
      path length;
    - orientation error: θ0 + β0 − θ_d (the direction of travel against the path), RMS and
      final, in degrees;
    - ``path_completed``: the fraction of the path's length covered (progress, clipped to 0–1).

    Parameters
    ----------
    ts
        Time series with ``l_e_m``, ``yaw_rad``, ``beta0_rad``, ``theta_d_rad``, ``progress_m``.
    path_length_m
        Length of the reference path [m].
    """
    le = np.asarray(ts["l_e_m"], float)
    orient = wrap_angle(np.asarray(ts["yaw_rad"]) + np.asarray(ts["beta0_rad"])
                        - np.asarray(ts["theta_d_rad"]))
    orient_deg = np.degrees(orient)
    final_progress = float(np.asarray(ts["progress_m"])[-1])
    out = {
        "rms_distance_m": rms(le),
        "final_distance_m": float(abs(le[-1])),
        "rms_orientation_deg": rms(orient_deg),
        "final_orientation_deg": float(abs(orient_deg[-1])),
        "path_completed": float(np.clip(final_progress / path_length_m, 0.0, 1.0)),
        "max_distance_m": float(np.max(np.abs(le))),
        "final_lateral_m": float(le[-1]),
    }
    out["rms_distance_pct"] = 100.0 * out["rms_distance_m"] / path_length_m
    out["final_distance_pct"] = 100.0 * out["final_distance_m"] / path_length_m
    return out
