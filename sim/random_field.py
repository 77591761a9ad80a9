"""Seeded, spatially correlated Gaussian random fields on a grid (docs/design.md §8.13).

One construction serves every smooth spatial disturbance of the simulator: the soil-strength
field of the terrain and the calibration error of the overhead camera.

- :func:`gaussian_field`: a zero-mean field with a given standard deviation and the Gaussian
  correlation ρ(r) = exp(−r²/ℓ²), sampled on a grid of spacing ℓ/4 over an extent.
- :class:`GridField`: values on a regular grid, bilinearly interpolated and clamped to the edge
  outside it.
"""

from __future__ import annotations

import math

import numpy as np


class GridField:
    """Values on a regular grid (rows along y, columns along x), read bilinearly.

    Parameters
    ----------
    values
        Grid values, shape (ny, nx), both ≥ 2.
    origin_xy_m
        World (x, y) of node [0, 0] [m].
    cell_m
        Grid spacing [m], > 0.
    """

    def __init__(self, values: np.ndarray, origin_xy_m: tuple[float, float],
                 cell_m: float) -> None:
        values = np.array(values, dtype=float)
        if values.ndim != 2 or min(values.shape) < 2:
            raise ValueError(f"GridField values must be a 2-D grid of at least 2 × 2 nodes, "
                             f"got shape {values.shape}")
        if not (math.isfinite(cell_m) and cell_m > 0.0):
            raise ValueError(f"GridField cell_m = {cell_m!r} must be a finite spacing > 0 [m]")
        values.setflags(write=False)
        self.values = values
        self.origin_xy_m = (float(origin_xy_m[0]), float(origin_xy_m[1]))
        self.cell_m = float(cell_m)

    def at(self, x_m: float, y_m: float, default: float = 0.0) -> float:
        """The bilinear value at (x, y), clamped to the edge; ``default`` at a non-finite one."""
        # Scalar Python arithmetic: the simulator asks for a handful of points per step, where
        # numpy's per-call overhead would cost ten times more.
        ny, nx = self.values.shape
        u = (x_m - self.origin_xy_m[0]) / self.cell_m
        v = (y_m - self.origin_xy_m[1]) / self.cell_m
        if not (math.isfinite(u) and math.isfinite(v)):
            return default
        u = min(max(u, 0.0), nx - 1.0)
        v = min(max(v, 0.0), ny - 1.0)
        ix, iy = min(int(u), nx - 2), min(int(v), ny - 2)
        fu, fv = u - ix, v - iy
        k = self.values
        return float((1 - fu) * (1 - fv) * k[iy, ix] + fu * (1 - fv) * k[iy, ix + 1]
                     + (1 - fu) * fv * k[iy + 1, ix] + fu * fv * k[iy + 1, ix + 1])

    def at_many(self, x_m: np.ndarray, y_m: np.ndarray, default: float = 0.0) -> np.ndarray:
        """:meth:`at` at each of an array of positions (matching shapes)."""
        x = np.asarray(x_m, dtype=float)
        y = np.asarray(y_m, dtype=float)
        return np.array([self.at(float(a), float(b), default) for a, b in
                         zip(x.ravel(), y.ravel(), strict=True)]).reshape(x.shape)


def gaussian_field(std: float, correlation_length_m: float,
                   extent_m: tuple[float, float, float, float],
                   rng: np.random.Generator) -> GridField:
    """A zero-mean Gaussian random field with correlation exp(−r²/ℓ²) over ``extent_m``.

    White noise on a grid of spacing h = ℓ/4 is convolved (by FFT, on a grid padded by 3ℓ on
    each side so that its periodicity does not show) with the Gaussian kernel exp(−r²/(2a²)).
    Smoothing white noise with a kernel of standard deviation a gives a field whose correlation
    is a Gaussian of standard deviation a√2, exp(−r²/(4a²)); a = ℓ/2 makes it exp(−r²/ℓ²). The
    field is then shifted and scaled to zero mean and the standard deviation ``std`` over the
    extent (so a seed gives no offset of its own).

    Parameters
    ----------
    std
        Standard deviation of the field over the extent, ≥ 0.
    correlation_length_m
        ℓ [m], the lag at which the correlation has fallen to 1/e; > 0.
    extent_m
        (x_min, x_max, y_min, y_max) [m] the grid covers, node [0, 0] at (x_min, y_min).
    rng
        Generator; the same state gives the same field.
    """
    ell = float(correlation_length_m)
    x0, x1, y0, y1 = extent_m
    cell = ell / 4.0
    pad = 3.0 * ell
    nx = int(math.ceil((x1 - x0 + 2 * pad) / cell)) + 1
    ny = int(math.ceil((y1 - y0 + 2 * pad) / cell)) + 1
    white = rng.standard_normal((ny, nx))
    a = 0.5 * ell / cell  # kernel std in cells
    ky = np.fft.fftfreq(ny)[:, None]
    kx = np.fft.rfftfreq(nx)[None, :]
    # Fourier transform of the (unnormalised) Gaussian kernel of std a cells.
    g = np.exp(-2.0 * (math.pi * a) ** 2 * (kx * kx + ky * ky))
    eps = np.fft.irfft2(np.fft.rfft2(white) * g, s=(ny, nx))
    i0 = int(round(pad / cell))
    eps = eps[i0:ny - i0, i0:nx - i0]
    sd = float(eps.std())
    eps = (eps - float(eps.mean())) * (std / sd if sd > 0 else 0.0)
    return GridField(eps, (x0, y0), cell)


__all__ = ["GridField", "gaussian_field"]
