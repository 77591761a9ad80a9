"""Tabulated, smooth wheel-force map for the simulator's fast model and for the NMPC (CasADi).

:class:`ForceMap` tabulates the exact model of :mod:`slipctl.terramechanics` (θ1 solved for the
load, then [D eq 22] with lateral shear) on a grid of load × slip × slip angle and interpolates it
with interpolating cubic B-splines (not-a-knot), evaluated by ``casadi.bspline``. The spline
coefficients are fitted axis by axis with scipy in milliseconds; ``casadi.interpolant(...,
'bspline', ...)`` builds the same kind of spline but its global fit takes seconds on the 3-D
grid. The same spline (knots and coefficients) serves the numerical evaluation
(:meth:`ForceMap.evaluate`, vectorised, through scipy's ``NdBSpline``) and the symbolic one
(:meth:`ForceMap.casadi_function`), so a simulator and a controller using the map see the same
forces (to rounding).

With the contact of [D] and independent lateral shear only F_y depends on the slip angle, so DP,
T, z and θ1 are tabulated on the 2-D grid (load, slip) and F_y on the 3-D grid (load, slip, β).
With combined slip (:class:`~slipctl.terramechanics.ContactModel`) every output depends on β and
all are tabulated on the 3-D grid.

Optional *sensitivity tables* (``sensitivities=True``) make the map follow two per-wheel
modifiers of the exact model without further grid axes: the shear-strength factor k of patchy
soil and the sinkage slip s_z of the slip–sinkage transient (docs/design.md §8). For each output
F the map tabulates, at k = 1 and the steady exponent N = n0 + n1 max(s, 0), the central
differences F_k, F_kk (step 0.2 in k) and F_N, F_NN (step 0.1 in N), and evaluates

    F(k, s_z) ≈ F + Δk F_k + ½ Δk² F_kk + ΔN F_N + ½ ΔN² F_NN + Δk ΔN F_kN,
    Δk = k − 1,  ΔN = n1 (max(s_z, 0) − max(s, 0))

(F_kN from the one corner k = 1.2, ΔN = 0.1 of the difference stencil: what the two quadratics
do not explain there). ``SENSITIVITY_ERROR_BOUND`` states the error of such an evaluation
against the exact model with the same k and s_z, for 0.7 ≤ k ≤ 1.3 and 0 ≤ s_z ≤ s, measured on
the test-bed wheel of [I] on the default soil with combined slip (tests/test_force_map_combined.py;
largest seen: DP 0.44 %, F_y 0.68 %, T 0.57 % of load (× r), z 0.2 mm, θ1 0.15°).

Outside the grid inputs are clamped to it, except that loads below the smallest grid load scale
every output linearly down to zero at zero load (a lifted wheel gives zero forces), and loads
≤ 0 give zero.

Error against the exact model, measured on random off-grid points inside the grid box of the
default grids (tests/test_force_map.py; Wh2 h = 15 mm on the Wh2 simulant and Wh1 h = 10 mm on
the Wh1 simulant, loads 5–250 N, slips −0.5…0.9, slip angles ±60°). ``ERROR_BOUND`` states it:

- everywhere: |ΔDP| and |ΔF_y| ≤ 0.5 % of the load, |ΔT| ≤ 0.6 % of load × r, |Δz| ≤ 0.25 mm,
  |Δθ1| ≤ 0.3°;
- for |s| ≥ 0.05 (away from the kink of N = n0 + n1·max(s, 0) at s = 0, which a cubic spline
  rounds off): DP, T and F_y within 0.4 %, |Δz| ≤ 0.1 mm, |Δθ1| ≤ 0.1°.

(Largest errors seen on 4 000 points per wheel: DP 0.35 %, T 0.46 %, F_y 0.44 %, z 0.19 mm,
θ1 0.24°, all next to s = 0; elsewhere DP 0.26 %, T 0.31 %, F_y 0.10 %, z 0.05 mm, θ1 0.06°.
With combined slip on the 3-D grid, for the test-bed wheel on its 16-step load grid around
its static load: DP 0.10 %, F_y 0.09 %, T 0.08 %, z 0.06 mm, θ1 0.11°.)
Finer grids shrink these; rebuild with ``loads_N``, ``slips``, ``slip_angles_rad``.

Inverse map (:meth:`ForceMap.slip_for_drawbar_pull`): the slip it returns makes the exact
model's DP match the demand within 0.6 % of the load (``ERROR_BOUND["inverse_drawbar_pull"]``;
largest seen 0.43 %). The slip itself is ill-conditioned where DP(s) flattens near its peak
(there a DP error of 0.4 % of the load can mean 0.1–0.2 in slip); below s = 0.3 it agrees with
the exact :func:`~slipctl.terramechanics.slip_for_forces` within 0.02.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
import zipfile
from dataclasses import asdict
from typing import Any

import casadi as ca
import numpy as np
from scipy.interpolate import NdBSpline, RegularGridInterpolator, make_interp_spline

from slipctl.errors import ConfigError
from slipctl.params import SoilParams, WheelParams
from slipctl.terramechanics import (
    INDEPENDENT,
    N_NODES,
    ContactModel,
    WheelForces,
    forces_at_load,
    wheel_forces,
)

# Accuracy of the default grids (module docstring). Fractions of the load (DP, F_y) or of
# load × r (T); sinkage in m; θ1 in rad. "far" holds for |s| >= 0.05.
ERROR_BOUND = {
    "all": {"drawbar_pull": 0.005, "lateral": 0.005, "torque": 0.006, "sinkage_m": 2.5e-4,
            "theta1_rad": math.radians(0.3)},
    "far": {"drawbar_pull": 0.004, "lateral": 0.004, "torque": 0.004, "sinkage_m": 1e-4,
            "theta1_rad": math.radians(0.1)},
    "inverse_drawbar_pull": 0.006,
}

# Extra error of the sensitivity correction (module docstring), same units as ERROR_BOUND.
SENSITIVITY_ERROR_BOUND = {"drawbar_pull": 0.008, "lateral": 0.01, "torque": 0.008,
                           "sinkage_m": 3e-4, "theta1_rad": math.radians(0.3)}

# Steps of the central differences of the sensitivity tables.
_DK = 0.2
_DN = 0.1
# Points per call of the exact model when a 3-D table is built.
_BUILD_CHUNK = 400
# Output order of the 3-D layout.
_OUTS = ("drawbar_pull_N", "torque_Nm", "sinkage_m", "theta1_rad", "lateral_N")

_DEFAULT_LOADS_N = np.geomspace(5.0, 250.0, 18)
_DEFAULT_SLIPS = np.round(np.linspace(-0.5, 0.9, 29), 12)  # holds s = 0 exactly
# Denser near β = 0, where F_y rises steeply for a skidding wheel (ρ = 1/(1+s) > 1).
_BETA_DEG = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.5, 7.0, 9.0, 11.5, 14.0, 17.0, 21.0,
                      26.0, 32.0, 39.0, 47.0, 60.0])
_DEFAULT_SLIP_ANGLES_RAD = np.radians(np.concatenate([-_BETA_DEG[:0:-1], _BETA_DEG]))

_FORMAT_VERSION = 2


def _grid(name: str, value: Any, default: np.ndarray, n_min: int = 4) -> np.ndarray:
    g = default.copy() if value is None else np.array(value, dtype=float).ravel()
    if g.size < n_min or not np.all(np.isfinite(g)) or not np.all(np.diff(g) > 0.0):
        raise ConfigError(f"ForceMap.{name} must be at least {n_min} finite, strictly increasing "
                          f"values, got {value!r}")
    return g


def _fingerprint(wheel: WheelParams, soil: SoilParams,
                 contact: ContactModel = INDEPENDENT, sensitivities: bool = False) -> str:
    return (repr(sorted(asdict(wheel).items())) + repr(sorted(asdict(soil).items()))
            + repr(sorted(asdict(contact).items())) + repr(bool(sensitivities)))


def _bspline(grid: list[np.ndarray], values: np.ndarray,
             casadi_outputs: int | None = None) -> tuple[ca.Function, NdBSpline]:
    """Tensor-product cubic interpolating spline of ``values`` (grid shape + (m,)).

    The coefficients are fitted axis by axis with scipy's not-a-knot interpolation (the tensor
    product of 1-D interpolants interpolates the grid), which takes milliseconds where
    ``casadi.interpolant``'s own global fit takes seconds on a 3-D grid. Returns the spline as
    a CasADi function (``casadi.bspline``: symbolic, differentiable) and as a scipy
    ``NdBSpline`` with the same knots and coefficients (fast vectorised numerics). The CasADi
    function carries the first ``casadi_outputs`` outputs (default all).
    """
    c = values
    knots = []
    for ax, g in enumerate(grid):
        sp = make_interp_spline(g, np.moveaxis(c, ax, 0), k=3, axis=0)
        c = np.moveaxis(sp.c, 0, ax)
        knots.append(np.asarray(sp.t, dtype=float))
    m = values.shape[-1] if casadi_outputs is None else casadi_outputs
    # CasADi wants the output index fastest, then the grid axes in Fortran order.
    coeffs = ca.DM(np.moveaxis(c[..., :m], -1, 0).ravel(order="F"))
    x = ca.MX.sym("x", len(grid))
    f = ca.Function("bspline", [x], [ca.bspline(x, coeffs, [k.tolist() for k in knots],
                                                 [3] * len(grid), m, {})])
    return f, NdBSpline(tuple(knots), c, 3)


class ForceMap:
    """Cubic-spline table of DP, F_y, T, z and θ1 over (load, slip, slip angle).

    Parameters
    ----------
    wheel, soil
        Wheel and soil of the exact model that is tabulated.
    loads_N
        Load grid [N], > 0, increasing (default 18 geometric steps over 5–250 N).
    slips
        Slip grid (default −0.5 … 0.9 in steps of 0.05).
    slip_angles_rad
        Slip-angle grid [rad] (default 37 angles over −60° … 60°, 0.5° apart near 0 and 13°
        apart at the ends).
    contact
        Contact options of the tabulated model (default: [D] with independent lateral shear).
    sensitivities
        Also tabulate the strength and sinkage-exponent sensitivities (module docstring), so
        :meth:`evaluate` accepts ``strength`` and ``sinkage_slip``.

    Notes
    -----
    The table is built in ``__init__`` (about 0.2 s for the default grids); use
    :meth:`save` / :meth:`from_file` / :meth:`cached` to keep it in an ``.npz`` file. Sign
    conventions as in :mod:`slipctl.terramechanics`. Accuracy: module docstring.
    """

    def __init__(self, wheel: WheelParams, soil: SoilParams, *, loads_N: Any = None,
                 slips: Any = None, slip_angles_rad: Any = None,
                 contact: ContactModel = INDEPENDENT, sensitivities: bool = False,
                 _tables: dict[str, np.ndarray] | None = None) -> None:
        self.wheel = wheel
        self.soil = soil
        self.contact = contact
        self.sensitivities = bool(sensitivities)
        # Every output on the 3-D grid when any of them depends on β or carries sensitivities.
        self._three_d = contact.combined_slip or self.sensitivities
        self.loads_N = _grid("loads_N", loads_N, _DEFAULT_LOADS_N)
        self.slips = _grid("slips", slips, _DEFAULT_SLIPS)
        self.slip_angles_rad = _grid("slip_angles_rad", slip_angles_rad,
                                     _DEFAULT_SLIP_ANGLES_RAD)
        if self.loads_N[0] <= 0.0:
            raise ConfigError(f"ForceMap.loads_N must be > 0, got {self.loads_N[0]:g}")
        if np.any(np.abs(self.slip_angles_rad) >= 0.5 * math.pi):
            raise ConfigError("ForceMap.slip_angles_rad must lie inside (-pi/2, pi/2)")
        self._tables = self._build() if _tables is None else _tables
        self._function = self._make_function()
        self._inverse = self._make_inverse()
        for g in (self.loads_N, self.slips, self.slip_angles_rad):
            g.setflags(write=False)

    # -- construction -------------------------------------------------------------------------

    def _build(self) -> dict[str, np.ndarray]:
        if self._three_d:
            return self._build_3d()
        ll, ss = np.meshgrid(self.loads_N, self.slips, indexing="ij")
        f2 = forces_at_load(ll, ss, 0.0, self.wheel, self.soil, n_nodes=N_NODES)
        nb = self.slip_angles_rad.size
        f3 = wheel_forces(f2.theta1_rad[..., None], ss[..., None], self.wheel, self.soil,
                          self.slip_angles_rad[None, None, :], n_nodes=N_NODES)
        assert f3.lateral_N.shape == (*ll.shape, nb)
        return {"drawbar_pull_N": f2.drawbar_pull_N, "torque_Nm": f2.torque_Nm,
                "sinkage_m": f2.sinkage_m, "theta1_rad": f2.theta1_rad,
                "lateral_N": f3.lateral_N}

    def _build_3d(self) -> dict[str, np.ndarray]:
        ll, ss, bb = np.meshgrid(self.loads_N, self.slips, self.slip_angles_rad, indexing="ij")

        flat = [a.ravel() for a in (ll, ss, bb)]
        warm: list[np.ndarray] = []

        def outs(soil: SoilParams, strength: float | None = None) -> np.ndarray:
            # In chunks: the load solve iterates its whole batch until every element has
            # converged, and large batches are memory-bound.
            res = np.empty((flat[0].size, len(_OUTS)))
            for n, i in enumerate(range(0, flat[0].size, _BUILD_CHUNK)):
                sl = slice(i, i + _BUILD_CHUNK)
                f = forces_at_load(flat[0][sl], flat[1][sl], flat[2][sl], self.wheel, soil,
                                   n_nodes=N_NODES, contact=self.contact, strength=strength,
                                   theta1_guess_rad=warm[n] if len(warm) > n else None)
                if len(warm) <= n:
                    warm.append(f.theta1_rad)
                res[sl] = np.stack([getattr(f, k) for k in _OUTS], axis=-1)
            return res.reshape(*ll.shape, len(_OUTS))

        base = outs(self.soil)
        tables = {k: base[..., i] for i, k in enumerate(_OUTS)}
        if self.sensitivities:
            kp, km = outs(self.soil, 1.0 + _DK), outs(self.soil, 1.0 - _DK)
            sp = dataclasses.replace(self.soil, n0=self.soil.n0 + _DN)
            sm = dataclasses.replace(self.soil, n0=self.soil.n0 - _DN)
            npl, nmi = outs(sp), outs(sm)
            fk, fkk = (kp - km) / (2 * _DK), (kp - 2 * base + km) / _DK**2
            fn, fnn = (npl - nmi) / (2 * _DN), (npl - 2 * base + nmi) / _DN**2
            # The cross term from one corner: what the separate quadratics do not explain.
            corner = outs(sp, 1.0 + _DK)
            fkn = (corner - base - _DK * fk - 0.5 * _DK**2 * fkk - _DN * fn
                   - 0.5 * _DN**2 * fnn) / (_DK * _DN)
            tables["sensitivity"] = np.stack([fk, fkk, fn, fnn, fkn], axis=-2)
        return tables

    def _make_function(self) -> ca.Function:
        if self._three_d:
            return self._make_function_3d()
        t = self._tables
        v2 = np.stack([t["drawbar_pull_N"], t["torque_Nm"], t["sinkage_m"], t["theta1_rad"]],
                      axis=-1)
        f2, self._nd2 = _bspline([self.loads_N, self.slips], v2)
        f3, self._nd3 = _bspline([self.loads_N, self.slips, self.slip_angles_rad],
                                 t["lateral_N"][..., None])
        lm, sm, bm = ca.MX.sym("load_N"), ca.MX.sym("slip"), ca.MX.sym("slip_angle_rad")
        lc = ca.fmin(ca.fmax(lm, self.loads_N[0]), self.loads_N[-1])
        sc = ca.fmin(ca.fmax(sm, self.slips[0]), self.slips[-1])
        bc = ca.fmin(ca.fmax(bm, self.slip_angles_rad[0]), self.slip_angles_rad[-1])
        # Below the smallest grid load, scale to zero at zero load (a lifted wheel).
        k = ca.fmin(ca.fmax(lm, 0.0) / self.loads_N[0], 1.0)
        out2 = f2(ca.vertcat(lc, sc))
        lat = f3(ca.vertcat(lc, sc, bc))
        return ca.Function(
            "force_map", [lm, sm, bm],
            [k * out2[0], k * lat, k * out2[1], k * out2[2], k * out2[3]],
            ["load_N", "slip", "slip_angle_rad"],
            ["drawbar_pull_N", "lateral_N", "torque_Nm", "sinkage_m", "theta1_rad"])

    def _make_function_3d(self) -> ca.Function:
        t = self._tables
        grid = [self.loads_N, self.slips, self.slip_angles_rad]
        values = np.stack([t[k] for k in _OUTS], axis=-1)
        self._nd_sens = None
        if self.sensitivities:
            sens = t["sensitivity"].reshape(*t["sensitivity"].shape[:3], -1)
            f3, self._nd_sens = _bspline(grid, np.concatenate([values, sens], axis=-1),
                                         casadi_outputs=len(_OUTS))
            nd = self._nd_sens
            self._nd3 = NdBSpline(nd.t, np.ascontiguousarray(nd.c[..., :len(_OUTS)]), 3)
        else:
            f3, self._nd3 = _bspline(grid, values)
        lm, sm, bm = ca.MX.sym("load_N"), ca.MX.sym("slip"), ca.MX.sym("slip_angle_rad")
        lc = ca.fmin(ca.fmax(lm, self.loads_N[0]), self.loads_N[-1])
        sc = ca.fmin(ca.fmax(sm, self.slips[0]), self.slips[-1])
        bc = ca.fmin(ca.fmax(bm, self.slip_angles_rad[0]), self.slip_angles_rad[-1])
        k = ca.fmin(ca.fmax(lm, 0.0) / self.loads_N[0], 1.0)
        out = f3(ca.vertcat(lc, sc, bc))
        return ca.Function(
            "force_map", [lm, sm, bm],
            [k * out[0], k * out[4], k * out[1], k * out[2], k * out[3]],
            ["load_N", "slip", "slip_angle_rad"],
            ["drawbar_pull_N", "lateral_N", "torque_Nm", "sinkage_m", "theta1_rad"])

    def _dp_at_zero_slip_angle(self, pts2: np.ndarray) -> np.ndarray:
        """Tabulated DP at β = 0 for (load, slip) points (n, 2)."""
        if not self._three_d:
            return self._nd2(pts2)[:, 0]
        pts = np.column_stack([pts2, np.zeros(pts2.shape[0])])
        return self._nd3(pts)[:, 0]

    def _make_inverse(self) -> tuple[np.ndarray, np.ndarray, RegularGridInterpolator]:
        """Table of slip over (load, q) on the rising branch of DP(s), q ∈ [0, 1] the position
        between DP at the lowest grid slip and the peak of DP along the row."""
        s_dense = np.linspace(self.slips[0], self.slips[-1], 20 * (self.slips.size - 1) + 1)
        ll, ss = np.meshgrid(self.loads_N, s_dense, indexing="ij")
        dp = self._dp_at_zero_slip_angle(np.stack([ll.ravel(), ss.ravel()], axis=-1)).reshape(
            ll.shape)
        # Denser towards the peak (q → 1), where the slip changes fast with DP.
        q = 1.0 - np.linspace(1.0, 0.0, 101) ** 2
        dp_lo = dp[:, 0]
        peak = np.argmax(dp, axis=1)
        dp_hi = dp[np.arange(dp.shape[0]), peak]
        table = np.empty((self.loads_N.size, q.size))
        for i, k in enumerate(peak):
            # Rising branch only; enforce monotonicity against spline wiggles at the ends.
            rise = np.maximum.accumulate(dp[i, :k + 1])
            table[i] = np.interp(dp_lo[i] + q * (dp_hi[i] - dp_lo[i]), rise, s_dense[:k + 1])
        interp = RegularGridInterpolator((self.loads_N, q), table, method="linear")
        return dp_lo, dp_hi, interp

    def slip_for_drawbar_pull(self, load_N: Any, drawbar_pull_N: Any) -> tuple[Any, Any]:
        """Inverse map: the slip at which the tabulated DP equals ``drawbar_pull_N`` [N].

        Rising branch of DP(s) only (the lower slip where DP peaks and falls again). Linear
        interpolation of a slip table over (load, position of DP between DP(s_min) and the DP
        peak). ``ok`` is False where the load is not positive, an input is not finite or the
        demand lies outside [DP(s_min), DP_peak] at that load (slip is then clipped to the end
        of the branch; 0.0 for bad input). Accuracy: module docstring.

        Returns
        -------
        slip, ok
            Arrays of the broadcast shape (floats/bool for scalars).
        """
        load, dp = np.broadcast_arrays(np.asarray(load_N, dtype=float),
                                       np.asarray(drawbar_pull_N, dtype=float))
        shape = load.shape
        load, dp = load.ravel(), dp.ravel()
        dp_lo, dp_hi, interp = self._inverse
        valid = np.isfinite(load) & np.isfinite(dp) & (load > 0.0)
        lc = np.clip(np.where(valid, load, self.loads_N[0]), self.loads_N[0], self.loads_N[-1])
        k = np.clip(np.where(valid, load, 1.0) / self.loads_N[0], 1e-12, 1.0)
        lo = np.interp(lc, self.loads_N, dp_lo)
        hi = np.interp(lc, self.loads_N, dp_hi)
        q = (np.where(valid, dp, 0.0) / k - lo) / (hi - lo)
        ok = valid & (q >= 0.0) & (q <= 1.0)
        slip = np.where(valid, interp(np.stack([lc, np.clip(q, 0.0, 1.0)], axis=-1)), 0.0)
        if shape == ():
            return float(slip[0]), bool(ok[0])
        return slip.reshape(shape), ok.reshape(shape)

    # -- evaluation ---------------------------------------------------------------------------

    def casadi_function(self) -> ca.Function:
        """The map as a CasADi function.

        ``(load_N, slip, slip_angle_rad) -> (drawbar_pull_N, lateral_N, torque_Nm, sinkage_m,
        theta1_rad)``, scalar inputs (use ``.map(n)`` for n wheels, or call it with 1×n rows).
        Differentiable (cubic B-splines; clamping outside the grid makes it flat there).
        """
        return self._function

    def evaluate(self, load_N: Any, slip: Any, slip_angle_rad: Any = 0.0, *,
                 strength: Any = None, sinkage_slip: Any = None) -> WheelForces:
        """Tabulated forces at (load, slip, slip angle); arrays broadcast.

        ``strength`` and ``sinkage_slip`` (as in :func:`~slipctl.terramechanics.wheel_forces`)
        need a map built with ``sensitivities=True``. Returns a
        :class:`~slipctl.terramechanics.WheelForces` like
        :func:`~slipctl.terramechanics.forces_at_load` (``load_N`` is the input load clipped at
        zero).
        """
        if strength is not None or sinkage_slip is not None:
            return self._evaluate_modified(load_N, slip, slip_angle_rad, strength, sinkage_slip)
        load, s, b = np.broadcast_arrays(np.asarray(load_N, dtype=float),
                                         np.asarray(slip, dtype=float),
                                         np.asarray(slip_angle_rad, dtype=float))
        shape = load.shape
        load = load.ravel()
        # The same clamping and low-load scaling as the CasADi function (written for few NumPy
        # calls: small batches are dominated by per-call cost).
        pts = np.empty((load.size, 3))
        np.minimum(np.maximum(load, self.loads_N[0]), self.loads_N[-1], out=pts[:, 0])
        np.minimum(np.maximum(s.ravel(), self.slips[0]), self.slips[-1], out=pts[:, 1])
        np.minimum(np.maximum(b.ravel(), self.slip_angles_rad[0]), self.slip_angles_rad[-1],
                   out=pts[:, 2])
        k = np.minimum(np.maximum(load * (1.0 / self.loads_N[0]), 0.0), 1.0)
        if self._three_d:
            out = self._nd3(pts) * k[:, None]
            return WheelForces(load_N=np.maximum(load, 0.0).reshape(shape),
                               drawbar_pull_N=out[:, 0].reshape(shape),
                               torque_Nm=out[:, 1].reshape(shape),
                               lateral_N=out[:, 4].reshape(shape),
                               sinkage_m=out[:, 2].reshape(shape),
                               theta1_rad=out[:, 3].reshape(shape))
        out2 = self._nd2(pts[:, :2]) * k[:, None]
        lat = self._nd3(pts)[:, 0] * k
        return WheelForces(load_N=np.maximum(load, 0.0).reshape(shape),
                           drawbar_pull_N=out2[:, 0].reshape(shape),
                           torque_Nm=out2[:, 1].reshape(shape), lateral_N=lat.reshape(shape),
                           sinkage_m=out2[:, 2].reshape(shape),
                           theta1_rad=out2[:, 3].reshape(shape))

    def _evaluate_modified(self, load_N: Any, slip: Any, slip_angle_rad: Any, strength: Any,
                           sinkage_slip: Any) -> WheelForces:
        if self._nd_sens is None:
            raise ConfigError("ForceMap.evaluate: strength and sinkage_slip need a map built "
                              "with sensitivities=True")
        arrs = [np.asarray(a, dtype=float) for a in (
            load_N, slip, slip_angle_rad, 1.0 if strength is None else strength,
            slip if sinkage_slip is None else sinkage_slip)]
        shape = arrs[0].shape
        if any(a.shape != shape for a in arrs):
            arrs = list(np.broadcast_arrays(*arrs))
            shape = arrs[0].shape
        load, s, b, kk, sz = (a.reshape(-1) for a in arrs)
        pts = np.empty((load.size, 3))
        np.minimum(np.maximum(load, self.loads_N[0]), self.loads_N[-1], out=pts[:, 0])
        np.minimum(np.maximum(s, self.slips[0]), self.slips[-1], out=pts[:, 1])
        np.minimum(np.maximum(b, self.slip_angles_rad[0]), self.slip_angles_rad[-1],
                   out=pts[:, 2])
        kl = np.minimum(np.maximum(load * (1.0 / self.loads_N[0]), 0.0), 1.0)
        v = self._nd_sens(pts).reshape(load.size, 6, 5)  # (point, term, output)
        dk = kk - 1.0
        dn = self.soil.n1 * (np.maximum(sz, 0.0) - np.maximum(pts[:, 1], 0.0))
        # Coefficients of the six terms per point, contracted in one call.
        coef = np.stack([np.ones_like(dk), dk, 0.5 * dk * dk, dn, 0.5 * dn * dn, dk * dn], -1)
        out = np.einsum("pt,pto->op", coef * kl[:, None], v)
        return WheelForces(load_N=np.maximum(load, 0.0).reshape(shape),
                           drawbar_pull_N=out[0].reshape(shape),
                           torque_Nm=out[1].reshape(shape),
                           lateral_N=out[4].reshape(shape),
                           sinkage_m=out[2].reshape(shape),
                           theta1_rad=out[3].reshape(shape))

    # -- storage ------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the grids, tables and the parameter fingerprint to an ``.npz`` file.

        The file is written under a temporary name in the same folder and renamed into place,
        so a reader never sees a half-written map. ``path`` is used as given (no ``.npz`` is
        appended).
        """
        target = os.fspath(path)
        folder = os.path.dirname(os.path.abspath(target))
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(target)}.", suffix=".tmp",
                                   dir=folder)
        try:
            arrays: dict[str, Any] = dict(self._tables)
            arrays.update(version=_FORMAT_VERSION,
                          fingerprint=_fingerprint(self.wheel, self.soil, self.contact,
                                                   self.sensitivities),
                          loads_N=self.loads_N, slips=self.slips,
                          slip_angles_rad=self.slip_angles_rad)
            with os.fdopen(fd, "wb") as fh:
                np.savez_compressed(fh, **arrays)
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o644)
            os.replace(tmp, target)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], wheel: WheelParams,
                  soil: SoilParams, *, contact: ContactModel = INDEPENDENT,
                  sensitivities: bool = False) -> ForceMap:
        """Load a map saved by :meth:`save`; raises ConfigError if it was built for other
        parameters, contact options or sensitivities, or by another format version."""
        with np.load(path, allow_pickle=False) as d:
            if int(d["version"]) != _FORMAT_VERSION:
                raise ConfigError(f"ForceMap file {os.fspath(path)!r} has format version "
                                  f"{int(d['version'])}, expected {_FORMAT_VERSION}")
            if str(d["fingerprint"]) != _fingerprint(wheel, soil, contact, sensitivities):
                raise ConfigError(f"ForceMap file {os.fspath(path)!r} was built for other wheel "
                                  f"or soil parameters or contact options")
            keys = list(_OUTS) + (["sensitivity"] if sensitivities else [])
            tables = {k: np.array(d[k]) for k in keys}
            return cls(wheel, soil, loads_N=d["loads_N"], slips=d["slips"],
                       slip_angles_rad=d["slip_angles_rad"], contact=contact,
                       sensitivities=sensitivities, _tables=tables)

    @classmethod
    def cached(cls, path: str | os.PathLike[str], wheel: WheelParams, soil: SoilParams, *,
               loads_N: Any = None, slips: Any = None, slip_angles_rad: Any = None,
               contact: ContactModel = INDEPENDENT, sensitivities: bool = False) -> ForceMap:
        """The map for these parameters and grids, from the file ``path`` if it holds exactly
        that map, else built and written there (atomically, replacing what was there).

        A missing ``.npz`` suffix is added to ``path`` (so the file written is the file read
        next time). Grids left out mean the default grids, and a file built on other grids
        (or for other parameters, by another format version, or unreadable) is rebuilt.
        """
        target = os.fspath(path)
        if not target.endswith(".npz"):
            target += ".npz"
        want = {"loads_N": _grid("loads_N", loads_N, _DEFAULT_LOADS_N),
                "slips": _grid("slips", slips, _DEFAULT_SLIPS),
                "slip_angles_rad": _grid("slip_angles_rad", slip_angles_rad,
                                         _DEFAULT_SLIP_ANGLES_RAD)}
        if os.path.isfile(target):
            try:
                fm: ForceMap | None = cls.from_file(target, wheel, soil, contact=contact,
                                                    sensitivities=sensitivities)
            except (ConfigError, OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
                fm = None  # another map, or a damaged file: build it again
            if fm is not None and all(np.array_equal(getattr(fm, k), v) for k, v in want.items()):
                return fm
        fm = cls(wheel, soil, loads_N=want["loads_N"], slips=want["slips"],
                 slip_angles_rad=want["slip_angles_rad"], contact=contact,
                 sensitivities=sensitivities)
        fm.save(target)
        return fm


__all__ = ["ForceMap", "ERROR_BOUND", "SENSITIVITY_ERROR_BOUND"]
