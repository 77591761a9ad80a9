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


@pytest.mark.parametrize("kind", [int, np.int64, np.float32, np.float64],
                         ids=lambda k: k.__name__)
def test_polyline_stores_its_corner_radius_as_the_float_it_was_checked_as(kind):
    corners = ((0.0, 0.0), (4.0, 0.0), (4.0, 4.0))
    p = PolylinePath(corners, corner_radius_m=kind(1))
    assert type(p.corner_radius_m) is float
    assert p == PolylinePath(corners, corner_radius_m=1.0)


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


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize("turn", [1.0, -1.0])
@pytest.mark.parametrize("past", [0.05, 0.3])
def test_past_the_end_of_a_270_degree_arc_the_path_goes_on_along_the_end_tangent(turn, past):
    # From (1, 0) heading ±y round 270° to (0, ∓1), heading +x: the end lies behind the
    # start tangent, so only the end's extension is the path there (§7.2).
    arc = ArcPath((0.0, 0.0), 1.0, 0.0, turn * 1.5 * math.pi)
    end = arc.point_at(arc.length_m)
    assert_allclose([end.x_m, end.y_m, _wrap(end.theta_d_rad)], [0.0, -turn, 0.0], atol=1e-12)
    pp = arc.project(past, -turn)
    assert_allclose([pp.progress_m, pp.l_e_m, _wrap(pp.theta_d_rad - end.theta_d_rad)],
                    [arc.length_m + past, 0.0, 0.0], atol=1e-12)
    assert_allclose([pp.x_m, pp.y_m], [past, -turn], atol=1e-12)
    # Left of the extension (towards the centre for a left turn) is positive.
    assert arc.project(past, -turn + 0.02).l_e_m == pytest.approx(0.02, abs=1e-12)


def test_the_paper_law_stops_just_past_the_end_of_a_270_degree_arc():
    from slipctl.controllers import SlipCompensationController
    from slipctl.params import RoverParams
    from slipctl.types import SlipState, VehicleState

    arc = ArcPath((0.0, 0.0), 1.0, 0.0, 1.5 * math.pi)
    law = SlipCompensationController(RoverParams.ishigami_testbed())
    cmd, info = law.step(VehicleState(0.05, -1.0, 0.0, 0.045), SlipState.zero(), arc, 0.0)
    assert info.status == "path_end"
    assert np.all(cmd.omega_radps == 0.0)


@pytest.mark.parametrize("make", [
    lambda: ArcPath((0.0, 0.0), 1.0, 0.3, 2 * math.pi),
    lambda: ArcPath((0.0, 0.0), 1.0, 0.3, -2 * math.pi),
    lambda: ArcPath((0.0, 0.0), 1.0, 0.3, 7.0),
])
def test_a_closed_circle_is_refused_it_has_no_end(make):
    with pytest.raises(ConfigError, match=r"ArcPath.sweep_rad = .* must be in \(-2\*pi, 2\*pi\)"):
        make()


@pytest.mark.parametrize("length", [2 * math.pi * 0.5, 4.0])
def test_an_arc_of_a_full_circle_or_more_is_refused_by_its_length(length):
    with pytest.raises(ConfigError, match=r"ArcPath length_m = .* must be in \(0, 2\*pi\*\|radius_m\|\)"):
        ArcPath.from_start((0.0, 0.0), 0.0, -0.5, length)


def _extended_arc_samples(arc, n=40001):
    """Dense points of the arc and of its end tangents (3 R long each), computed from the arc's
    parameters alone, with the spacing of the samples [m]."""
    t = math.copysign(1.0, arc.sweep_rad)
    r, a0, length = arc.radius_m, arc.start_angle_rad, arc.length_m
    cx, cy = arc.center_xy_m
    ang = a0 + t * np.linspace(0.0, length, n) / r
    on_arc = np.c_[cx + r * np.cos(ang), cy + r * np.sin(ang)]
    h0, h1 = a0 + t * math.pi / 2, ang[-1] + t * math.pi / 2
    e = np.linspace(0.0, 3.0 * r, n)
    back = on_arc[0] - np.c_[e * math.cos(h0), e * math.sin(h0)]
    ahead = on_arc[-1] + np.c_[e * math.cos(h1), e * math.sin(h1)]
    return np.r_[back, on_arc, ahead], max(length, 3.0 * r) / (n - 1)


def _extended_arc_point(arc, s):
    """The point at progress s of the arc extended by its end tangents, and its heading."""
    if 0.0 <= s <= arc.length_m:
        p = arc.point_at(s)
        return p.x_m, p.y_m, p.theta_d_rad
    e = arc.point_at(0.0 if s < 0 else arc.length_m)
    ds = s if s < 0 else s - arc.length_m
    return (e.x_m + ds * math.cos(e.theta_d_rad), e.y_m + ds * math.sin(e.theta_d_rad),
            e.theta_d_rad)


@given(radius=st.floats(0.2, 3.0), start=st.floats(-4.0, 4.0),
       sweep=st.floats(0.05, 2 * math.pi - 1e-3), turn=st.sampled_from([1.0, -1.0]),
       where=st.floats(0.0, 1.0), offset=st.floats(0.0, 0.5), direction=st.floats(0.0, 6.3))
def test_arc_projection_is_the_nearest_point_of_the_arc_extended_by_its_end_tangents(
        radius, start, sweep, turn, where, offset, direction):
    arc = ArcPath((0.4, -0.7), radius, start, turn * sweep)
    # A point within R/2 of the extended path: near the arc, or beyond either end.
    s0 = -radius + where * (arc.length_m + 2 * radius)
    x0, y0, _ = _extended_arc_point(arc, s0)
    x = x0 + offset * radius * math.cos(direction)
    y = y0 + offset * radius * math.sin(direction)
    pp = arc.project(x, y)
    fx, fy, heading = _extended_arc_point(arc, pp.progress_m)
    # The foot is the point of the extended path at the reported progress, with its heading
    # and the signed distance to it (left positive) as l_e.
    assert_allclose([pp.x_m, pp.y_m], [fx, fy], atol=1e-9)
    assert abs(_wrap(pp.theta_d_rad - heading)) < 1e-9
    assert_allclose(pp.l_e_m, -(x - fx) * math.sin(heading) + (y - fy) * math.cos(heading),
                    atol=1e-9)
    dist = math.hypot(x - fx, y - fy)
    assert_allclose(abs(pp.l_e_m), dist, atol=1e-9)
    rel = (turn * (math.atan2(y + 0.7, x - 0.4) - start)) % (2 * math.pi)
    if sweep > 1.5 * math.pi and rel <= sweep:
        # Past 270° the end tangents come back round into the swept span, beside the arc's
        # other end; there the arc itself is the path (without memory, a rover near one end
        # would otherwise be sent to the other).
        assert 0.0 <= pp.progress_m <= arc.length_m
        assert_allclose(abs(pp.l_e_m), abs(math.hypot(x - 0.4, y + 0.7) - radius), atol=1e-9)
        return
    pts, spacing = _extended_arc_samples(arc)
    nearest = float(np.min(np.hypot(pts[:, 0] - x, pts[:, 1] - y)))
    # No sample is nearer than the foot; the nearest sample is at most one spacing further.
    assert nearest >= dist - 1e-9
    assert nearest <= dist + spacing


def test_a_point_on_the_end_radius_of_an_arc_takes_the_arc_curvature():
    # Centre (0, 0), R = 2, from angle 0 a quarter turn left: the end is (0, 2), heading π.
    arc = ArcPath((0.0, 0.0), 2.0, 0.0, math.pi / 2)
    p = arc.project(0.0, 3.0)  # polar angle exactly π/2, the end of the sweep, 1 m outside
    assert_allclose([p.l_e_m, p.progress_m, p.theta_d_rad, p.curvature_1pm],
                    [-1.0, math.pi, math.pi, 0.5], atol=1e-12)


def test_a_corner_too_tight_for_the_radius_gets_a_fillet_of_half_the_shorter_leg():
    # Legs of 1 m, a 90° turn: the largest fillet that fits cuts 0.5 m off each leg, r = 0.5.
    p = PolylinePath(((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)), corner_radius_m=10.0)
    assert_allclose(p.length_m, 0.5 + 0.5 * math.pi / 2 + 0.5, rtol=1e-12)
    mid = p.point_at(0.5 + 0.25 * math.pi / 2)
    assert_allclose([mid.curvature_1pm, mid.theta_d_rad], [2.0, math.pi / 4], rtol=1e-12)
    assert_allclose([mid.x_m, mid.y_m], [0.5 + 0.5 * math.sin(math.pi / 4),
                                         0.5 - 0.5 * math.cos(math.pi / 4)], rtol=1e-12)


def test_a_point_before_a_polyline_start_has_negative_progress_along_the_first_leg():
    p = PolylinePath(((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)), corner_radius_m=10.0)
    pp = p.project(-0.5, 0.2)
    assert_allclose([pp.l_e_m, pp.progress_m, pp.x_m, pp.y_m], [0.2, -0.5, -0.5, 0.0],
                    atol=1e-12)


def test_polyline_point_at_a_segment_start_belongs_to_the_segment_that_starts_there():
    p = PolylinePath(((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)), corner_radius_m=10.0)
    # The fillet (r = 0.5) starts at progress 0.5: its curvature, not the straight's 0.
    at = p.point_at(0.5)
    assert_allclose([at.curvature_1pm, at.x_m, at.y_m], [2.0, 0.5, 0.0], atol=1e-12)
    assert p.point_at(0.4999).curvature_1pm == 0.0


def test_in_the_outer_wedge_of_an_unrounded_kink_the_lateral_error_keeps_its_sign():
    # A kink of 1e-10 rad to the left gets no fillet; far to the right of it neither leg's
    # perpendicular band holds the point, which goes to the kink: right of travel is negative.
    p = PolylinePath(((0.0, 0.0), (0.0, 1.0), (-1e-10, 2.0)))
    pp = p.project(1e6, 1.0 + 1e-6)
    assert_allclose([pp.l_e_m, pp.progress_m, pp.x_m, pp.y_m], [-1e6, 1.0, 0.0, 1.0],
                    rtol=1e-9, atol=1e-9)
