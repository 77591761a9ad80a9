"""Terrain for the slope simulator: surface height, gradient, normal and soil.

World frame: x, y horizontal, z up (DESIGN.md §3). A terrain answers, at horizontal positions,
the surface height, its gradient and the soil found there (``None`` for the default soil of the
scenario).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from slipctl.errors import ConfigError
from slipctl.params import SoilParams


class Terrain(Protocol):
    """What the simulator asks of a terrain."""

    def height(self, x_m: Any, y_m: Any) -> Any:
        """Surface height z [m] at horizontal positions (broadcasting)."""

    def gradient(self, x_m: Any, y_m: Any) -> tuple[Any, Any]:
        """(∂z/∂x, ∂z/∂y) [-] at horizontal positions (broadcasting)."""

    def soil_at(self, x_m: float, y_m: float) -> SoilParams | None:
        """Soil at a position, or ``None`` for the scenario's default soil."""


def surface_normal(dzdx: Any, dzdy: Any) -> np.ndarray:
    """Unit upward normal of a surface with gradient (∂z/∂x, ∂z/∂y), shape (..., 3)."""
    n = np.stack(np.broadcast_arrays(-np.asarray(dzdx, float), -np.asarray(dzdy, float),
                                     np.ones_like(np.asarray(dzdx, float))), axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


@dataclass(frozen=True, slots=True, kw_only=True)
class PlaneTerrain:
    """A tilted plane through the origin.

    Parameters
    ----------
    slope_rad
        Inclination of the plane [rad], in [0, π/2).
    downhill_rad
        World direction (yaw) in which the plane falls [rad]; −π/2 puts the downhill side to the
        right of a rover heading along +x, as in the paper's side-slope traverse.
    """

    slope_rad: float
    downhill_rad: float = -math.pi / 2

    def __post_init__(self) -> None:
        if not (0.0 <= self.slope_rad < math.pi / 2) or not math.isfinite(self.slope_rad):
            raise ConfigError(f"PlaneTerrain.slope_rad = {self.slope_rad!r} is out of range: "
                              "must be in [0, pi/2)")
        if not math.isfinite(self.downhill_rad):
            raise ConfigError(f"PlaneTerrain.downhill_rad = {self.downhill_rad!r} must be finite")

    @property
    def _grad(self) -> tuple[float, float]:
        t = math.tan(self.slope_rad)
        return -t * math.cos(self.downhill_rad), -t * math.sin(self.downhill_rad)

    def height(self, x_m: Any, y_m: Any) -> Any:
        gx, gy = self._grad
        return gx * np.asarray(x_m, float) + gy * np.asarray(y_m, float)

    def gradient(self, x_m: Any, y_m: Any) -> tuple[Any, Any]:
        gx, gy = self._grad
        shape = np.broadcast(np.asarray(x_m), np.asarray(y_m)).shape
        return np.full(shape, gx)[()], np.full(shape, gy)[()]

    def soil_at(self, x_m: float, y_m: float) -> SoilParams | None:
        return None
