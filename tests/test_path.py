"""Reference paths: projection, signed lateral error (left positive), heading and curvature."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from slipctl.errors import ConfigError
from slipctl.path import ArcPath, PolylinePath, StraightPath


def test_straight_projection_hand_case():
    p = StraightPath((1.0, 2.0), math.pi / 2, 3.0)  # heading +y
    pp = p.project(0.5, 3.0)  # 0.5 m to the left of travel (−x side), 1 m along
    assert_allclose([pp.l_e_m, pp.progress_m, pp.theta_d_rad, pp.curvature_1pm],
                    [0.5, 1.0, math.pi / 2, 0.0], atol=1e-12)
    assert_allclose([pp.x_m, pp.y_m], [1.0, 3.0], atol=1e-12)
    # Beyond the end: the tangent extension.
    assert_allclose(p.project(1.2, 6.0).progress_m, 4.0)


def test_arc_turns_left_for_positive_radius_and_right_for_negative():
    left = ArcPath.from_start((0.0, 0.0), 0.0, 2.0, 2 * math.pi)  # half circle of radius 2
    assert_allclose(left.center_xy_m, (0.0, 2.0), atol=1e-12)
    end = left.point_at(left.length_m)
    assert_allclose([end.x_m, end.y_m, end.theta_d_rad], [0.0, 4.0, math.pi], atol=1e-12)
    assert left.point_at(1.0).curvature_1pm == pytest.approx(0.5)
    right = ArcPath.from_start((0.0, 0.0), 0.0, -2.0, 2 * math.pi)
    assert_allclose(right.center_xy_m, (0.0, -2.0), atol=1e-12)
    assert right.point_at(1.0).curvature_1pm == pytest.approx(-0.5)
    assert_allclose(right.point_at(right.length_m).y_m, -4.0, atol=1e-12)


@pytest.mark.parametrize("radius", [1.5, -1.5])
def test_arc_lateral_error_is_positive_on_the_left(radius):
    arc = ArcPath.from_start((0.0, 0.0), 0.3, radius, 2.0)
    p = arc.point_at(1.0)
    n = np.array([-math.sin(p.theta_d_rad), math.cos(p.theta_d_rad)])  # left normal
    q = arc.project(p.x_m + 0.1 * n[0], p.y_m + 0.1 * n[1])
    assert_allclose([q.l_e_m, q.progress_m], [0.1, 1.0], atol=1e-12)


@given(st.floats(0.0, 1.0), st.floats(-0.15, 0.15))
def test_polyline_projection_of_offset_points(frac, offset):
    p = PolylinePath(((0.0, 0.0), (1.0, 0.0), (1.5, 1.0), (3.0, 1.0)), corner_radius_m=0.3)
    s = frac * p.length_m
    a = p.point_at(s)
    n = np.array([-math.sin(a.theta_d_rad), math.cos(a.theta_d_rad)])
    q = p.project(a.x_m + offset * n[0], a.y_m + offset * n[1])
    assert_allclose(q.l_e_m, offset, atol=1e-9)
    assert_allclose(q.progress_m, s, atol=1e-9)


def test_polyline_has_bounded_curvature_and_continuous_heading():
    p = PolylinePath(((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)), corner_radius_m=0.2)
    # A 90° fillet of radius 0.2 shortens the corner by 2*0.2 - 0.2*pi/2.
    assert_allclose(p.length_m, 2.0 - 0.4 + 0.2 * math.pi / 2, rtol=1e-12)
    s = np.linspace(0, p.length_m, 2001)
    pts = [p.point_at(x) for x in s]
    kappa = np.array([q.curvature_1pm for q in pts])
    heading = np.unwrap([q.theta_d_rad for q in pts])
    assert np.max(np.abs(kappa)) == pytest.approx(5.0)
    assert np.max(np.abs(np.diff(heading))) < 5.0 * (s[1] - s[0]) * 1.01
    xy = np.array([[q.x_m, q.y_m] for q in pts])
    assert np.max(np.hypot(*np.diff(xy, axis=0).T)) < (s[1] - s[0]) * 1.0001


@pytest.mark.parametrize(("make", "match"), [
    (lambda: StraightPath((0, 0), 0.0, -1.0), "length_m"),
    (lambda: StraightPath((0, math.nan), 0.0, 1.0), "start_xy_m"),
    (lambda: ArcPath((0, 0), 0.0, 0.0, 1.0), "radius_m"),
    (lambda: ArcPath.from_start((0, 0), 0.0, 0.0, 1.0), "radius_m"),
    (lambda: PolylinePath(((0, 0),)), "points_xy_m"),
    (lambda: PolylinePath(((0, 0), (0, 0), (1, 0))), "equal points"),
])
def test_invalid_paths_raise_config_errors(make, match):
    with pytest.raises(ConfigError, match=match):
        make()
