"""Height-map terrain, soil patches and the patched terrain."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.terrain import HeightMapTerrain, PatchedTerrain, PlaneTerrain, SoilPatch, surface_normal
from slipctl.errors import ConfigError
from slipctl.params import SoilParams

EXTENT = (-2.0, 3.0, -1.5, 2.5)


@settings(max_examples=40, deadline=None)
@given(slope=st.floats(0.0, 1.2), downhill=st.floats(-math.pi, math.pi),
       px=st.floats(-2.0, 3.0), py=st.floats(-1.5, 2.5))
def test_planar_height_map_equals_plane(slope: float, downhill: float, px: float,
                                        py: float) -> None:
    plane = PlaneTerrain(slope_rad=slope, downhill_rad=downhill)
    hm = HeightMapTerrain.from_plane(slope, downhill, EXTENT, 0.25)
    np.testing.assert_allclose(hm.height(px, py), plane.height(px, py), rtol=0, atol=1e-9)
    g_hm = hm.gradient(px, py)
    g_pl = plane.gradient(px, py)
    np.testing.assert_allclose(g_hm, g_pl, rtol=0, atol=1e-9)
    np.testing.assert_allclose(surface_normal(*g_hm), surface_normal(*g_pl), rtol=0, atol=1e-10)


def _bumpy(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 0.1 * np.sin(1.3 * x) * np.cos(0.7 * y) + 0.05 * x * y


def test_gradient_matches_finite_differences_of_the_interpolant() -> None:
    hm = HeightMapTerrain.from_function(_bumpy, (0.0, 2.0), (0.0, 1.5), 0.1)
    rng = np.random.default_rng(3)
    # Points strictly inside cells (not within h of an edge, where the derivative jumps).
    ix = rng.integers(0, 19, 200)
    iy = rng.integers(0, 14, 200)
    x = (ix + rng.uniform(0.05, 0.95, 200)) * 0.1
    y = (iy + rng.uniform(0.05, 0.95, 200)) * 0.1
    h = 1e-6
    fd_x = (hm.height(x + h, y) - hm.height(x - h, y)) / (2 * h)
    fd_y = (hm.height(x, y + h) - hm.height(x, y - h)) / (2 * h)
    gx, gy = hm.gradient(x, y)
    np.testing.assert_allclose(gx, fd_x, rtol=0, atol=1e-7)
    np.testing.assert_allclose(gy, fd_y, rtol=0, atol=1e-7)


def test_bilinear_interpolation_hand_case() -> None:
    # One cell with corners z00 = 0, z10 = 1, z01 = 2, z11 = 5, cell 2 m, origin (1, -1).
    hm = HeightMapTerrain(origin_xy_m=(1.0, -1.0), cell_m=2.0, heights_m=((0.0, 1.0), (2.0, 5.0)))
    # Centre: mean of the corners = 2.
    np.testing.assert_allclose(hm.height(2.0, 0.0), 2.0, rtol=0, atol=1e-12)
    # At fu = 0.25, fv = 0.5: z = 0.375*0 + 0.125*1 + 0.375*2 + 0.125*5 = 1.5.
    np.testing.assert_allclose(hm.height(1.5, 0.0), 1.5, rtol=0, atol=1e-12)
    # dz/dx = [(1-0)(1-fv) + (5-2) fv]/2 = 1 at fv = 0.5; dz/dy = [(2-0)(0.75) + (5-1)(0.25)]/2
    gx, gy = hm.gradient(1.5, 0.0)
    np.testing.assert_allclose([gx, gy], [1.0, 1.25], rtol=0, atol=1e-12)
    # Nodes are reproduced exactly.
    np.testing.assert_allclose(hm.height(3.0, 1.0), 5.0, rtol=0, atol=1e-12)


def test_outside_the_grid_is_clamped_to_the_edge() -> None:
    hm = HeightMapTerrain.from_function(_bumpy, (0.0, 1.0), (0.0, 1.0), 0.1)
    np.testing.assert_allclose(hm.height(-5.0, 0.37), hm.height(0.0, 0.37), rtol=0, atol=1e-12)
    np.testing.assert_allclose(hm.height(4.0, 9.0), hm.height(1.0, 1.0), rtol=0, atol=1e-12)
    gx, gy = hm.gradient(-5.0, 0.37)
    assert gx == 0.0
    np.testing.assert_allclose(gy, hm.gradient(0.0, 0.37)[1], rtol=0, atol=1e-12)


def test_from_function_grid_layout_and_vectorised_calls() -> None:
    hm = HeightMapTerrain.from_function(lambda x, y: x + 10 * y, (0.0, 0.3), (0.0, 0.2), 0.1)
    assert hm.shape == (3, 4)
    # heights_m[iy][ix] at (x0 + ix·cell, y0 + iy·cell)
    np.testing.assert_allclose(hm.heights_m[2][1], 0.1 + 10 * 0.2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(hm.extent_m, (0.0, 0.3, 0.0, 0.2), rtol=0, atol=1e-12)
    z = hm.height(np.array([0.05, 0.15]), np.array([[0.0], [0.1]]))
    assert z.shape == (2, 2)
    # Scalar-only function is evaluated point by point.
    hm2 = HeightMapTerrain.from_function(lambda x, y: math.hypot(x, y), (0, 1), (0, 1), 0.5)
    np.testing.assert_allclose(hm2.heights_m[2][2], math.sqrt(2), rtol=0, atol=1e-12)


def test_nan_position_gives_nan_not_an_exception() -> None:
    hm = HeightMapTerrain.from_function(_bumpy, (0.0, 1.0), (0.0, 1.0), 0.1)
    assert math.isnan(hm.height(float("nan"), 0.5))
    assert all(math.isnan(g) for g in hm.gradient(0.5, float("nan")))


def test_height_map_validation_names_the_field() -> None:
    with pytest.raises(ConfigError, match=r"heights_m\[1\]\[0\] = nan"):
        HeightMapTerrain(origin_xy_m=(0, 0), cell_m=1.0,
                         heights_m=((0.0, 1.0), (float("nan"), 1.0)))
    with pytest.raises(ConfigError, match=r"heights_m has shape \(1, 3\)"):
        HeightMapTerrain(origin_xy_m=(0, 0), cell_m=1.0, heights_m=((0.0, 1.0, 2.0),))
    with pytest.raises(ConfigError, match=r"cell_m = 0 is out of range"):
        HeightMapTerrain(origin_xy_m=(0, 0), cell_m=0.0, heights_m=((0.0, 1.0), (0.0, 1.0)))
    with pytest.raises(ConfigError, match="origin_xy_m"):
        HeightMapTerrain(origin_xy_m=(0, float("inf")), cell_m=1.0,
                         heights_m=((0.0, 1.0), (0.0, 1.0)))
    with pytest.raises(ConfigError, match="x_range"):
        HeightMapTerrain.from_function(_bumpy, (1.0, 0.0), (0.0, 1.0), 0.1)
    with pytest.raises(ConfigError, match="slope_rad"):
        HeightMapTerrain.from_plane(2.0, 0.0, EXTENT, 0.1)


SOFT = SoilParams.ding_simulant(n0=1.1, n1=0.3, shear_modulus_m=0.02)
HARD = SoilParams.ding_simulant(n0=1.1, n1=0.0, shear_modulus_m=0.005)


def test_patched_terrain_soil_and_delegation() -> None:
    base = PlaneTerrain(slope_rad=0.1)
    rect = SoilPatch(soil=SOFT, x_range_m=(1.0, 2.0), y_range_m=(-1.0, 1.0))
    disc = SoilPatch(soil=HARD, center_xy_m=(1.5, 0.0), radius_m=2.0)
    t = PatchedTerrain(base=base, patches=(rect, disc))
    assert t.soil_at(1.5, 0.0) is SOFT       # first matching patch wins
    assert t.soil_at(2.0, 1.0) is SOFT       # rectangle edges included
    assert t.soil_at(3.4, 0.0) is HARD       # only in the disc
    assert t.soil_at(3.6, 0.0) is None       # outside both
    assert t.soil_at(1.5 + 2.0 * math.cos(1.0), 2.0 * math.sin(1.0) - 1e-9) is HARD
    assert t.soil_at(10.0, 10.0) is None
    np.testing.assert_allclose(t.height(0.3, -2.0), base.height(0.3, -2.0), rtol=0, atol=0)
    np.testing.assert_allclose(t.gradient(0.3, -2.0), base.gradient(0.3, -2.0), rtol=0, atol=0)


def test_soil_patch_validation() -> None:
    with pytest.raises(ConfigError, match="needs a region"):
        SoilPatch(soil=SOFT)
    with pytest.raises(ConfigError, match="not both"):
        SoilPatch(soil=SOFT, x_range_m=(0, 1), y_range_m=(0, 1), radius_m=1.0)
    with pytest.raises(ConfigError, match="needs both x_range_m and y_range_m"):
        SoilPatch(soil=SOFT, x_range_m=(0, 1))
    with pytest.raises(ConfigError, match=r"x_range_m = \(1, 0\)"):
        SoilPatch(soil=SOFT, x_range_m=(1, 0), y_range_m=(0, 1))
    with pytest.raises(ConfigError, match=r"radius_m = -1 is out of range"):
        SoilPatch(soil=SOFT, center_xy_m=(0, 0), radius_m=-1.0)
    with pytest.raises(ConfigError, match="must be a SoilParams"):
        SoilPatch(soil="sand", center_xy_m=(0, 0), radius_m=1.0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"patches\[0\]"):
        PatchedTerrain(base=PlaneTerrain(slope_rad=0.0), patches=("x",))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="is not a Terrain"):
        PatchedTerrain(base=3.0, patches=())  # type: ignore[arg-type]


def test_scalar_and_array_paths_agree_inside_and_outside() -> None:
    hm = HeightMapTerrain.from_function(_bumpy, (-1.0, 1.0), (0.0, 1.5), 0.1)
    rng = np.random.default_rng(9)
    x = rng.uniform(-2.0, 2.0, 300)
    y = rng.uniform(-1.0, 2.5, 300)
    x[:3] = [-1.0, 1.0, 0.3]  # grid edges and a node
    y[:3] = [0.0, 1.5, 0.7]
    h_arr = hm.height(x, y)
    gx_arr, gy_arr = hm.gradient(x, y)
    for i in range(x.size):
        np.testing.assert_allclose(hm.height(float(x[i]), float(y[i])), h_arr[i],
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(hm.gradient(x[i], y[i]), (gx_arr[i], gy_arr[i]),
                                   rtol=0, atol=1e-12)
    bad = hm.gradient(np.array([np.nan, 0.0]), np.array([0.5, 0.5]))
    assert math.isnan(bad[0][0]) and math.isfinite(bad[0][1])


def test_a_disc_patch_includes_its_boundary() -> None:
    disc = SoilPatch(soil=HARD, center_xy_m=(1.0, -1.0), radius_m=0.5)
    assert disc.contains(1.5, -1.0) and disc.contains(1.0, -0.5)  # exactly on the circle
    assert not disc.contains(1.5 + 1e-12, -1.0)
    assert PatchedTerrain(base=PlaneTerrain(slope_rad=0.0), patches=(disc,)).soil_at(0.5, -1.0) \
        is HARD


def test_surface_normal_is_the_unit_upward_normal_of_the_gradient() -> None:
    n = surface_normal(0.1, -0.2)
    np.testing.assert_allclose(n, np.array([-0.1, 0.2, 1.0]) / math.sqrt(1.05), rtol=1e-12)
    # Broadcast over arrays, shape (..., 3); its component along the gradient step is 0.
    nn = surface_normal(np.array([0.0, 0.3]), np.array([0.0, 0.4]))
    np.testing.assert_allclose(nn[0], [0.0, 0.0, 1.0], atol=0)
    np.testing.assert_allclose(nn[1] @ np.array([1.0, 0.0, 0.3]), 0.0, atol=1e-15)
    np.testing.assert_allclose(nn[1] @ np.array([0.0, 1.0, 0.4]), 0.0, atol=1e-15)
