"""Camera model of the imprint camera: metric scale and the view homography (pure NumPy).

The camera looks at the track behind a wheel. Its *rectified* view is a nadir view of the
ground with a uniform scale of ``px_per_m`` pixels per metre: column u runs along the track
(direction of travel, +x), row v across it (+y), the ground origin at the image centre. A
camera tilted by ``tilt_rad`` about the across-track axis, looking at the same ground point
from ``distance_m``, sees the ground through the homography ``H`` (rectified pixel → observed
pixel); the estimator undoes it (view correction, [T Sec. V-A]).

Both the simulator (to render) and the estimator (to correct) use this class, so it lives in
the core package and needs nothing but NumPy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slipctl._validate import check_int, check_range
from slipctl.errors import ConfigError


@dataclass(frozen=True, slots=True, kw_only=True)
class ImprintCamera:
    """Pinhole camera over the wheel track.

    Parameters
    ----------
    px_per_m
        Scale of the rectified (nadir) view at the ground [px/m].
    image_size
        (height, width) of the image [px].
    tilt_rad
        Tilt of the optical axis from the vertical, about the across-track axis [rad];
        0 is a nadir view. |tilt| < 60°.
    distance_m
        Distance from the camera centre to the ground point at the image centre [m].
    track_offset_m
        Distance along the track from the imaged wheel's contact point back to the ground point
        at the image centre [m]: an image shows the track laid down when the wheel was that far
        back, a delay of offset / speed (0: no delay known).
    """

    px_per_m: float
    image_size: tuple[int, int] = (480, 640)
    tilt_rad: float = 0.0
    distance_m: float = 0.5
    track_offset_m: float = 0.0

    def __post_init__(self) -> None:
        o = "ImprintCamera"
        object.__setattr__(self, "px_per_m",
                           check_range(o, "px_per_m", self.px_per_m, 0.0, None, lo_open=True))
        try:
            h, w = self.image_size
        except (TypeError, ValueError):
            raise ConfigError(
                f"{o}.image_size = {self.image_size!r} must be (height, width)") from None
        size = (check_int(o, "image_size[0]", h, 16, 20000),
                check_int(o, "image_size[1]", w, 16, 20000))
        object.__setattr__(self, "image_size", size)
        object.__setattr__(self, "tilt_rad", check_range(
            o, "tilt_rad", self.tilt_rad, -math.pi / 3, math.pi / 3, lo_open=True, hi_open=True))
        object.__setattr__(self, "distance_m", check_range(
            o, "distance_m", self.distance_m, 0.0, None, lo_open=True))
        object.__setattr__(self, "track_offset_m", check_range(
            o, "track_offset_m", self.track_offset_m, 0.0, None))

    @property
    def m_per_px(self) -> float:
        """Ground size of one rectified pixel [m/px]."""
        return 1.0 / self.px_per_m

    @property
    def focal_px(self) -> float:
        """Focal length [px] that gives ``px_per_m`` at the image centre, f = px_per_m · D."""
        return self.px_per_m * self.distance_m

    @property
    def principal_point(self) -> tuple[float, float]:
        """Image centre (c_u, c_v) [px]."""
        h, w = self.image_size
        return (0.5 * (w - 1), 0.5 * (h - 1))

    def rect_matrix(self) -> np.ndarray:
        """A: ground (x, y, 1) [m] → rectified pixel (u, v, 1)."""
        cu, cv = self.principal_point
        k = self.px_per_m
        return np.array([[k, 0.0, cu], [0.0, k, cv], [0.0, 0.0, 1.0]])

    def ground_homography(self) -> np.ndarray:
        """H_g: ground (x, y, 1) [m] → observed pixel (u, v, 1), H_g = K [r1 r2 t].

        Camera axes at zero tilt: x_c along the track, y_c across, z_c down into the ground.
        Tilting rotates the camera about y_c; the camera stays at ``distance_m`` from the ground
        origin along its optical axis, so t = (0, 0, D) in camera coordinates.
        """
        cu, cv = self.principal_point
        f = self.focal_px
        kmat = np.array([[f, 0.0, cu], [0.0, f, cv], [0.0, 0.0, 1.0]])
        c, s = math.cos(self.tilt_rad), math.sin(self.tilt_rad)
        r_wc = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # camera → world
        r = r_wc.T  # world → camera
        m = np.column_stack([r[:, 0], r[:, 1], np.array([0.0, 0.0, self.distance_m])])
        return kmat @ m

    @property
    def homography(self) -> np.ndarray:
        """H: rectified pixel → observed pixel (3×3, normalised so H[2, 2] = 1).

        The identity for a nadir camera. The estimator samples the observed image at H·p for
        every rectified pixel p (view correction).
        """
        hm = self.ground_homography() @ np.linalg.inv(self.rect_matrix())
        return hm / hm[2, 2]

    @property
    def is_nadir(self) -> bool:
        """True when no view correction is needed (zero tilt)."""
        return self.tilt_rad == 0.0

    def rect_to_observed(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map rectified pixel coordinates to observed pixel coordinates."""
        return _apply(self.homography, u, v)

    def observed_to_rect(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map observed pixel coordinates to rectified pixel coordinates."""
        return _apply(np.linalg.inv(self.homography), u, v)


def _apply(hm: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    den = hm[2, 0] * u + hm[2, 1] * v + hm[2, 2]
    return ((hm[0, 0] * u + hm[0, 1] * v + hm[0, 2]) / den,
            (hm[1, 0] * u + hm[1, 1] * v + hm[1, 2]) / den)


__all__ = ["ImprintCamera"]
