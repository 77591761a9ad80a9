"""Reference paths and the projection of a position onto them.

A path is an arc-length parametrised planar curve. ``project(x, y)`` returns the nearest point
with the signed lateral error l_e (positive when the rover is *left* of the path [I Fig. 2]), the
path heading θ_d, the curvature and the progress along the path. Beyond either end the path is
extended along its end tangent, so l_e stays meaningful when the rover overshoots and progress
may be < 0 or > length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from slipctl.errors import ConfigError


@dataclass(frozen=True, slots=True)
class PathPoint:
    """The projection of a position onto a path.

    Attributes
    ----------
    l_e_m
        Signed distance to the path, positive when the point is left of it [m].
    theta_d_rad
        Path heading at the projection (desired orientation θ_d) [rad].
    curvature_1pm
        Signed curvature at the projection, positive turning left [1/m].
    progress_m
        Arc length from the path's start to the projection [m] (extrapolated beyond the ends).
    x_m, y_m
        The projected point on the path (or its tangent extension) [m].
    """

    l_e_m: float
    theta_d_rad: float
    curvature_1pm: float
    progress_m: float
    x_m: float
    y_m: float


class Path(Protocol):
    """What controllers and experiments need of a reference path."""

    @property
    def length_m(self) -> float: ...

    def project(self, x_m: float, y_m: float) -> PathPoint: ...

    def point_at(self, progress_m: float) -> PathPoint: ...


def _finite(owner: str, name: str, value: float) -> float:
    if isinstance(value, (bool, np.bool_, str, bytes)) or value is None:
        raise ConfigError(f"{owner}.{name} = {value!r} must be a finite number")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{owner}.{name} = {value!r} must be a finite number") from None
    if not math.isfinite(v):
        raise ConfigError(f"{owner}.{name} = {value!r} must be finite")
    return v


def _xy(owner: str, name: str, value: object) -> tuple[float, float]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{owner}.{name} = {value!r} must be two finite numbers (x, y) in m") \
            from None
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{owner}.{name} = {value!r} must be two finite numbers (x, y) in m")
    return float(arr[0]), float(arr[1])


def _ray(anchor: PathPoint, sign: float, base: float, x: float,
         y: float) -> tuple[PathPoint, float]:
    """Projection onto the tangent ray at ``anchor`` (forwards for ``sign`` 1, backwards for −1),
    and the distance to it [m]. A point behind the ray's anchor is nearest to the anchor."""
    c, s = math.cos(anchor.theta_d_rad), math.sin(anchor.theta_d_rad)
    dx, dy = x - anchor.x_m, y - anchor.y_m
    along = sign * max(sign * (dx * c + dy * s), 0.0)
    fx, fy = anchor.x_m + along * c, anchor.y_m + along * s
    return (PathPoint(-dx * s + dy * c, anchor.theta_d_rad, 0.0, base + along, fx, fy),
            math.hypot(x - fx, y - fy))


def _extend(start: PathPoint, end: PathPoint, length: float, x: float, y: float) -> PathPoint:
    """Projection onto the nearer of the two tangent extensions beyond the ends.

    The start's extension runs backwards from the start along its heading, the end's forwards
    from the end (docs/design.md §7.2). Both are compared: beyond an arc of more than 180° the
    end lies behind the start tangent, and the start's extension alone would take a point just
    past the end back to the start. On a tie the end wins.
    """
    at_end, d_end = _ray(end, 1.0, length, x, y)
    at_start, d_start = _ray(start, -1.0, 0.0, x, y)
    return at_end if d_end <= d_start else at_start


@dataclass(frozen=True, slots=True)
class StraightPath:
    """A straight segment.

    Parameters
    ----------
    start_xy_m
        Start point (x, y) [m].
    heading_rad
        Direction of travel [rad].
    length_m
        Length [m], > 0.
    """

    start_xy_m: tuple[float, float]
    heading_rad: float
    length_m: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_xy_m", _xy("StraightPath", "start_xy_m", self.start_xy_m))
        object.__setattr__(self, "heading_rad",
                           _finite("StraightPath", "heading_rad", self.heading_rad))
        length = _finite("StraightPath", "length_m", self.length_m)
        if length <= 0:
            raise ConfigError(f"StraightPath.length_m = {length:g} is out of range: must be > 0")
        object.__setattr__(self, "length_m", length)

    def point_at(self, progress_m: float) -> PathPoint:
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        x0, y0 = self.start_xy_m
        return PathPoint(0.0, self.heading_rad, 0.0, progress_m, x0 + progress_m * c,
                         y0 + progress_m * s)

    def project(self, x_m: float, y_m: float) -> PathPoint:
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        dx, dy = x_m - self.start_xy_m[0], y_m - self.start_xy_m[1]
        along = dx * c + dy * s
        lat = -dx * s + dy * c
        return PathPoint(lat, self.heading_rad, 0.0, along, self.start_xy_m[0] + along * c,
                         self.start_xy_m[1] + along * s)


@dataclass(frozen=True, slots=True)
class ArcPath:
    """A circular arc.

    Parameters
    ----------
    center_xy_m
        Centre of the circle [m].
    radius_m
        Radius [m], > 0.
    start_angle_rad
        Polar angle of the start point as seen from the centre [rad].
    sweep_rad
        Swept angle [rad]: positive counter-clockwise (a left turn), negative clockwise;
        0 < |sweep_rad| < 2π (a closed circle has no end).

    Notes
    -----
    :meth:`project` projects a point whose polar angle about the centre lies within the swept
    span onto the arc, and any other point onto the nearer of the two end tangents (the start's
    backwards, the end's forwards), docs/design.md §7.2.
    """

    center_xy_m: tuple[float, float]
    radius_m: float
    start_angle_rad: float
    sweep_rad: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_xy_m", _xy("ArcPath", "center_xy_m", self.center_xy_m))
        r = _finite("ArcPath", "radius_m", self.radius_m)
        if r <= 0:
            raise ConfigError(f"ArcPath.radius_m = {r:g} is out of range: must be > 0")
        object.__setattr__(self, "radius_m", r)
        object.__setattr__(self, "start_angle_rad",
                           _finite("ArcPath", "start_angle_rad", self.start_angle_rad))
        sweep = _finite("ArcPath", "sweep_rad", self.sweep_rad)
        if sweep == 0 or abs(sweep) >= 2 * math.pi:
            # A closed circle has no end: a projection without memory cannot tell its end from
            # its start, so progress would wrap to 0 and never reach the length (§7.2).
            raise ConfigError(f"ArcPath.sweep_rad = {sweep:g} is out of range: must be in "
                              "(-2*pi, 2*pi) and not 0 (a closed circle has no end)")
        object.__setattr__(self, "sweep_rad", sweep)

    @classmethod
    def from_start(cls, start_xy_m: tuple[float, float], heading_rad: float,
                   signed_radius_m: float, length_m: float) -> ArcPath:
        """An arc that starts at ``start_xy_m`` heading ``heading_rad``.

        It turns left for ``signed_radius_m > 0`` and right for ``< 0``, over ``length_m`` of arc
        [m], less than a full circle (0 < ``length_m`` < 2π |``signed_radius_m``|).
        """
        signed_radius_m = _finite("ArcPath", "radius_m", signed_radius_m)
        length_m = _finite("ArcPath", "length_m", length_m)
        heading_rad = _finite("ArcPath", "heading_rad", heading_rad)
        if signed_radius_m == 0:
            raise ConfigError(f"ArcPath radius_m = {signed_radius_m!r} must be finite and not 0 "
                              "(> 0 turns left, < 0 turns right)")
        r = abs(signed_radius_m)
        if not (math.isfinite(length_m) and 0 < length_m < 2 * math.pi * r):
            raise ConfigError(f"ArcPath length_m = {length_m!r} is out of range: must be in "
                              f"(0, 2*pi*|radius_m|) = (0, {2 * math.pi * r:g}) m (a closed "
                              "circle has no end)")
        side = math.copysign(1.0, signed_radius_m)
        x0, y0 = _xy("ArcPath", "start_xy_m", start_xy_m)
        # The centre lies to the left of the heading for a left turn, to the right otherwise.
        cx = x0 - side * r * math.sin(heading_rad)
        cy = y0 + side * r * math.cos(heading_rad)
        start_angle = math.atan2(y0 - cy, x0 - cx)
        return cls((cx, cy), r, start_angle, side * length_m / r)

    @property
    def length_m(self) -> float:
        return self.radius_m * abs(self.sweep_rad)

    @property
    def _turn(self) -> float:
        return math.copysign(1.0, self.sweep_rad)

    def point_at(self, progress_m: float) -> PathPoint:
        t = self._turn
        ang = self.start_angle_rad + t * progress_m / self.radius_m
        cx, cy = self.center_xy_m
        return PathPoint(0.0, ang + t * math.pi / 2, t / self.radius_m, progress_m,
                         cx + self.radius_m * math.cos(ang), cy + self.radius_m * math.sin(ang))

    def project(self, x_m: float, y_m: float) -> PathPoint:
        t = self._turn
        cx, cy = self.center_xy_m
        dist = math.hypot(x_m - cx, y_m - cy)
        ang = math.atan2(y_m - cy, x_m - cx)
        # Angle travelled from the start in the direction of the sweep, in [0, 2π).
        rel = (t * (ang - self.start_angle_rad)) % (2 * math.pi)
        sweep = abs(self.sweep_rad)
        if rel > sweep:
            # Outside the arc's angular span: the nearer of the two end tangents.
            return _extend(self.point_at(0.0), self.point_at(self.length_m), self.length_m,
                           x_m, y_m)
        p = self.point_at(rel * self.radius_m)
        # Left of a left-turning arc is the inside: l_e = R − dist; for a right turn, dist − R.
        lat = t * (self.radius_m - dist)
        return PathPoint(lat, p.theta_d_rad, p.curvature_1pm, p.progress_m, p.x_m, p.y_m)


@dataclass(frozen=True, slots=True)
class PolylinePath:
    """A polyline through ``points_xy_m`` with its corners rounded by circular fillets.

    Curvature is piecewise constant (0 on the straights, ±1/R on the fillets), which keeps the
    curvature feed of controllers bounded. The fillet radius is ``corner_radius_m`` or, where a
    corner is too tight for it, the largest radius that fits (half of the shorter adjacent leg).

    Parameters
    ----------
    points_xy_m
        Vertices, shape (n, 2), n ≥ 2, no two consecutive points equal [m].
    corner_radius_m
        Fillet radius [m] (> 0).
    """

    points_xy_m: tuple[tuple[float, float], ...]
    corner_radius_m: float = 0.3
    _segments: tuple = ()
    _starts: tuple = ()

    def __post_init__(self) -> None:
        try:
            pts = np.asarray(self.points_xy_m, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"PolylinePath.points_xy_m = {self.points_xy_m!r} must be >= 2 "
                              "finite (x, y) points in m") from None
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2 or not np.all(np.isfinite(pts)):
            raise ConfigError(f"PolylinePath.points_xy_m must be >= 2 finite (x, y) points in m, "
                              f"got shape {pts.shape}")
        legs = np.diff(pts, axis=0)
        lens = np.hypot(legs[:, 0], legs[:, 1])
        if np.any(lens <= 1e-9):
            raise ConfigError("PolylinePath.points_xy_m has two consecutive equal points")
        rc = _finite("PolylinePath", "corner_radius_m", self.corner_radius_m)
        if not (math.isfinite(rc) and rc > 0):
            raise ConfigError(f"PolylinePath.corner_radius_m = {self.corner_radius_m!r} is out of "
                              "range: must be > 0")
        object.__setattr__(self, "corner_radius_m", rc)
        object.__setattr__(self, "points_xy_m", tuple(map(tuple, pts.tolist())))
        heads = np.arctan2(legs[:, 1], legs[:, 0])
        segs: list[StraightPath | ArcPath] = []
        cur = pts[0].copy()
        for i in range(len(legs)):
            end = pts[i + 1].copy()
            arc = None
            if i + 1 < len(legs):
                turn = float(np.angle(np.exp(1j * (heads[i + 1] - heads[i]))))
                if abs(turn) > 1e-9:
                    if abs(turn) > math.pi - 1e-6:
                        raise ConfigError(f"PolylinePath turns back on itself at point {i + 1}")
                    tan_half = math.tan(abs(turn) / 2)
                    r = min(rc, 0.5 * min(lens[i], lens[i + 1]) / tan_half)
                    cut = r * tan_half
                    end = pts[i + 1] - cut * legs[i] / lens[i]
                    arc = ArcPath.from_start((end[0], end[1]), float(heads[i]),
                                             math.copysign(r, turn), r * abs(turn))
            seg_len = float(np.hypot(*(end - cur)))
            if seg_len > 1e-12:
                segs.append(StraightPath((cur[0], cur[1]), float(heads[i]), seg_len))
            if arc is not None:
                segs.append(arc)
                e = arc.point_at(arc.length_m)
                cur = np.array([e.x_m, e.y_m])
            else:
                cur = end
        starts = np.concatenate([[0.0], np.cumsum([s.length_m for s in segs])])
        object.__setattr__(self, "_segments", tuple(segs))
        object.__setattr__(self, "_starts", tuple(starts.tolist()))

    @property
    def length_m(self) -> float:
        return self._starts[-1]

    def point_at(self, progress_m: float) -> PathPoint:
        i = int(np.clip(np.searchsorted(self._starts, progress_m, side="right") - 1, 0,
                        len(self._segments) - 1))
        p = self._segments[i].point_at(progress_m - self._starts[i])
        return PathPoint(0.0, p.theta_d_rad, p.curvature_1pm, progress_m, p.x_m, p.y_m)

    def project(self, x_m: float, y_m: float) -> PathPoint:
        best: PathPoint | None = None
        best_d = math.inf
        n = len(self._segments)
        for i, seg in enumerate(self._segments):
            p = seg.project(x_m, y_m)
            inside_lo = p.progress_m >= 0 or i == 0
            inside_hi = p.progress_m <= seg.length_m or i == n - 1
            if not (inside_lo and inside_hi):
                continue
            d = math.hypot(x_m - p.x_m, y_m - p.y_m)
            if d < best_d - 1e-12:
                best_d = d
                best = PathPoint(p.l_e_m, p.theta_d_rad, p.curvature_1pm,
                                 p.progress_m + self._starts[i], p.x_m, p.y_m)
        if best is None:  # in the outer wedge of a corner: nearest segment end
            ends = [self.point_at(s) for s in self._starts]
            k = int(np.argmin([math.hypot(x_m - e.x_m, y_m - e.y_m) for e in ends]))
            e = ends[k]
            c, s = math.cos(e.theta_d_rad), math.sin(e.theta_d_rad)
            lat = -(x_m - e.x_m) * s + (y_m - e.y_m) * c
            best = PathPoint(lat, e.theta_d_rad, e.curvature_1pm, e.progress_m, e.x_m, e.y_m)
        return best
