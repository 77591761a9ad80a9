"""A smooth closed form of the wheel forces, fitted to the terramechanics model, for CasADi SX.

The NMPC's slip prediction writes the force balance (:mod:`slipctl.force_balance`) into an SX
graph that is expanded and differentiated twice. The exact model
(:func:`slipctl.terramechanics.forces_at_load`) solves for the entry angle by Newton's method,
and :class:`slipctl.force_map.ForceMap`'s B-spline cannot be expanded in SX and clamps its inputs
(its gradient is zero off the grid). This module fits, at build time and from the exact model
itself, a closed form that evaluates on NumPy and on CasADi symbols, is smooth (C∞) and has
non-zero gradients everywhere (docs/design.md §10):

    DP / W  = Σ_ijm a_ijm T_i(ξ_W) T_j(ξ_s) T_m(ξ_β)
    F_y / W = Σ_ijk b_ijk T_i(ξ_W) T_j(ξ_s) tanh(tan β / c_k)

with T_n Chebyshev polynomials, ξ_W and ξ_s the load (logarithmically) and slip mapped onto
[−1, 1] over the fitted range and passed through a soft bound ξ → 1.2 tanh(ξ / 1.2) (so the
polynomials cannot run away outside the range; the fit absorbs the slight warp inside it), and
c_k a geometric ladder of slip-angle scales (F_y is odd in β and saturates, as the Janosi shear
does). With the contact of [D] alone the drawbar pull does not depend on β and only m = 0 is
fitted; with combined slip (:class:`slipctl.terramechanics.ContactModel`) it falls as |β| grows,
and ξ_β = 2 u² − 1, u = β/β_max under the same soft bound, carries that even dependence. The
coefficients are the linear least-squares fit to the exact model on a grid of loads, slips and
slip angles. The fit reports its own error (:attr:`SmoothForceModel.max_error`), the
largest |error| / W over an independent set of points inside the range.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from slipctl._backend import ops
from slipctl.params import SoilParams, WheelParams
from slipctl.terramechanics import INDEPENDENT, ContactModel, forces_at_load

_SOFT = 1.2  # soft bound of the mapped coordinates


@dataclass(frozen=True, slots=True, kw_only=True)
class SmoothFitRange:
    """Range of the fit: loads [N], slip ratios, slip angles [rad], and the polynomial degrees."""

    load_N: tuple[float, float] = (5.0, 80.0)
    slip: tuple[float, float] = (-0.5, 0.9)
    slip_angle_rad: float = math.radians(60.0)
    degree_load: int = 3
    degree_slip: int = 8
    degree_slip_lateral: int = 6
    degree_slip_angle_drawbar: int = 6
    lateral_scales: tuple[float, ...] = (0.02, 0.06, 0.18, 0.5, 1.5)


def _cheb(o: Any, x: Any, n: int) -> list[Any]:
    """T_0..T_n at x by the recurrence T_{k+1} = 2x T_k − T_{k−1}."""
    t = [x * 0.0 + 1.0, x]
    for _ in range(n - 1):
        t.append(2.0 * x * t[-1] - t[-2])
    return t[: n + 1]


class SmoothForceModel:
    """DP and F_y of one wheel on one soil as a fitted smooth closed form (module docstring).

    Parameters
    ----------
    wheel, soil
        The model's wheel and soil (the NMPC's own, not necessarily the simulator's).
    fit_range
        Range and degrees of the fit.
    contact
        The contact model fitted (:class:`slipctl.terramechanics.ContactModel`; the default is
        the contact of [D] alone).
    """

    def __init__(self, wheel: WheelParams, soil: SoilParams,
                 fit_range: SmoothFitRange | None = None,
                 contact: ContactModel = INDEPENDENT) -> None:
        self.wheel, self.soil, self.contact = wheel, soil, contact
        self.fit_range = fr = fit_range or SmoothFitRange()
        # Degree of the drawbar pull's even dependence on β (none without combined slip).
        self._nb = fr.degree_slip_angle_drawbar if contact.combined_slip else 0
        loads = np.geomspace(fr.load_N[0], fr.load_N[1], 9)
        slips = np.linspace(fr.slip[0], fr.slip[1], 36)
        bmax = fr.slip_angle_rad
        # Denser near β = 0, where F_y rises steeply.
        betas = bmax * np.sign(np.linspace(-1, 1, 41)) * np.linspace(-1, 1, 41) ** 2
        ww, ss, bb = np.meshgrid(loads, slips, betas, indexing="ij")
        f = forces_at_load(ww, ss, bb, wheel, soil, contact=contact)
        # DP without β terms is fitted on one slip-angle slice (it does not depend on β).
        dp = np.s_[...] if self._nb else np.s_[..., 0]
        self._ax = np.linalg.lstsq(self._basis_x(ww[dp].ravel(), ss[dp].ravel(), bb[dp].ravel()),
                                   (f.drawbar_pull_N[dp] / ww[dp]).ravel(), rcond=None)[0]
        self._ay = np.linalg.lstsq(self._basis_y(ww.ravel(), ss.ravel(), bb.ravel()),
                                   (f.lateral_N / ww).ravel(), rcond=None)[0]
        # Error on independent points (a shifted grid, never the fitting nodes).
        rng = np.random.default_rng(12345)
        n = 4000
        wt = np.exp(rng.uniform(math.log(fr.load_N[0]), math.log(fr.load_N[1]), n))
        st = rng.uniform(fr.slip[0], fr.slip[1], n)
        bt = rng.uniform(-bmax, bmax, n)
        ft = forces_at_load(wt, st, bt, wheel, soil, contact=contact)
        dp, lat = self.forces(wt, st, bt)
        self.max_error = {"drawbar_pull": float(np.max(np.abs(dp - ft.drawbar_pull_N) / wt)),
                          "lateral": float(np.max(np.abs(lat - ft.lateral_N) / wt))}
        self.rms_error = {"drawbar_pull": float(np.sqrt(np.mean(((dp - ft.drawbar_pull_N) / wt)
                                                                ** 2))),
                          "lateral": float(np.sqrt(np.mean(((lat - ft.lateral_N) / wt) ** 2)))}

    # -- the closed form (NumPy or CasADi) ------------------------------------------------------

    def _coords(self, load_N: Any, slip: Any) -> tuple[Any, Any]:
        o = ops(load_N, slip)
        fr = self.fit_range
        lo, hi = math.log(fr.load_N[0]), math.log(fr.load_N[1])
        # log of a load kept positive smoothly (a lifted wheel has no force: scaled by W below).
        xw = (2.0 * o.log(o.sqrt(load_N * load_N + 1e-6)) - (lo + hi)) / (hi - lo)
        xs = (2.0 * slip - (fr.slip[0] + fr.slip[1])) / (fr.slip[1] - fr.slip[0])
        return _SOFT * o.tanh(xw / _SOFT), _SOFT * o.tanh(xs / _SOFT)

    def _beta_coord(self, slip_angle_rad: Any) -> Any:
        o = ops(slip_angle_rad)
        u = _SOFT * o.tanh(slip_angle_rad / (self.fit_range.slip_angle_rad * _SOFT))
        return 2.0 * u * u - 1.0

    def _terms_x(self, load_N: Any, slip: Any, slip_angle_rad: Any) -> list[Any]:
        o = ops(load_N, slip, slip_angle_rad)
        fr = self.fit_range
        xw, xs = self._coords(load_N, slip)
        tw, ts = _cheb(o, xw, fr.degree_load), _cheb(o, xs, fr.degree_slip)
        if not self._nb:
            return [a * b for a in tw for b in ts]
        tb = _cheb(o, self._beta_coord(slip_angle_rad), self._nb)
        return [a * b * c for a in tw for b in ts for c in tb]

    def _terms_y(self, load_N: Any, slip: Any, slip_angle_rad: Any) -> list[Any]:
        o = ops(load_N, slip, slip_angle_rad)
        fr = self.fit_range
        xw, xs = self._coords(load_N, slip)
        tw, ts = _cheb(o, xw, fr.degree_load), _cheb(o, xs, fr.degree_slip_lateral)
        tb = o.tan(slip_angle_rad)
        hb = [o.tanh(tb / c) for c in fr.lateral_scales]
        return [a * b * h for a in tw for b in ts for h in hb]

    def _basis_x(self, load: np.ndarray, slip: np.ndarray, beta: np.ndarray) -> np.ndarray:
        return np.stack(np.broadcast_arrays(*self._terms_x(load, slip, beta)), axis=-1)

    def _basis_y(self, load: np.ndarray, slip: np.ndarray, beta: np.ndarray) -> np.ndarray:
        return np.stack(self._terms_y(load, slip, beta), axis=-1)

    def forces(self, load_N: Any, slip: Any, slip_angle_rad: Any) -> tuple[Any, Any]:
        """(DP, F_y) [N] at loads W [N], slips s and slip angles β [rad] (NumPy or CasADi).

        Sign conventions of :mod:`slipctl.terramechanics`. NumPy inputs broadcast; CasADi
        inputs are expressions of matching shape (e.g. 4×1 for four wheels).
        """
        o = ops(load_N, slip, slip_angle_rad)
        if o.name == "casadi":
            # Nested sums: Σ_k h_k(β) Σ_i T_i(ξ_W) Σ_j b_ijk T_j(ξ_s) (fewer graph nodes).
            fr = self.fit_range
            xw, xs = self._coords(load_N, slip)
            tw = _cheb(o, xw, fr.degree_load)
            tsx = _cheb(o, xs, fr.degree_slip)
            tsy = tsx[: fr.degree_slip_lateral + 1]
            tb = o.tan(slip_angle_rad)
            tbx = _cheb(o, self._beta_coord(slip_angle_rad), self._nb) if self._nb else [1.0]
            ax = self._ax.reshape(len(tw), len(tsx), len(tbx))
            ay = self._ay.reshape(len(tw), len(tsy), len(fr.lateral_scales))
            mx = sum(tbx[m] * sum(tw[i] * sum(float(ax[i, j, m]) * tsx[j]
                                              for j in range(len(tsx)))
                                  for i in range(len(tw)))
                     for m in range(len(tbx)))
            my = sum(o.tanh(tb / c) * sum(tw[i] * sum(float(ay[i, j, k]) * tsy[j]
                                                        for j in range(len(tsy)))
                                          for i in range(len(tw)))
                     for k, c in enumerate(fr.lateral_scales))
            return load_N * mx, load_N * my
        tx = self._terms_x(load_N, slip, slip_angle_rad)
        ty = self._terms_y(load_N, slip, slip_angle_rad)
        mx = np.stack(np.broadcast_arrays(*tx), axis=-1) @ self._ax
        my = np.stack(np.broadcast_arrays(*ty), axis=-1) @ self._ay
        # Without combined slip DP has no β terms: broadcast it over β as F_y is.
        shape = np.broadcast_shapes(np.shape(load_N), np.shape(slip), np.shape(slip_angle_rad))
        return np.broadcast_to(load_N * mx, shape), load_N * my


@functools.lru_cache(maxsize=8)
def smooth_force_model(wheel: WheelParams, soil: SoilParams,
                       fit_range: SmoothFitRange | None = None,
                       contact: ContactModel = INDEPENDENT) -> SmoothForceModel:
    """The fitted model of a wheel, soil and contact, fitted once per process (a few
    seconds)."""
    return SmoothForceModel(wheel, soil, fit_range, contact)


__all__ = ["SmoothFitRange", "SmoothForceModel", "smooth_force_model"]
