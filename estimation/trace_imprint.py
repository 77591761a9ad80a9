"""Slip ratio and side-slip angle from an image of a wheel's trace imprint [T Sec. IV–V].

Two layers:

* the estimation models, plain functions of measured features: the slip ratio from the
  trace-unit spacing [T eq 18], the side-slip angle from the departure-phase shape [T eq 17],
  and the lug-trace slip of the s2 definition [D eq 15];
* :class:`ImprintEstimator`, the image pipeline of [T Sec. V]: view correction (homography),
  Retinex illumination correction, Otsu threshold, morphological opening, small-region
  elimination, segmentation into trace units and Hough lines, followed by the features above.
  Beside the segmentation-based spacing it measures the spacing spectrally (the fundamental of
  the de-skewed trace profile), and beside the Hough angle it measures the angle with the
  structure tensor, refined by the phase of the fundamental in the two halves of the band.
  The spectral spacing and the refined angle are the reported values; the segmentation and
  Hough values are kept for comparison (they need clean binary units, which faint high-slip
  traces do not give).

Geometry of the image (see :mod:`slipctl.imprint_camera`): after view correction the track
runs along the image columns (u, direction of travel) and across the rows (v); the scale is
the camera's. The departure-phase lines lean by β from the across-track direction, so the
analysis band is kept inside the region where only departure-phase lines exist: within
b_w cos β − b_all/2 of the track centreline, with b_all the measured contour distance.

Every expected failure has a reason: a bad image, a missing trace, a merged/broken trace (slip
beyond the method's range, [T Sec. VI-B]) or features outside the method's range give
``ok=False``, a ``reason`` string from :data:`REASONS` and NaN for every number; each stage of
the pipeline checks what it needs before the next one uses it. There is no catch-all: an
exception from :meth:`ImprintEstimator.estimate` is a defect of this code, and it propagates so
that it is seen (a caller that must not stop, such as a rover's estimation loop, decides itself
what to do with one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from slipctl._validate import check_range
from slipctl.errors import ConfigError
from slipctl.imprint_camera import ImprintCamera
from slipctl.params import WheelParams

# ---------------------------------------------------------------------------------------------
# Estimation models
# ---------------------------------------------------------------------------------------------


def slip_ratio_from_trace(dx_p_m: Any, n_lugs: int, r_s_m: float,
                          theta1_rad: Any = math.pi / 2) -> Any:
    """Slip ratio from the trace-unit spacing, s = 1 − Δx_p n sin θ1 / (2π r_s) [T eq 18].

    Parameters
    ----------
    dx_p_m
        Trace-unit spacing along the track Δx_p [m].
    n_lugs
        Number of lugs n.
    r_s_m
        Shearing radius r_s [m] (the slip definition follows from it, [D eq 2]).
    theta1_rad
        Angle θ1 between the departure-phase centreline and the trace contour [rad];
        π/2 without side slip.

    Returns
    -------
    Slip ratio s̄ [-] (float for scalar input).
    """
    s = 1.0 - np.asarray(dx_p_m, dtype=float) * n_lugs * np.sin(
        np.asarray(theta1_rad, dtype=float)) / (2.0 * np.pi * r_s_m)
    return float(s) if s.ndim == 0 else s


def side_slip_from_trace(b1_m: Any, l1_m: Any) -> Any:
    """Side-slip angle from the departure phase, β = π/2 − atan(b1 / l1) [T eq 17].

    Written with ``atan2(b1, l1)`` so that l1 = 0 (no side slip) gives β = 0 and a negative
    (signed) l1 gives a negative β.

    Parameters
    ----------
    b1_m
        Width of the departure phase across the track, b1 = b_w sin θ1 [m].
    l1_m
        Signed length of the departure phase along the track, l1 = b_w cos θ1 [m].

    Returns
    -------
    β_s [rad] (float for scalar input).
    """
    beta = 0.5 * np.pi - np.arctan2(np.asarray(b1_m, dtype=float), np.asarray(l1_m, dtype=float))
    return float(beta) if beta.ndim == 0 else beta


def slip_ratio_from_lug_spacing(L_m: Any, n_lugs: int, r_tip_m: float) -> Any:
    """Slip ratio s2 from the lug-trace spacing L [D eq 15].

    ŝ2 = 1 − L / ((r + h) γ_L) when L ≤ (r + h) γ_L (driving), and
    ŝ2 = (r + h) γ_L / L − 1 when L > (r + h) γ_L (skidding), with γ_L = 2π / n.
    Convert to another definition with :func:`slipctl.slip.convert_slip_ratio`.

    Parameters
    ----------
    L_m
        Distance between the prints of two neighbouring lugs [m] (> 0).
    n_lugs
        Number of lugs n_L.
    r_tip_m
        Lug-tip radius r + h [m].

    Returns
    -------
    ŝ2 ∈ [−1, 1] (float for scalar input; NaN where L ≤ 0).
    """
    L = np.asarray(L_m, dtype=float)
    arc = r_tip_m * 2.0 * np.pi / n_lugs
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(L <= arc, 1.0 - L / arc, arc / L - 1.0)
    s = np.where(L > 0.0, s, np.nan)
    return float(s) if s.ndim == 0 else s


# ---------------------------------------------------------------------------------------------
# Image pipeline
# ---------------------------------------------------------------------------------------------

#: Every reason string :meth:`ImprintEstimator.estimate` can return with ``ok=False``, and the
#: stage that gives it:
#:
#: - input checks: ``"wrong dtype: expected uint8"`` (not a uint8 NumPy array),
#:   ``"wrong shape: expected 2-D gray image"``, ``"wrong size: image does not match the
#:   camera"``, ``"blank image"`` (less than 8 gray levels between darkest and brightest pixel);
#: - contour search: ``"no trace found"`` (no rows with a strong along-track gradient, or the
#:   rows found are not as wide as a track of this wheel: 0.8–1.7 b_w; renders of
#:   |β| ≤ 50° give 1.0–1.5 b_w);
#: - contours without units, angle, spectrum, slip: ``"trace merged or broken"`` (a rut without
#:   units, no measurable line angle, no clear spectral fundamental, or s > ``max_slip``);
#: - final range check: ``"features out of range"`` (s < ``min_slip`` or |β| >
#:   ``max_side_slip_rad``: the features are not those of a trace the method can read).
REASONS = (
    "wrong dtype: expected uint8",
    "wrong shape: expected 2-D gray image",
    "wrong size: image does not match the camera",
    "blank image",
    "no trace found",
    "trace merged or broken",
    "features out of range",
)

# Accepted width of the detected track (contour distance b_all) relative to the wheel width.
_TRACK_WIDTH_RANGE = (0.8, 1.7)

_NAN = float("nan")


@dataclass(frozen=True, slots=True)
class TraceEstimate:
    """Result of :meth:`ImprintEstimator.estimate`. All numbers are NaN when ``ok`` is False.

    Attributes
    ----------
    ok, reason
        Whether the estimate is valid; ``reason`` is "" when ok, else one of :data:`REASONS`.
    slip
        Slip ratio s̄ [T eq 18] with the wheel's shearing radius [-].
    side_slip_rad
        Side-slip angle β_s [T eq 17] [rad].
    dx_p_m
        Trace-unit spacing Δx_p along the track (spectral estimate) [m].
    theta1_rad
        θ1 = π/2 − β_s: departure-phase centreline to contour [rad].
    b1_m, l1_m
        Departure-phase width and signed length of a lug of the wheel's width b_w along the
        measured centreline, b1 = b_w sin θ1, l1 = b_w cos θ1 [m].
    dx_p_spectral_m, dx_p_segmentation_m
        Δx_p from the fundamental of the de-skewed profile, and from the centroids of the
        segmented trace units (NaN if fewer than three units were segmented) [m].
    theta1_hough_rad
        θ1 from the Hough lines alone (before the structure-tensor refinement) [rad].
    slip_std, side_slip_std_rad, dx_p_std_m
        One-sigma uncertainty: Δx_p from the spread of its harmonic and segmentation
        estimates, β from the Hough/tensor disagreement, both with a floor; slip propagated
        from the two through [T eq 18].
    track_width_m
        Distance between the detected trace contours, b_all [m].
    n_units
        Number of segmented trace units.
    spectral_snr
        Power of the spectral peak over the median power of the searched band.
    """

    ok: bool
    reason: str
    slip: float = _NAN
    side_slip_rad: float = _NAN
    dx_p_m: float = _NAN
    theta1_rad: float = _NAN
    b1_m: float = _NAN
    l1_m: float = _NAN
    dx_p_spectral_m: float = _NAN
    dx_p_segmentation_m: float = _NAN
    theta1_hough_rad: float = _NAN
    slip_std: float = _NAN
    side_slip_std_rad: float = _NAN
    dx_p_std_m: float = _NAN
    track_width_m: float = _NAN
    n_units: int = 0
    spectral_snr: float = _NAN

    @classmethod
    def failed(cls, reason: str) -> TraceEstimate:
        """A failed estimate: ``ok=False``, the reason, NaN everywhere."""
        return cls(ok=False, reason=reason)


#: The stage images of :meth:`ImprintEstimator.inspect`, in pipeline order [T Fig. 15].
STAGES = ("0_input", "1_view_corrected", "2_retinex", "3_binary", "4_opened", "5_filtered",
          "6_segmentation", "7_features")


@dataclass(frozen=True, slots=True)
class ImprintInspection:
    """What :meth:`ImprintEstimator.inspect` returns.

    Attributes
    ----------
    estimate
        The estimate, as :meth:`ImprintEstimator.estimate` gives it.
    stages
        One uint8 image of the camera's size per name in :data:`STAGES`: the input, the
        view-corrected image, Retinex over the track rows, Otsu binary, opened and filtered
        images and the segmentation over the analysed band, and the view-corrected image with
        the measured features drawn in.
    geometry
        What the pipeline measured, in pixels of the view-corrected image, as far as it got:
        ``v_top``, ``v_bot``, ``v_c`` (contour rows and track centre), ``va``, ``vb`` (analysed
        band, rows va..vb−1), ``tan_beta`` (lean of the unit lines), ``period_px``, ``x_dark``
        (unit spacing and the darkest point of the profile, on the centre row).
    failed_step
        The pipeline step that refused the image ("" when the estimate is valid).
    filled
        Stages after the input that the pipeline did not reach, computed for inspection only.
    """

    estimate: TraceEstimate
    stages: dict[str, np.ndarray]
    geometry: dict[str, Any]
    failed_step: str
    filled: tuple[str, ...]


# Floors of the reported uncertainties (quantisation of the pipeline).
_DX_STD_FLOOR_PX = 0.1
_BETA_STD_FLOOR_RAD = math.radians(0.1)


class ImprintEstimator:
    """Trace-imprint image → (s, β) [T Sec. V], for one wheel and one calibrated camera.

    Parameters
    ----------
    wheel
        The imaged wheel (n, r_s, b_w, r + h).
    camera
        The camera model: scale [m/px] and view homography.
    max_slip
        Largest slip the method reports; a larger estimate means the trace units have merged
        [T Sec. VI-B: the method fails beyond s ≈ 0.6]. Default 0.65.
    min_snr
        Smallest spectral peak-to-median power ratio accepted as a periodic trace.
    min_slip
        Smallest slip searched for (skidding wheels space their units wider) [-]; a smaller
        estimate is refused ("features out of range").
    max_side_slip_rad
        Largest side-slip angle |β| reported [rad]; default 60° (rendered tracks are read to
        within 0.5° up to 45° and 3° at 50°; [I] saw wheel slip angles up to 55°).
    """

    def __init__(self, wheel: WheelParams, camera: ImprintCamera, *, max_slip: float = 0.65,
                 min_snr: float = 30.0, min_slip: float = -0.4,
                 max_side_slip_rad: float = math.radians(60.0)) -> None:
        if not isinstance(wheel, WheelParams) or wheel.n_lugs < 1:
            raise ConfigError(f"ImprintEstimator.wheel = {wheel!r} must be a WheelParams "
                              "with n_lugs >= 1")
        if not isinstance(camera, ImprintCamera):
            raise ConfigError(f"ImprintEstimator.camera = {camera!r} must be an ImprintCamera")
        self.wheel = wheel
        self.camera = camera
        self.max_slip = check_range("ImprintEstimator", "max_slip", max_slip, 0.0, 0.99)
        self.min_slip = check_range("ImprintEstimator", "min_slip", min_slip, -0.9, 0.0)
        self.min_snr = check_range("ImprintEstimator", "min_snr", min_snr, 1.0, None)
        self.max_side_slip_rad = check_range("ImprintEstimator", "max_side_slip_rad",
                                             max_side_slip_rad, 0.0, 0.5 * math.pi,
                                             lo_open=True, hi_open=True)
        hgt, wid = camera.image_size
        self._k = camera.px_per_m
        self._pitch_px = 2.0 * math.pi * wheel.shearing_radius_m / wheel.n_lugs * self._k
        # View correction: fixed maps rectified pixel → observed pixel, built once. Rows are
        # remapped only where needed: every other row for the contour search, full rows for
        # the analysed bands.
        if camera.is_nadir:
            self._maps = None
            self._valid = None
        else:
            uu, vv = np.meshgrid(np.arange(wid, dtype=np.float64),
                                 np.arange(hgt, dtype=np.float64))
            mu, mv = camera.rect_to_observed(uu, vv)
            valid = (mu >= 0) & (mu <= wid - 1) & (mv >= 0) & (mv <= hgt - 1)
            self._valid = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
            self._maps = cv2.convertMaps(mu.astype(np.float32), mv.astype(np.float32),
                                         cv2.CV_16SC2)
            self._maps_half = tuple(np.ascontiguousarray(m[::2]) for m in self._maps)
            vh = self._valid[::2]
            vgx = vh[:, 3:] & vh[:, :-3]
            # Masks in the forms the cv2 calls below want (0/0xFFFF, 0/255, 0/1).
            self._valid_half = vh
            self._valid_gx16 = np.where(vgx, np.uint16(0xFFFF), np.uint16(0))
            self._valid_gx_n = np.maximum(vgx.sum(axis=1), 1).astype(np.float64)
            self._valid_u8 = np.where(self._valid, np.uint8(255), np.uint8(0))
            self._valid_f32 = self._valid.astype(np.float32)
            # Gradients next to the edge of the view are not the trace's: keep them out.
            self._valid_tensor = cv2.erode(self._valid_f32, np.ones((9, 9), np.uint8))
        self._open_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
        self._min_area_px = max(12, int(0.0002 * hgt * wid))

    # -- public -------------------------------------------------------------------------------

    def estimate(self, image: Any) -> TraceEstimate:
        """Estimate slip ratio and side-slip angle from one gray image.

        Any image gives an estimate or ``ok=False`` with a reason from :data:`REASONS`; an
        exception means a defect of this code and is not caught.
        """
        return self._run(image, None)

    def estimate_with_stages(self, image: Any) -> tuple[TraceEstimate, dict[str, np.ndarray]]:
        """Like :meth:`estimate`, also returning the image of every stage: :meth:`inspect`'s
        estimate and stages."""
        insp = self.inspect(image)
        return insp.estimate, insp.stages

    def inspect(self, image: Any) -> ImprintInspection:
        """The estimate of :meth:`estimate` with every stage image and the measured geometry.

        All of :data:`STAGES` are returned, also when the estimate fails (that is when they are
        needed): stages the pipeline did not reach are computed for inspection on what is
        known (the track rows if they were found, else the whole image) and listed in
        ``filled``. An image refused by the input checks is shown as far as it can be (a
        2-D numeric array of the camera's size, scaled to 0–255; else mid-gray).
        """
        stages: dict[str, np.ndarray] = {}
        geom: dict[str, Any] = {}
        est = self._run(image, stages, geom)
        filled = self._fill_stages(image, stages, geom)
        return ImprintInspection(est, {name: stages[name] for name in STAGES}, geom,
                                 str(geom.get("failed_step", "")), filled)

    # -- pipeline -----------------------------------------------------------------------------

    def _run(self, image: Any, stages: dict[str, np.ndarray] | None,
             geom: dict[str, Any] | None = None) -> TraceEstimate:
        if isinstance(image, np.ndarray):
            image = np.asarray(image)  # subclasses: memmap, masked (the mask is ignored)
        reason = self._check(image)
        if reason:
            return _failed(geom, "input check", reason)
        return self._pipeline(image, stages, geom)

    def _check(self, image: Any) -> str:
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            return "wrong dtype: expected uint8"
        if image.ndim != 2:
            return "wrong shape: expected 2-D gray image"
        if tuple(image.shape) != tuple(self.camera.image_size):
            return "wrong size: image does not match the camera"
        lo, hi = cv2.minMaxLoc(image)[:2]
        if hi - lo < 8.0:
            return "blank image"
        return ""

    # Stage helpers, shared by the pipeline and by :meth:`_fill_stages`.

    def _rect_rows(self, image: np.ndarray, a: int, b: int) -> np.ndarray:
        """Rows a..b-1 of the view-corrected image (the homography, with the fixed maps)."""
        if self._maps is None:
            return image[a:b]
        return cv2.remap(image, self._maps[0][a:b], self._maps[1][a:b], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)

    def _half(self, image: np.ndarray) -> np.ndarray:
        """Every other row of the view-corrected image."""
        if self._maps is None:
            return image[::2]
        return cv2.remap(image, self._maps_half[0], self._maps_half[1], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)

    def _surround(self, half: np.ndarray) -> np.ndarray:
        """Retinex surround: a Gaussian blur of the image downsampled 8× (from ``half``)."""
        hgt, wid = self.camera.image_size
        small = cv2.resize(half, (max(8, wid // 8), max(8, hgt // 8)),
                           interpolation=cv2.INTER_AREA).astype(np.float32)
        return cv2.GaussianBlur(small, (0, 0), 5.0)

    def _retinex_rows(self, image: np.ndarray, surround: np.ndarray, a: int,
                      b: int) -> np.ndarray:
        """Retinex of rows a..b-1: log image minus the log of the upsampled surround."""
        hgt, wid = self.camera.image_size
        f_u, f_v = surround.shape[1] / wid, surround.shape[0] / hgt
        # Bilinear upsampling of rows a..b-1 with cv2.resize's pixel-centre convention.
        mat = np.array([[f_u, 0.0, 0.5 * f_u - 0.5], [0.0, f_v, (a + 0.5) * f_v - 0.5]])
        sur = cv2.warpAffine(surround, mat, (wid, b - a),
                             flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_REPLICATE)
        out: np.ndarray = (cv2.log(self._rect_rows(image, a, b).astype(np.float32) + 1.0)
                           - cv2.log(sur + 1.0))
        if self._valid is not None:
            out = cv2.multiply(out, self._valid_f32[a:b])
        return out

    def _binarize(self, band: np.ndarray, va: int, vb: int) -> tuple[Any, ...]:
        """Otsu threshold, opening and small-region elimination of a Retinex band.

        Returns (binary, opened, filtered, n_labels, labels, stats, centroids, big).
        """
        _, binary = cv2.threshold(_to_u8(band), 0, 255, cv2.THRESH_BINARY_INV | cv2.THRESH_OTSU)
        if self._valid is not None:
            binary = cv2.bitwise_and(binary, self._valid_u8[va:vb])
        opened = cv2.morphologyEx(binary, cv2.MORPH_OPEN, self._open_kernel)
        n_lab, labels, stats, cents = cv2.connectedComponentsWithStats(opened, connectivity=8)
        big = stats[:, cv2.CC_STAT_AREA] >= self._min_area_px
        big[0] = False
        filtered = np.where(big[labels], np.uint8(255), np.uint8(0))
        return binary, opened, filtered, n_lab, labels, stats, cents, big

    def _band_stages(self, stages: dict[str, np.ndarray], va: int, vb: int, parts: tuple[Any, ...],
                     tall: np.ndarray) -> None:
        """Stage images 3–6 of a band: its binary images in full-size frames, and the
        segmentation (each trace unit in its own gray level)."""
        hgt, wid = self.camera.image_size
        binary, opened, filtered, n_lab, labels = parts[:5]
        for name, arr in (("3_binary", binary), ("4_opened", opened), ("5_filtered", filtered)):
            full = np.zeros((hgt, wid), np.uint8)
            full[va:vb] = arr
            stages[name] = full
        lut = np.zeros(n_lab, np.uint8)
        lut[tall] = (np.arange(int(tall.sum())) * 47 % 200 + 55).astype(np.uint8)
        seg_vis = np.zeros((hgt, wid), np.uint8)
        seg_vis[va:vb] = lut[labels]
        stages["6_segmentation"] = seg_vis

    def _pipeline(self, image: np.ndarray, stages: dict[str, np.ndarray] | None,
                  geom: dict[str, Any] | None) -> TraceEstimate:
        hgt, wid = image.shape
        k = self._k
        wheel = self.wheel
        b_px = wheel.width_m * k
        valid = self._valid
        if stages is not None:
            stages["0_input"] = image

        # 1. View correction (homography), with the fixed maps built in __init__.
        half = self._half(image)
        if stages is not None:
            stages["1_view_corrected"] = self._rect_rows(image, 0, hgt)

        # Trace contours: the rows where the along-track gradient is strong, searched on every
        # other row. The image is box-summed over 5×5 px and differenced over 3 columns so
        # that the faint, smooth units of a high-slip trace stand out of the pixel noise
        # (exact integer sums).
        sm = cv2.boxFilter(half, cv2.CV_16U, (5, 5), normalize=False)
        gx = cv2.absdiff(sm[:, 3:], sm[:, :-3])
        if valid is not None:
            gx = cv2.bitwise_and(gx, self._valid_gx16)
            prof = (cv2.reduce(gx, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32F).ravel()
                    / self._valid_gx_n)
        else:
            prof = cv2.reduce(gx, 1, cv2.REDUCE_AVG, dtype=cv2.CV_32F).ravel()
        prof = np.convolve(prof, np.full(5, 1.0 / 5.0), mode="same")
        q = np.partition(prof, (prof.size // 10, (9 * prof.size) // 10))
        bg, top = float(q[prof.size // 10]), float(q[(9 * prof.size) // 10])
        inside = np.flatnonzero(prof > bg + 0.25 * (top - bg))
        if (not top > 1.5 * bg or top <= 0.0 or inside.size == 0
                or 2 * (inside[-1] - inside[0]) < 0.3 * b_px):
            # No trace units: a rut whose walls still show is a merged trace, else no trace.
            has_rut = _has_rut(sm, None if valid is None else self._valid_half)
            return _failed(geom, "contour search", "trace merged or broken" if has_rut
                           else "no trace found")
        v_top, v_bot = 2 * int(inside[0]), min(hgt - 1, 2 * int(inside[-1]) + 1)
        v_c = 0.5 * (v_top + v_bot)
        b_all_px = v_bot - v_top + 1.0
        if geom is not None:
            geom.update(v_top=v_top, v_bot=v_bot, v_c=v_c)
        if not _TRACK_WIDTH_RANGE[0] * b_px <= b_all_px <= _TRACK_WIDTH_RANGE[1] * b_px:
            return _failed(geom, "contour search", "no trace found")

        # 2. Retinex: log image minus the log of a smooth surround. The surround is computed
        # on an 8× downsampled image and brought back only for the rows analysed.
        surround = self._surround(half)

        # Coarse angle: structure tensor in a narrow band on the track's centreline.
        hw0 = max(6, int(0.06 * b_px))
        vc_i = int(v_c)
        ca, cb = max(0, vc_i - hw0), min(hgt, vc_i + hw0 + 1)
        beta_c, _ = _tensor_beta(self._retinex_rows(image, surround, ca, cb),
                                 None if valid is None else self._valid_tensor[ca:cb])
        if not math.isfinite(beta_c):
            return _failed(geom, "coarse line angle", "trace merged or broken")
        # Band of pure departure-phase lines: the lug sweeps sideways by up to
        # c = (b_all − b_w cos β)/2 beyond its own width (see sim.imprint), so lines keep the
        # departure-phase angle only within b_w cos β − b_all/2 of the centreline.
        hw = 0.85 * (b_px * math.cos(beta_c) - 0.5 * b_all_px)
        hw = int(max(hw0, min(hw, 0.45 * b_all_px)))
        va, vb = max(0, vc_i - hw), min(hgt, vc_i + hw + 1)
        band = self._retinex_rows(image, surround, va, vb)
        band_valid = None if valid is None else self._valid_f32[va:vb]
        if geom is not None:
            geom.update(va=va, vb=vb)
        if stages is not None:
            full = np.full((hgt, wid), 128, np.uint8)
            full[v_top:v_bot + 1] = _to_u8(self._retinex_rows(image, surround, v_top, v_bot + 1))
            stages["2_retinex"] = full

        # 3.–5. Otsu threshold, morphological opening and small-region elimination on the
        # band; the dark, lug-sheared parts are the foreground.
        parts = self._binarize(band, va, vb)
        filtered, n_lab, labels, stats, cents, big = parts[2:]

        # 6. Segmentation into trace units: the kept components that cross the band.
        tall = big & (stats[:, cv2.CC_STAT_HEIGHT] >= 0.6 * (vb - va))
        if stages is not None:
            self._band_stages(stages, va, vb, parts, tall)

        # 7. Hough lines on the unit boundaries → θ1 as in [T Sec. V] (searched within ±4°
        # of the coarse angle).
        edges = cv2.subtract(filtered, cv2.erode(filtered, self._open_kernel))
        beta_h = _hough_beta(edges, max(8, int(0.6 * (vb - va))), beta_c)

        # 8. Angle refinement: orientation of the structure tensor over the whole band.
        beta_t, _ = _tensor_beta(band, None if valid is None else self._valid_tensor[va:vb])
        if not math.isfinite(beta_t):
            return _failed(geom, "line angle", "trace merged or broken")

        # 9. Spectral spacing: the fundamental of the profile along the track, with the
        # lines de-skewed to be across-track.
        tan_b = math.tan(beta_t)
        if geom is not None:
            geom.update(tan_beta=tan_b)
        profile, x_first, halves = _deskewed_profile(band, va - v_c, tan_b, band_valid)
        if profile.size < 32:
            return _failed(geom, "spectral spacing", "trace merged or broken")
        cos_b = math.cos(beta_t)
        p_max = self._pitch_px * (1.0 - self.min_slip) / cos_b
        p_min = max(3.0, self._pitch_px * 0.02 / cos_b)
        period_px, period_std_px, snr = _fundamental_period(profile, p_min, p_max)
        if not math.isfinite(period_px) or snr < self.min_snr:
            return _failed(geom, "spectral spacing", "trace merged or broken")

        # Final angle from the phase of the fundamental in the upper and lower half of the
        # band: a residual lean of the de-skewed lines shifts one half against the other.
        # This uses only the fundamental's energy, so it stays precise when the units are
        # faint and pixel noise dominates the structure tensor.
        # A large correction is re-checked once on the band de-skewed at the new angle.
        beta_f = _phase_refined_beta(halves, tan_b, period_px)
        if abs(beta_f - beta_t) > math.radians(0.5):
            _, _, halves2 = _deskewed_profile(band, va - v_c, math.tan(beta_f), band_valid)
            beta_f = _phase_refined_beta(halves2, math.tan(beta_f), period_px)
        if abs(beta_f - beta_t) < math.radians(10.0):
            tan_b = math.tan(beta_f)
        else:
            beta_f = beta_t
        if geom is not None:
            n0 = max(2, min(profile.size, int(period_px)))
            geom.update(tan_beta=tan_b, period_px=period_px,
                        x_dark=x_first + float(np.argmin(profile[:n0])))

        # Segmentation-based spacing from the de-skewed unit centroids.
        cen = cents[tall]
        x_units = cen[:, 0] - (cen[:, 1] + va - v_c) * tan_b
        period_seg = _period_from_positions(np.sort(x_units), period_px)

        # 10. Features → estimates [T eqs 16–18].
        dx_p = period_px / k
        theta1 = 0.5 * math.pi - beta_f
        b1 = wheel.width_m * math.sin(theta1)
        l1 = wheel.width_m * math.cos(theta1)
        beta = side_slip_from_trace(b1, l1)
        slip = slip_ratio_from_trace(dx_p, wheel.n_lugs, wheel.shearing_radius_m, theta1)
        if not slip <= self.max_slip:
            return _failed(geom, "slip from spacing", "trace merged or broken")
        if not (slip >= self.min_slip and abs(beta) <= self.max_side_slip_rad):
            return _failed(geom, "range check", "features out of range")

        seg_dev = abs(period_seg - period_px) if math.isfinite(period_seg) else 0.0
        dx_std = math.hypot(max(period_std_px, _DX_STD_FLOOR_PX), 0.5 * seg_dev) / k
        h_dev = abs(beta_h - beta_f) if math.isfinite(beta_h) else math.radians(1.0)
        beta_std = math.hypot(_BETA_STD_FLOOR_RAD, 0.5 * max(h_dev, abs(beta_t - beta_f)))
        gain = wheel.n_lugs / (2.0 * math.pi * wheel.shearing_radius_m)
        slip_std = math.hypot(gain * math.sin(theta1) * dx_std,
                              gain * dx_p * math.cos(theta1) * beta_std)
        return TraceEstimate(
            ok=True, reason="", slip=slip, side_slip_rad=beta, dx_p_m=dx_p, theta1_rad=theta1,
            b1_m=b1, l1_m=l1, dx_p_spectral_m=dx_p,
            dx_p_segmentation_m=period_seg / k if math.isfinite(period_seg) else _NAN,
            theta1_hough_rad=0.5 * math.pi - beta_h if math.isfinite(beta_h) else _NAN,
            slip_std=slip_std, side_slip_std_rad=beta_std, dx_p_std_m=dx_std,
            track_width_m=b_all_px / k, n_units=int(tall.sum()), spectral_snr=snr)

    def _fill_stages(self, image: Any, stages: dict[str, np.ndarray],
                     geom: dict[str, Any]) -> tuple[str, ...]:
        """Compute, for inspection, the stages the pipeline did not reach; return their names.

        Rows analysed: the pipeline's band if it got that far, else the track rows found by
        the contour search, else the whole image.
        """
        hgt, wid = self.camera.image_size
        # The features are drawn here in any case; they are "filled" when the pipeline did
        # not get to the end.
        filled = tuple(name for name in STAGES[1:]
                       if name not in stages and (name != STAGES[-1] or "failed_step" in geom))
        if "0_input" not in stages:
            image = _displayable(image, (hgt, wid))
            stages["0_input"] = image
        if "1_view_corrected" not in stages:
            stages["1_view_corrected"] = self._rect_rows(image, 0, hgt)
        if "2_retinex" not in stages or "6_segmentation" not in stages:
            surround = self._surround(self._half(image))
            a, b = int(geom.get("v_top", 0)), int(geom.get("v_bot", hgt - 1)) + 1
            if "2_retinex" not in stages:
                full = np.full((hgt, wid), 128, np.uint8)
                full[a:b] = _to_u8(self._retinex_rows(image, surround, a, b))
                stages["2_retinex"] = full
            if "6_segmentation" not in stages:
                a, b = int(geom.get("va", a)), int(geom.get("vb", b))
                parts = self._binarize(self._retinex_rows(image, surround, a, b), a, b)
                stats, big = parts[5], parts[7]
                self._band_stages(stages, a, b, parts,
                                  big & (stats[:, cv2.CC_STAT_HEIGHT] >= 0.6 * (b - a)))
        stages["7_features"] = _draw_features(stages["1_view_corrected"], geom)
        return filled


def _failed(geom: dict[str, Any] | None, step: str, reason: str) -> TraceEstimate:
    """A failed estimate; records the pipeline step that gave it when inspecting."""
    if geom is not None:
        geom["failed_step"] = step
    return TraceEstimate.failed(reason)


def _displayable(image: Any, size: tuple[int, int]) -> np.ndarray:
    """A uint8 picture of a refused input: itself if it is a uint8 image of ``size`` (a blank
    one), a numeric 2-D array of ``size`` scaled to 0–255, anything else mid-gray."""
    try:
        arr = np.asarray(image)
        if arr.shape == tuple(size) and arr.dtype == np.uint8:
            return arr
        if arr.shape == tuple(size) and arr.dtype.kind in "biuf":
            arr = arr.astype(np.float64)
            finite = np.isfinite(arr)
            if finite.any():
                lo, hi = float(arr[finite].min()), float(arr[finite].max())
                scaled = (arr - lo) * (255.0 / (hi - lo)) if hi > lo else arr * 0.0 + 128.0
                return np.where(finite, np.clip(scaled, 0, 255), 0).astype(np.uint8)
    except (TypeError, ValueError):
        pass
    return np.full(size, 128, np.uint8)


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------


def _to_u8(ret: np.ndarray) -> np.ndarray:
    """Retinex output (log ratio) to a gray image: 128 ± 400·ratio, clipped."""
    return np.clip(ret * 400.0 + 128.0, 0, 255).astype(np.uint8)


def _tensor_beta(band: np.ndarray, weight: np.ndarray | None = None) -> tuple[float, float]:
    """β of straight lines in a band from its structure tensor, and the coherence.

    The mean gradient outer product of a pattern g(u − v tan β) points along the lines'
    normal (cos β, −sin β) whatever g is; isotropic noise and blur leave that direction
    unchanged. A light pre-smoothing keeps the Scharr kernel's small anisotropy at high
    frequencies from biasing the angle. ``weight`` (0/1 per pixel) masks pixels out.
    """
    if band.shape[0] < 8 or band.shape[1] < 8:
        return _NAN, 0.0
    sm = cv2.GaussianBlur(band, (0, 0), 1.0)
    gx = cv2.Scharr(sm, cv2.CV_32F, 1, 0)
    gy = cv2.Scharr(sm, cv2.CV_32F, 0, 1)
    if weight is not None:
        gx, gy = cv2.multiply(gx, weight), cv2.multiply(gy, weight)
    gx, gy = gx[2:-2, 2:-2].ravel(), gy[2:-2, 2:-2].ravel()
    jxx = float(np.dot(gx, gx))
    jyy = float(np.dot(gy, gy))
    jxy = float(np.dot(gx, gy))
    tr = jxx + jyy
    if not tr > 0.0:
        return _NAN, 0.0
    coh = math.hypot(jxx - jyy, 2.0 * jxy) / tr
    return -0.5 * math.atan2(2.0 * jxy, jxx - jyy), coh


def _has_rut(sums: np.ndarray, valid: np.ndarray | None) -> bool:
    """True if the (box-summed) image shows a rut: rows where the across-track gradient
    peaks far above its median (the contour walls), whether or not units are visible."""
    gy = cv2.absdiff(sums[3:], sums[:-3]).astype(np.float64)
    if valid is not None:
        gy = np.where(valid[3:] & valid[:-3], gy, 0.0)
    prof = gy.mean(axis=1)
    med = float(np.median(prof))
    return bool(prof.max() > 4.0 * med + 12.0)


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    """First and last index of the longest run of True (0, -1 if none)."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(np.int8))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    if starts.size == 0:
        return 0, -1
    i = int(np.argmax(ends - starts))
    return int(starts[i]), int(ends[i])


def _hough_beta(edges: np.ndarray, min_votes: int, beta_guess: float) -> float:
    """β from the strongest Hough lines of a band of unit boundaries [rad] (NaN if none).

    The band is transposed so the nearly across-track lines become nearly horizontal and
    their normal angle θ' = π/2 + β stays away from the 0/π wrap of cv2.HoughLines. Only
    ±4° around ``beta_guess`` are searched, at 0.25° steps.
    """
    lo = 0.5 * math.pi + beta_guess - math.radians(4.0)
    hi = 0.5 * math.pi + beta_guess + math.radians(4.0)
    lines = cv2.HoughLines(np.ascontiguousarray(edges.T), 1.0, math.pi / 720.0, min_votes,
                           min_theta=max(0.0, lo), max_theta=min(math.pi, hi))
    if lines is None or len(lines) == 0:
        return _NAN
    ang = lines[:40, 0, 1] - 0.5 * math.pi
    near = ang[np.abs(ang - ang[0]) < math.radians(2.0)]
    return float(np.median(near))


def _deskewed_profile(band: np.ndarray, v0: float, tan_beta: float,
                      valid: np.ndarray | None
                      ) -> tuple[np.ndarray, float, tuple[np.ndarray, np.ndarray, float]]:
    """Column means of ``band`` after shearing its lines u − (v − v_c) tan β = const upright.

    ``v0`` is the first band row relative to the band centre v_c. Returns the profile over
    the fully covered columns, the de-skewed coordinate x̃ = u − (v − v_c) tan β of its
    first sample, and the profiles of the upper and lower half of the band with the row
    distance between the halves' centres.
    """
    rows, cols = band.shape
    d = (v0 + np.array([0.0, rows - 1.0])) * tan_beta
    x_off = float(-d.min())
    width = int(math.floor(cols - 1 - (d.max() - d.min()))) + 1
    if width < 8 or rows < 4:
        return np.zeros(0), 0.0, (np.zeros(0), np.zeros(0), 1.0)
    mat = np.array([[1.0, tan_beta, x_off + v0 * tan_beta], [0.0, 1.0, 0.0]])
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    sheared = cv2.warpAffine(band, mat, (width, rows), flags=flags,
                             borderMode=cv2.BORDER_REPLICATE)
    mid = rows // 2
    top = cv2.reduce(sheared[:mid], 0, cv2.REDUCE_SUM, dtype=cv2.CV_32F).ravel().astype(float)
    bot = cv2.reduce(sheared[mid:], 0, cv2.REDUCE_SUM, dtype=cv2.CV_32F).ravel().astype(float)
    profile = (top + bot) / rows
    top /= mid
    bot /= rows - mid
    dv = 0.5 * rows
    if valid is None:
        return profile, x_off, (top, bot, dv)
    vw = cv2.warpAffine(valid, mat, (width, rows), flags=flags,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    good = cv2.reduce(vw, 0, cv2.REDUCE_MIN).ravel() > 0.99
    a, b = _longest_run(good)
    return profile[a:b + 1], x_off + a, (top[a:b + 1], bot[a:b + 1], dv)


def _phase_refined_beta(halves: tuple[np.ndarray, np.ndarray, float], tan_beta: float,
                        period_px: float) -> float:
    """β corrected by the shift between the two half-band profiles at the fundamental.

    A line through x̃0 in the de-skewed frame sits at x̃0 + (v − v_c)(tan β_true − tan β) in
    row v, so the lower half is shifted by Δx = dv (tan β_true − tan β) against the upper;
    at frequency f0 that is a phase change −2π f0 Δx.
    """
    top, bot, dv = halves
    if top.size < 8 or not math.isfinite(period_px):
        return math.atan(tan_beta)
    x = np.arange(top.size)
    kern = np.hanning(top.size) * np.exp(-2j * math.pi * x / period_px)
    z_top = complex(np.dot(top - top.mean(), kern))
    z_bot = complex(np.dot(bot - bot.mean(), kern))
    dphi = float(np.angle(z_bot * z_top.conjugate()))
    dx = -dphi * period_px / (2.0 * math.pi)
    return math.atan(tan_beta + dx / dv)


def _fundamental_period(profile: np.ndarray, p_min: float, p_max: float
                        ) -> tuple[float, float, float]:
    """Period of the fundamental of a periodic profile [px], its spread, and the peak SNR.

    The strongest spectral peak in the allowed band may be a harmonic (shading turns a groove
    into a bright and a dark edge, so the second harmonic can dominate): the lowest integer
    fraction of it that is itself a clear peak is taken as the fundamental. The frequency is
    refined by parabolic interpolation of the log power at the fundamental and at its
    harmonics; their spread gives the uncertainty.
    """
    p = profile - profile.mean()
    n = p.size
    n_fft = 1 << max(14, int(math.ceil(math.log2(8 * n))))
    spec = np.abs(np.fft.rfft(p * np.hanning(n), n_fft)) ** 2
    df = 1.0 / n_fft
    lo = max(1, int(math.floor(1.0 / p_max / df)))
    hi = min(spec.size - 2, int(math.ceil(1.0 / p_min / df)))
    if hi <= lo + 2:
        return _NAN, _NAN, 0.0
    seg = spec[lo:hi + 1]
    i_pk = lo + int(np.argmax(seg))
    below = spec[max(1, lo // 2):lo]
    if (not spec[i_pk] > 0.0 or i_pk in (lo, hi)
            or (below.size and spec[i_pk] < 0.5 * float(below.max()))):
        # A flat profile, power that only grows toward the edge of the searched band, or a
        # structure longer than any trace unit (periods up to twice the longest searched)
        # stronger than the peak: a ramp, a step or a broad blotch, not a periodic trace.
        # Rendered traces have ratios above 1.1 here; ramps and steps below 0.25.
        return _NAN, _NAN, 0.0
    floor = float(np.median(seg)) + 1e-30
    snr = float(spec[i_pk] / floor)
    # Width of a spectral line of the Hann window, in bins of the padded spectrum.
    half_w = max(2, int(2.0 * n_fft / n))
    fund = i_pk
    for m in (4, 3, 2):
        c = int(round(i_pk / m))
        if c < lo:
            continue
        a, b = max(lo, c - half_w), min(hi, c + half_w)
        j = a + int(np.argmax(spec[a:b + 1]))
        if spec[j] > 0.08 * spec[i_pk] and spec[j] > 8.0 * floor and a < j < b:
            fund = j
            break
    freqs = []
    weights = []
    for m in (1, 2, 3):
        c = fund * m
        if c + half_w >= spec.size - 1:
            break
        a, b = max(1, c - half_w), c + half_w
        j = a + int(np.argmax(spec[a:b + 1]))
        if spec[j] < 8.0 * floor and m > 1:
            continue
        y0, y1, y2 = np.log(spec[j - 1:j + 2] + 1e-30)
        den = y0 - 2 * y1 + y2
        off = 0.5 * (y0 - y2) / den if den < 0 else 0.0
        freqs.append((j + off) * df / m)
        weights.append(spec[j])
    f = np.average(freqs, weights=weights)
    spread = float(np.std(freqs) / math.sqrt(len(freqs))) if len(freqs) > 1 else 0.0
    period = 1.0 / f
    return float(period), spread * period * period, snr


def _period_from_positions(x: np.ndarray, period_guess: float) -> float:
    """Spacing of trace units from their sorted positions (least squares on unit indices)."""
    if x.size < 3 or not math.isfinite(period_guess):
        return _NAN
    idx = np.rint((x - x[0]) / period_guess)
    # Two components on one unit (split) share an index: keep the first of each.
    _, first = np.unique(idx, return_index=True)
    if first.size < 3:
        return _NAN
    xi, ii = x[first], idx[first]
    a = np.vstack([ii, np.ones_like(ii)]).T
    sol, *_ = np.linalg.lstsq(a, xi, rcond=None)
    return float(sol[0])


def _draw_features(rect: np.ndarray, geom: dict[str, Any]) -> np.ndarray:
    """The view-corrected image with what was measured drawn in: the contours (white), the
    analysed band (black) and the fitted trace-unit lines (white), as far as the pipeline got."""
    out = rect.copy()
    hgt, wid = out.shape
    if "v_top" in geom:
        for v in (geom["v_top"], geom["v_bot"]):
            cv2.line(out, (0, int(v)), (wid - 1, int(v)), 255, 1)
    if "va" in geom:
        for v in (geom["va"], geom["vb"] - 1):
            cv2.line(out, (0, int(v)), (wid - 1, int(v)), 0, 1)
    for p1, p2 in unit_lines(geom, wid, hgt):
        cv2.line(out, (int(round(p1[0])), int(round(p1[1]))),
                 (int(round(p2[0])), int(round(p2[1]))), 255, 1)
    return out


def unit_lines(geom: dict[str, Any], width: int, height: int
               ) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """End points (u, v) [px] of the fitted trace-unit lines between the contours, in the
    view-corrected image: one line per period through the darkest point of the profile, leaning
    by the measured angle. Empty if the pipeline did not measure a period."""
    if "period_px" not in geom:
        return []
    period, tan_b, x_dark = geom["period_px"], geom["tan_beta"], geom["x_dark"]
    v_top, v_bot, v_c = geom["v_top"], geom["v_bot"], geom["v_c"]
    reach = abs(tan_b) * height
    j_lo = int(math.floor((-reach - x_dark) / period))
    j_hi = int(math.ceil((width + reach - x_dark) / period))
    lines = []
    for j in range(j_lo, j_hi + 1):
        xt = x_dark + j * period
        lines.append(((xt + (v_top - v_c) * tan_b, float(v_top)),
                      (xt + (v_bot - v_c) * tan_b, float(v_bot))))
    return lines


__all__ = [
    "REASONS", "STAGES", "TraceEstimate", "ImprintEstimator", "ImprintInspection", "unit_lines",
    "slip_ratio_from_trace", "side_slip_from_trace", "slip_ratio_from_lug_spacing",
]

