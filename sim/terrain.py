"""Terrain for the slope simulator: surface height, gradient, normal and soil.

World frame: x, y horizontal, z up (docs/design.md §3). A terrain answers, at horizontal positions,
the surface height, its gradient and the soil found there (``None`` for the default soil of the
scenario).

- :class:`PlaneTerrain`: a tilted plane (slope angle, downhill direction).
- :class:`HeightMapTerrain`: heights on a regular grid, bilinear height and its exact gradient,
  clamped to the edge outside the grid.
- :class:`PatchedTerrain`: any terrain's geometry with :class:`SoilPatch` regions of other soil.
- :class:`SoilStrengthField`: a seeded, spatially correlated field of soil shear strength
  (:class:`SoilFieldConfig`) on top of whatever soil lies there.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from sim.random_field import GridField, gaussian_field
from slipctl._validate import check_range, keep_in_range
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
        o = "PlaneTerrain"
        keep_in_range(self, o, "slope_rad", 0.0, math.pi / 2, hi_open=True)
        keep_in_range(self, o, "downhill_rad")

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


# Types taken by the pure-Python scalar path of HeightMapTerrain (np.ndim costs microseconds).
_SCALAR = (int, float, np.floating, np.integer)


def _check_pair(owner: str, name: str, value: Any) -> tuple[float, float]:
    """A finite pair (a, b) as floats, or raise ConfigError naming the field."""
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{owner}.{name} = {value!r} must be a pair of numbers") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ConfigError(f"{owner}.{name} = {value!r} must be finite")
    return a, b


def _check_range_pair(owner: str, name: str, value: Any) -> tuple[float, float]:
    """A finite pair (lo, hi) with lo < hi."""
    lo, hi = _check_pair(owner, name, value)
    if not lo < hi:
        raise ConfigError(f"{owner}.{name} = {value!r} must be (lo, hi) with lo < hi")
    return lo, hi


@dataclass(frozen=True, slots=True, kw_only=True)
class HeightMapTerrain:
    """Terrain heights on a regular grid, bilinearly interpolated.

    ``heights_m[iy][ix]`` is the height at (x0 + ix·cell_m, y0 + iy·cell_m). Inside a cell the
    height is the bilinear interpolant of its four corners and :meth:`gradient` is the exact
    derivative of that interpolant (so it is continuous along a cell edge only in the edge's
    direction; on an edge the cell on the +x / +y side is used).

    Outside the grid the query point is clamped to the nearest grid edge: the height continues
    the edge value, and the gradient component across the edge is 0 there (the exact derivative
    of the clamped surface). Make the grid larger than the region the rover can reach.

    Parameters
    ----------
    origin_xy_m
        World position (x0, y0) of grid node [0][0] [m].
    cell_m
        Grid spacing, equal in x and y [m], > 0.
    heights_m
        Nested sequence (or 2-D array) of heights [m], shape (ny, nx) with nx, ny ≥ 2; stored as
        a tuple of tuples so the dataclass stays hashable and TOML-friendly.
    """

    origin_xy_m: tuple[float, float]
    cell_m: float
    heights_m: tuple[tuple[float, ...], ...]
    _z: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        o = "HeightMapTerrain"
        object.__setattr__(self, "origin_xy_m", _check_pair(o, "origin_xy_m", self.origin_xy_m))
        object.__setattr__(self, "cell_m",
                           check_range(o, "cell_m", self.cell_m, 0.0, None, lo_open=True))
        try:
            z = np.array(self.heights_m, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"{o}.heights_m must be a rectangular 2-D grid of numbers") from None
        if z.ndim != 2 or z.shape[0] < 2 or z.shape[1] < 2:
            raise ConfigError(f"{o}.heights_m has shape {z.shape}: must be a 2-D grid (ny, nx) "
                              "with nx >= 2 and ny >= 2")
        if not np.all(np.isfinite(z)):
            bad = np.argwhere(~np.isfinite(z))[0]
            val = float(z[tuple(bad)])
            raise ConfigError(f"{o}.heights_m[{bad[0]}][{bad[1]}] = {val!r} is not finite: "
                              "all heights must be finite numbers")
        z.setflags(write=False)
        object.__setattr__(self, "_z", z)
        object.__setattr__(self, "heights_m", tuple(tuple(float(v) for v in row) for row in z))

    @property
    def shape(self) -> tuple[int, int]:
        """Grid shape (ny, nx)."""
        return self._z.shape

    @property
    def heights_array(self) -> np.ndarray:
        """Heights as a read-only array of shape (ny, nx) [m]."""
        return self._z

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """Grid extent (x_min, x_max, y_min, y_max) [m]."""
        ny, nx = self._z.shape
        x0, y0 = self.origin_xy_m
        return x0, x0 + (nx - 1) * self.cell_m, y0, y0 + (ny - 1) * self.cell_m

    @classmethod
    def from_function(cls, f: Callable[[np.ndarray, np.ndarray], Any],
                      x_range: tuple[float, float], y_range: tuple[float, float],
                      cell_m: float) -> HeightMapTerrain:
        """Sample ``f(x, y)`` [m] on a grid covering ``x_range`` × ``y_range``.

        The grid starts at the lower ends of the ranges and has enough nodes to reach (or just
        pass) the upper ends. ``f`` is called once with 2-D coordinate arrays; a function that
        only takes scalars is evaluated point by point.
        """
        o = "HeightMapTerrain.from_function"
        x0, x1 = _check_range_pair(o, "x_range", x_range)
        y0, y1 = _check_range_pair(o, "y_range", y_range)
        cell = check_range(o, "cell_m", cell_m, 0.0, None, lo_open=True)
        # 1e-9 keeps a range that is an exact multiple of the cell from gaining a node.
        nx = int(math.ceil((x1 - x0) / cell - 1e-9)) + 1
        ny = int(math.ceil((y1 - y0) / cell - 1e-9)) + 1
        xs = x0 + cell * np.arange(max(nx, 2))
        ys = y0 + cell * np.arange(max(ny, 2))
        xg, yg = np.meshgrid(xs, ys)  # shape (ny, nx): row index is y
        try:
            z = np.asarray(f(xg, yg), dtype=float)
            z = np.broadcast_to(z, xg.shape)
        except (TypeError, ValueError):
            z = np.vectorize(lambda a, b: float(f(a, b)))(xg, yg)
        rows = tuple(tuple(row) for row in np.asarray(z, float).tolist())
        return cls(origin_xy_m=(x0, y0), cell_m=cell, heights_m=rows)

    @classmethod
    def from_plane(cls, slope_rad: float, downhill_rad: float,
                   extent: tuple[float, float, float, float], cell_m: float) -> HeightMapTerrain:
        """The :class:`PlaneTerrain` with this slope and downhill direction, sampled on a grid.

        ``extent`` is (x_min, x_max, y_min, y_max) [m]. Bilinear interpolation reproduces a plane
        exactly, so inside the grid the result equals the plane.
        """
        plane = PlaneTerrain(slope_rad=slope_rad, downhill_rad=downhill_rad)
        try:
            xa, xb, ya, yb = extent
        except (TypeError, ValueError):
            raise ConfigError(f"HeightMapTerrain.from_plane.extent = {extent!r} must be "
                              "(x_min, x_max, y_min, y_max)") from None
        return cls.from_function(plane.height, (xa, xb), (ya, yb), cell_m)

    def _locate(self, x_m: Any, y_m: Any) -> tuple[np.ndarray, ...]:
        """Cell indices, fractional positions in the cell and 'inside' masks per axis."""
        ny, nx = self._z.shape
        x0, y0 = self.origin_xy_m
        u = (np.asarray(x_m, float) - x0) / self.cell_m
        v = (np.asarray(y_m, float) - y0) / self.cell_m
        u, v = np.broadcast_arrays(u, v)
        in_u = (u >= 0.0) & (u <= nx - 1)
        in_v = (v >= 0.0) & (v <= ny - 1)
        uc = np.clip(u, 0.0, nx - 1)
        vc = np.clip(v, 0.0, ny - 1)
        # NaN positions give NaN results rather than an exception (loop code must not raise).
        finite = np.isfinite(uc) & np.isfinite(vc)
        uc = np.where(finite, uc, 0.0)
        vc = np.where(finite, vc, 0.0)
        ix = np.minimum(np.floor(uc).astype(np.intp), nx - 2)
        iy = np.minimum(np.floor(vc).astype(np.intp), ny - 2)
        return ix, iy, uc - ix, vc - iy, in_u, in_v, finite

    def _scalar_cell(self, x_m: float, y_m: float) -> tuple[Any, ...] | None:
        """Pure-Python cell lookup for one point (the simulator's hot path); None if not finite."""
        ny, nx = self._z.shape
        u = (x_m - self.origin_xy_m[0]) / self.cell_m
        v = (y_m - self.origin_xy_m[1]) / self.cell_m
        if not (math.isfinite(u) and math.isfinite(v)):
            return None
        in_u = 0.0 <= u <= nx - 1
        in_v = 0.0 <= v <= ny - 1
        u = min(max(u, 0.0), nx - 1.0)
        v = min(max(v, 0.0), ny - 1.0)
        ix = min(int(u), nx - 2)
        iy = min(int(v), ny - 2)
        row0, row1 = self.heights_m[iy], self.heights_m[iy + 1]
        return (u - ix, v - iy, in_u, in_v, row0[ix], row0[ix + 1], row1[ix], row1[ix + 1])

    def height(self, x_m: Any, y_m: Any) -> Any:
        """Bilinear height [m] at horizontal positions (broadcasting); clamped outside the grid."""
        if isinstance(x_m, _SCALAR) and isinstance(y_m, _SCALAR):
            c = self._scalar_cell(float(x_m), float(y_m))
            if c is None:
                return math.nan
            fu, fv, _, _, z00, z10, z01, z11 = c
            return ((1 - fu) * (1 - fv) * z00 + fu * (1 - fv) * z10 + (1 - fu) * fv * z01
                    + fu * fv * z11)
        ix, iy, fu, fv, _, _, finite = self._locate(x_m, y_m)
        z = self._z
        z00, z10 = z[iy, ix], z[iy, ix + 1]
        z01, z11 = z[iy + 1, ix], z[iy + 1, ix + 1]
        h = (1 - fu) * (1 - fv) * z00 + fu * (1 - fv) * z10 + (1 - fu) * fv * z01 + fu * fv * z11
        return np.where(finite, h, np.nan)[()]

    def gradient(self, x_m: Any, y_m: Any) -> tuple[Any, Any]:
        """Exact gradient (∂z/∂x, ∂z/∂y) of the bilinear interpolant [-].

        Outside the grid the component across the nearest edge is 0 (the surface is clamped).
        """
        if isinstance(x_m, _SCALAR) and isinstance(y_m, _SCALAR):
            c = self._scalar_cell(float(x_m), float(y_m))
            if c is None:
                return math.nan, math.nan
            fu, fv, in_u, in_v, z00, z10, z01, z11 = c
            gx = ((z10 - z00) * (1 - fv) + (z11 - z01) * fv) / self.cell_m if in_u else 0.0
            gy = ((z01 - z00) * (1 - fu) + (z11 - z10) * fu) / self.cell_m if in_v else 0.0
            return gx, gy
        ix, iy, fu, fv, in_u, in_v, finite = self._locate(x_m, y_m)
        z = self._z
        z00, z10 = z[iy, ix], z[iy, ix + 1]
        z01, z11 = z[iy + 1, ix], z[iy + 1, ix + 1]
        gx = ((z10 - z00) * (1 - fv) + (z11 - z01) * fv) / self.cell_m
        gy = ((z01 - z00) * (1 - fu) + (z11 - z10) * fu) / self.cell_m
        gx = np.where(finite, np.where(in_u, gx, 0.0), np.nan)
        gy = np.where(finite, np.where(in_v, gy, 0.0), np.nan)
        return gx[()], gy[()]

    def soil_at(self, x_m: float, y_m: float) -> SoilParams | None:
        return None


@dataclass(frozen=True, slots=True, kw_only=True)
class SoilPatch:
    """A region of the ground with its own soil: an axis-aligned rectangle or a circle.

    Give either both ``x_range_m`` and ``y_range_m`` (rectangle, edges included) or both
    ``center_xy_m`` and ``radius_m`` (disc, boundary included).

    Parameters
    ----------
    soil
        The soil inside the region.
    x_range_m, y_range_m
        Rectangle extent (lo, hi) in world x and y [m].
    center_xy_m, radius_m
        Disc centre [m] and radius [m] (> 0).
    """

    soil: SoilParams
    x_range_m: tuple[float, float] | None = None
    y_range_m: tuple[float, float] | None = None
    center_xy_m: tuple[float, float] | None = None
    radius_m: float | None = None

    def __post_init__(self) -> None:
        o = "SoilPatch"
        if not isinstance(self.soil, SoilParams):
            raise ConfigError(f"{o}.soil = {self.soil!r} must be a SoilParams")
        rect = (self.x_range_m is not None, self.y_range_m is not None)
        disc = (self.center_xy_m is not None, self.radius_m is not None)
        if any(rect) and any(disc):
            raise ConfigError(f"{o}: give either x_range_m and y_range_m (rectangle) or "
                              "center_xy_m and radius_m (circle), not both")
        if any(rect):
            if not all(rect):
                raise ConfigError(f"{o}: a rectangle needs both x_range_m and y_range_m")
            object.__setattr__(self, "x_range_m", _check_range_pair(o, "x_range_m",
                                                                    self.x_range_m))
            object.__setattr__(self, "y_range_m", _check_range_pair(o, "y_range_m",
                                                                    self.y_range_m))
        elif any(disc):
            if not all(disc):
                raise ConfigError(f"{o}: a circle needs both center_xy_m and radius_m")
            object.__setattr__(self, "center_xy_m", _check_pair(o, "center_xy_m",
                                                                self.center_xy_m))
            object.__setattr__(self, "radius_m",
                               check_range(o, "radius_m", self.radius_m, 0.0, None, lo_open=True))
        else:
            raise ConfigError(f"{o}: needs a region: x_range_m and y_range_m (rectangle) or "
                              "center_xy_m and radius_m (circle)")

    def contains(self, x_m: float, y_m: float) -> bool:
        """True if the horizontal position lies in the patch (boundary included)."""
        if self.x_range_m is not None and self.y_range_m is not None:
            (xa, xb), (ya, yb) = self.x_range_m, self.y_range_m
            return bool(xa <= x_m <= xb and ya <= y_m <= yb)
        if self.center_xy_m is not None and self.radius_m is not None:
            cx, cy = self.center_xy_m
            return bool((x_m - cx) ** 2 + (y_m - cy) ** 2 <= self.radius_m ** 2)
        return False  # not reached: __post_init__ requires a rectangle or a circle


@dataclass(frozen=True, slots=True, kw_only=True)
class PatchedTerrain:
    """A terrain with soil patches: geometry from ``base``, soil from the first matching patch.

    Parameters
    ----------
    base
        Any :class:`Terrain`; height and gradient are delegated to it. Its own ``soil_at`` is
        used where no patch matches.
    patches
        Soil patches, searched in order (earlier patches take precedence where they overlap).
    """

    base: Terrain
    patches: tuple[SoilPatch, ...] = ()

    def __post_init__(self) -> None:
        patches = tuple(self.patches)
        for i, p in enumerate(patches):
            if not isinstance(p, SoilPatch):
                raise ConfigError(f"PatchedTerrain.patches[{i}] = {p!r} must be a SoilPatch")
        object.__setattr__(self, "patches", patches)
        for name in ("height", "gradient", "soil_at"):
            if not callable(getattr(self.base, name, None)):
                raise ConfigError(f"PatchedTerrain.base = {self.base!r} is not a Terrain "
                                  f"(no {name} method)")

    def height(self, x_m: Any, y_m: Any) -> Any:
        return self.base.height(x_m, y_m)

    def gradient(self, x_m: Any, y_m: Any) -> tuple[Any, Any]:
        return self.base.gradient(x_m, y_m)

    def soil_at(self, x_m: float, y_m: float) -> SoilParams | None:
        for p in self.patches:
            if p.contains(x_m, y_m):
                return p.soil
        return self.base.soil_at(x_m, y_m)


@dataclass(frozen=True, slots=True, kw_only=True)
class SoilFieldConfig:
    """A spatially correlated soil-strength field (docs/design.md §8).

    The shear strength of the soil (c and tan φ together, τ_max of [D eq 21]) is multiplied by
    k(x, y) = exp(ε(x, y)), ε a zero-mean Gaussian random field with standard deviation ``std``
    and the Gaussian correlation ρ(r) = exp(−r²/ℓ²), ℓ = ``correlation_length_m`` (the lag at
    which the correlation has fallen to 1/e). It lies on top of the soil patches (it scales
    whichever soil is there) and of the along-path ground variability of the force balance.

    Attributes
    ----------
    std
        Standard deviation of ε (≈ the relative spread of the strength) [-]; 0: no field.
    correlation_length_m
        ℓ [m], > 0.
    extent_m
        (x_min, x_max, y_min, y_max) the field covers [m]; outside it the nearest edge value
        holds.
    """

    std: float = 0.0
    correlation_length_m: float = 0.15
    extent_m: tuple[float, float, float, float] = (-1.0, 4.0, -2.5, 2.5)

    def __post_init__(self) -> None:
        o = "SoilFieldConfig"
        keep_in_range(self, o, "std", 0.0, 1.0)
        keep_in_range(self, o, "correlation_length_m", 0.0, 100.0, lo_open=True)
        try:
            ext = tuple(float(v) for v in self.extent_m)
        except (TypeError, ValueError):
            raise ConfigError(f"{o}.extent_m = {self.extent_m!r} must be four numbers "
                              "(x_min, x_max, y_min, y_max)") from None
        if len(ext) != 4 or not all(math.isfinite(v) for v in ext) or not (
                ext[0] < ext[1] and ext[2] < ext[3]):
            raise ConfigError(f"{o}.extent_m = {self.extent_m!r} must be (x_min, x_max, y_min, "
                              "y_max) with x_min < x_max and y_min < y_max")
        object.__setattr__(self, "extent_m", ext)

    @classmethod
    def testbed(cls) -> SoilFieldConfig:
        """The patchy sand of the test bed of [I] (docs/design.md §8 for the choice)."""
        return cls(std=0.1, correlation_length_m=0.15)


class SoilStrengthField:
    """A sampled realisation of :class:`SoilFieldConfig`, bilinearly interpolated.

    ε is :func:`sim.random_field.gaussian_field` (white noise on a grid of spacing ℓ/4 smoothed
    by a Gaussian kernel, then shifted and scaled to zero mean and the standard deviation
    ``std`` over the covered extent); the strength k = exp(ε) is interpolated between its nodes.

    Parameters
    ----------
    config
        Field settings.
    rng
        Generator (the run's ``terrain`` stream): the same seed gives the same field.
    """

    def __init__(self, config: SoilFieldConfig, rng: np.random.Generator) -> None:
        self.config = config
        eps = gaussian_field(config.std, config.correlation_length_m, config.extent_m, rng)
        self.cell_m = eps.cell_m
        self.origin_xy_m = eps.origin_xy_m
        self._eps = eps.values
        self._k = GridField(np.exp(eps.values), eps.origin_xy_m, eps.cell_m)

    @property
    def log_strength(self) -> np.ndarray:
        """ε on the grid (rows along y), read-only view."""
        return self._eps.view()

    def strength_at(self, x_m: float, y_m: float) -> float:
        """k(x, y) = exp(ε), bilinear in the grid, clamped to the edge outside it; 1 at a
        non-finite position."""
        return self._k.at(x_m, y_m, default=1.0)
