"""Rendered images of a lugged wheel's trace imprint, and the imprint camera sensor.

The track is a depth field carved by the lugs and the rim as they move along the lug-point
kinematics of [T eq 14]; where several lugs pass over the same ground the deepest cut stays
(soil is displaced, never added back). With β ≠ 0 each lug also slides across the track while
it is in the soil, so the departure, slippage and initial phases of [T Fig. 8] appear near the
contours without being modelled separately. The depth field is shaded by a distant light
(Lambert, with a little ambient occlusion in the grooves), viewed through
:class:`slipctl.imprint_camera.ImprintCamera` (perspective when tilted), and degraded by an
illumination gradient, optical blur and sensor noise.

How the depth field is computed (fast enough for a 2 Hz simulated sensor): in the wheel's own
forward coordinate f = x cos β − y sin β every point of one lug at rotation ψ has the same f,
f = (1 − s) r_s (φ_k + ψ) − ρ sin ψ, and covers an across-track interval y ∈ c ± (b/2) cos β
centred on c = ρ sin ψ sin β ([T eq 14] rewritten; ρ = r + h_p). So the lugs are sampled once
into a small (f, c) table of carved depth, and the interval in y becomes a running maximum
along c, done with prefix/suffix maxima. The result is resampled into the camera's pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from slipctl._validate import check_int, check_range
from slipctl.errors import ConfigError
from slipctl.imprint_camera import ImprintCamera
from slipctl.params import WheelParams
from slipctl.trace import trace_unit_spacing

# Default sinkage of the rim bottom as a fraction of the rim radius: ≈ 9 mm for Ding's Wh2,
# close to docs/design.md §5's sanity figure (z ≈ 9.2 mm at W = 80 N, s = 0.2).
_DEFAULT_SINKAGE_PER_RADIUS = 0.06
# Default lug thickness as a fraction of the rim radius (≈ 2.4 mm for r = 157 mm).
_DEFAULT_LUG_THICKNESS_PER_RADIUS = 0.015
# Default scale: the wheel width spans this fraction of the shorter image side.
_DEFAULT_WIDTH_FILL = 0.55
# Sample spacing of the lug surface in the (f, c) table [px]; < 1 leaves no holes.
_SAMPLE_STEP_PX = 0.5
# Sub-pixel offsets at which one lug's carved-depth table is binned.
_N_SUBPX = 8


@dataclass(frozen=True, slots=True)
class ImprintTruth:
    """What the rendered image shows, from the equations [T eqs 14–17].

    Attributes
    ----------
    slip, side_slip_rad
        Slip ratio s and side-slip angle β_s the track was made with.
    dx_p_m
        Trace-unit spacing along the track, Δx_p = 2π(1 − s) r_s / (n cos β) [T eq 15] [m].
    theta1_rad
        Angle between the departure-phase centreline and the contour, θ1 = π/2 − β [T eq 16].
    b1_m, l1_m
        Width b1 = b_w sin θ1 and (signed) length l1 = b_w cos θ1 of the departure phase
        [T Sec. IV-A]; β = π/2 − atan2(b1, l1) [T eq 17].
    sinkage_m
        Rim sinkage z_0 [m].
    """

    slip: float
    side_slip_rad: float
    dx_p_m: float
    theta1_rad: float
    b1_m: float
    l1_m: float
    sinkage_m: float


@dataclass(frozen=True, slots=True)
class ImprintImage:
    """A rendered imprint image with its camera and truth.

    Attributes
    ----------
    image
        Gray image, uint8, shape ``camera.image_size``.
    camera
        The camera model (scale, homography) to give the estimator.
    truth
        The slip state and the features it implies.
    depth_m
        Carved depth below the undisturbed surface in the rectified (nadir) view [m], float32.
    t_s
        Capture time [s] when taken by :class:`ImprintCameraSensor`, else ``None``.
    wheel_index
        Index of the imaged wheel (docs/design.md §3 order, 0-based) when taken by a sensor.
    laid_t_s
        When taken by the simulator's camera: the time the imaged track was laid down, i.e.
        when the wheel was ``camera.track_offset_m`` back along its track; ``truth`` is the slip
        of that moment.
    """

    image: np.ndarray
    camera: ImprintCamera
    truth: ImprintTruth
    depth_m: np.ndarray
    t_s: float | None = None
    wheel_index: int | None = None
    laid_t_s: float | None = None


def default_px_per_m(wheel: WheelParams, image_size: tuple[int, int] = (480, 640)) -> float:
    """Scale at which the wheel width spans 55 % of the shorter image side [px/m]."""
    return _DEFAULT_WIDTH_FILL * min(image_size) / wheel.width_m


def default_sinkage_m(wheel: WheelParams) -> float:
    """A plausible rim sinkage for the wheel, 6 % of its radius [m]."""
    return _DEFAULT_SINKAGE_PER_RADIUS * wheel.radius_m


def render_imprint(
    slip: float,
    side_slip_rad: float,
    wheel: WheelParams,
    *,
    sinkage_m: float | None = None,
    image_size: tuple[int, int] = (480, 640),
    px_per_m: float | None = None,
    camera_tilt_rad: float = 0.0,
    camera_distance_m: float = 0.5,
    light_dir: tuple[float, float, float] = (0.6, 0.3, 0.74),
    ambient: float = 0.25,
    noise_std: float = 3.0,
    blur_sigma_px: float = 0.8,
    illumination_gradient: float = 0.3,
    lug_thickness_m: float | None = None,
    phase_rad: float | None = None,
    rng: np.random.Generator | None = None,
) -> ImprintImage:
    """Render the trace imprint of a lugged wheel moving with slip s and side slip β.

    Parameters
    ----------
    slip
        Slip ratio s ∈ [−0.5, 0.95] (constant over the image) [-].
    side_slip_rad
        Side-slip angle β_s, |β| ≤ 60° [rad].
    wheel
        The wheel: r, b_w, h, n and r_s = r + λ_s h are used. Needs lugs (n ≥ 1, h > 0).
    sinkage_m
        Rim sinkage z_0 [m]; default 6 % of the rim radius.
    image_size
        (height, width) [px].
    px_per_m
        Scale of the rectified view [px/m]; default: wheel width = 55 % of the shorter side.
    camera_tilt_rad
        Tilt of the camera from nadir about the across-track axis [rad].
    camera_distance_m
        Camera-to-ground distance along the optical axis [m] (sets the perspective strength).
    light_dir
        Direction towards the light in the track frame (x along, y across, z up); normalised.
    ambient
        Ambient share of the lighting, 0–1.
    noise_std
        Standard deviation of additive Gaussian sensor noise [gray levels].
    blur_sigma_px
        Gaussian optical blur [px]; 0 for none.
    illumination_gradient
        Relative brightness change across the image diagonal (uneven lighting), 0–1.
    lug_thickness_m
        Lug plate thickness [m]; default 1.5 % of the rim radius.
    phase_rad
        Rotation of the wheel at the image centre; default random from ``rng``.
    rng
        Random generator for noise and phase; default ``numpy.random.default_rng(0)``.

    Returns
    -------
    ImprintImage
        ``ImprintEstimator(wheel, result.camera).estimate(result.image)`` is the round trip.
    """
    o = "render_imprint"
    s = check_range(o, "slip", slip, -0.5, 0.95)
    beta = check_range(o, "side_slip_rad", side_slip_rad, -math.pi / 3, math.pi / 3)
    if not isinstance(wheel, WheelParams):
        raise ConfigError(f"{o}.wheel = {wheel!r} must be a WheelParams")
    if wheel.n_lugs < 1 or wheel.lug_height_m <= 0.0:
        raise ConfigError(f"{o}.wheel has n_lugs = {wheel.n_lugs}, lug_height_m = "
                          f"{wheel.lug_height_m:g}: a trace imprint needs n_lugs >= 1 and h > 0")
    r, h, n = wheel.radius_m, wheel.lug_height_m, wheel.n_lugs
    r_s = wheel.shearing_radius_m
    z0 = default_sinkage_m(wheel) if sinkage_m is None or not math.isfinite(sinkage_m) \
        else check_range(o, "sinkage_m", sinkage_m, 0.0, 0.5 * r)
    thick = (_DEFAULT_LUG_THICKNESS_PER_RADIUS * r if lug_thickness_m is None
             else check_range(o, "lug_thickness_m", lug_thickness_m, 0.0, 0.5 * r))
    size = (check_int(o, "image_size[0]", image_size[0], 16, 20000),
            check_int(o, "image_size[1]", image_size[1], 16, 20000))
    camera = ImprintCamera(px_per_m=default_px_per_m(wheel, size) if px_per_m is None
                           else px_per_m, image_size=size, tilt_rad=camera_tilt_rad,
                           distance_m=camera_distance_m)
    k = camera.px_per_m
    ambient = check_range(o, "ambient", ambient, 0.0, 1.0)
    illumination_gradient = check_range(o, "illumination_gradient", illumination_gradient,
                                        0.0, 1.0)
    noise_std = check_range(o, "noise_std", noise_std, 0.0, 100.0)
    blur_sigma_px = check_range(o, "blur_sigma_px", blur_sigma_px, 0.0, 50.0)
    try:
        light = np.asarray(light_dir, dtype=float)
    except (TypeError, ValueError):
        light = np.full(1, np.nan)
    if light.shape != (3,) or not np.all(np.isfinite(light)) or light[2] <= 0.0:
        raise ConfigError(f"{o}.light_dir = {light_dir!r} must be 3 finite numbers with z > 0")
    light = light / np.linalg.norm(light)
    if rng is None:
        rng = np.random.default_rng(0)
    phase = (float(rng.uniform(0.0, 2.0 * math.pi / n)) if phase_rad is None
             else check_range(o, "phase_rad", phase_rad))

    hgt, wid = size
    cu, cv = camera.principal_point
    # Canvas in rectified pixel coordinates that covers what the camera sees.
    if camera.is_nadir:
        u0, v0, cw, ch = 0, 0, wid, hgt
    else:
        cu_obs = np.array([0.0, wid - 1.0, 0.0, wid - 1.0])
        cv_obs = np.array([0.0, 0.0, hgt - 1.0, hgt - 1.0])
        ur, vr = camera.observed_to_rect(cu_obs, cv_obs)
        u0 = int(max(math.floor(ur.min()) - 2, -2 * wid))
        v0 = int(max(math.floor(vr.min()) - 2, -2 * hgt))
        cw = int(min(math.ceil(ur.max()) + 3, 3 * wid)) - u0
        ch = int(min(math.ceil(vr.max()) + 3, 3 * hgt)) - v0
    depth_canvas = _depth_field(
        s=s, beta=beta, r=r, h=h, n=n, r_s=r_s, width=wheel.width_m, z0=z0, thick=thick,
        phase=phase, k=k, u_first=u0 - cu, v_first=v0 - cv, shape=(ch, cw))
    if camera.is_nadir:
        depth_rect = depth_canvas
    else:
        depth_rect = depth_canvas_to_rect(depth_canvas, u0, v0, size)

    shade = _shade(depth_canvas, k=k, light=light, ambient=ambient, z0=z0, h=h)
    if not camera.is_nadir:
        t_off = np.array([[1.0, 0.0, u0], [0.0, 1.0, v0], [0.0, 0.0, 1.0]])
        shade = cv2.warpPerspective(shade, camera.homography @ t_off, (wid, hgt),
                                    flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if illumination_gradient > 0.0:
        ramp_u = np.linspace(-0.5, 0.5, wid, dtype=np.float32)
        ramp_v = np.linspace(-0.5, 0.5, hgt, dtype=np.float32)
        shade = shade * (1.0 + illumination_gradient * 0.5 * (ramp_u[None, :] + ramp_v[:, None]))
    if blur_sigma_px > 0.0:
        shade = cv2.GaussianBlur(shade, (0, 0), blur_sigma_px)
    img = shade * 150.0
    if noise_std > 0.0:
        img = img + rng.normal(0.0, noise_std, size=img.shape).astype(np.float32)
    image = np.clip(img + 0.5, 0.0, 255.0).astype(np.uint8)

    theta1 = 0.5 * math.pi - beta
    truth = ImprintTruth(
        slip=s, side_slip_rad=beta, dx_p_m=trace_unit_spacing(s, beta, n, r_s),
        theta1_rad=theta1, b1_m=wheel.width_m * math.sin(theta1),
        l1_m=wheel.width_m * math.cos(theta1), sinkage_m=z0)
    return ImprintImage(image=image, camera=camera, truth=truth, depth_m=depth_rect)


def depth_canvas_to_rect(depth: np.ndarray, u0: int, v0: int, size: tuple[int, int]) -> np.ndarray:
    """Cut (and zero-pad) a canvas whose pixel (0, 0) is rectified pixel (u0, v0)."""
    hgt, wid = size
    out = np.zeros((hgt, wid), np.float32)
    ch, cw = depth.shape
    ra, rb = max(0, v0), min(hgt, v0 + ch)
    ca_, cb = max(0, u0), min(wid, u0 + cw)
    if ra < rb and ca_ < cb:
        out[ra:rb, ca_:cb] = depth[ra - v0:rb - v0, ca_ - u0:cb - u0]
    return out


def _depth_field(*, s: float, beta: float, r: float, h: float, n: int, r_s: float, width: float,
                 z0: float, thick: float, phase: float, k: float, u_first: float,
                 v_first: float, shape: tuple[int, int]) -> np.ndarray:
    """Carved depth [m] on a canvas of rectified pixels (row v, column u), float32.

    Ground point of canvas pixel (i, j): x = (u_first + j)/k, y = (v_first + i)/k.
    """
    ch, cw = shape
    m = 1.0 / k
    cb, sb = math.cos(beta), math.sin(beta)
    a_fwd = (1.0 - s) * r_s  # forward travel of the wheel centre per radian, along its heading
    rho_max = r + h
    psi_t = math.acos(max(-1.0, min(1.0, (r - z0) / rho_max)))  # tip engagement angle

    # Canvas extent in x, y [m] and in the wheel-forward coordinate f.
    xs = (u_first + np.array([0.0, cw - 1.0])) * m
    ys = (v_first + np.array([0.0, ch - 1.0])) * m
    fc = np.array([x * cb - y * sb for x in xs for y in ys])
    sweep = a_fwd * psi_t + rho_max * math.sin(psi_t) + thick + 4 * m
    f_lo = fc.min() - 2 * m
    n_rows = int(math.ceil((fc.max() + 2 * m - f_lo) / m)) + 1

    # Samples of one lug's surface (ψ, ρ) that are in the soil.
    speed = (abs(a_fwd) + rho_max) * (1.0 + abs(sb))  # max |d(f, c)/dψ| [m/rad]
    n_psi = max(16, int(math.ceil(2 * psi_t * speed * k / _SAMPLE_STEP_PX)))
    n_rho = max(2, int(math.ceil(h * (1.0 + abs(sb)) * k / _SAMPLE_STEP_PX)) + 1)
    psi = np.linspace(-psi_t, psi_t, n_psi | 1)  # odd count: ψ = 0 (deepest) is sampled
    rho = np.linspace(r, rho_max, n_rho)
    sin_psi = np.sin(psi)[:, None]
    depth = rho[None, :] * np.cos(psi)[:, None] - (r - z0)
    f_loc = a_fwd * psi[:, None] - rho[None, :] * sin_psi
    c_loc = rho[None, :] * sin_psi * sb
    keep = depth > 0.0
    depth, f_loc, c_loc = depth[keep], f_loc[keep], c_loc[keep]

    # Rim (continuous, every f): depth as a function of c alone.
    psi_r = math.acos(max(-1.0, min(1.0, (r - z0) / r)))
    n_rim = max(17, int(math.ceil(2 * psi_r * r * abs(sb) * k / _SAMPLE_STEP_PX)) | 1)
    psi_rim = np.linspace(-psi_r, psi_r, n_rim)
    c_rim = r * np.sin(psi_rim) * sb
    d_rim = r * np.cos(psi_rim) - (r - z0)

    c_max = max(float(np.abs(c_loc).max(initial=0.0)), float(np.abs(c_rim).max()))
    j_half = int(math.ceil(c_max * k)) + 1
    n_cols = 2 * j_half + 1  # column j ↔ c = (j − j_half)·m

    # Every lug whose sweep reaches the canvas; lug k is at the bottom at f = A·φ_k.
    pitch_f = a_fwd * 2.0 * math.pi / n
    if pitch_f <= 0.0:
        raise ConfigError(f"render_imprint.slip = {s:g} leaves no forward travel")
    k_lo = int(math.floor((f_lo - sweep - a_fwd * phase) / pitch_f))
    k_hi = int(math.ceil((f_lo + n_rows * m + sweep - a_fwd * phase) / pitch_f))
    f_bottom = a_fwd * (phase + 2.0 * math.pi * np.arange(k_lo, k_hi + 1) / n)
    # All lugs are alike: bin one lug's samples once for each of _N_SUBPX sub-pixel offsets,
    # then place a copy per lug (placement error ≤ 1/(2·_N_SUBPX) px).
    cols = np.rint(c_loc * k).astype(np.int64) + j_half
    r_min = int(math.floor(f_loc.min(initial=0.0) * k)) - 1
    r_max = int(math.ceil(f_loc.max(initial=0.0) * k)) + 2
    n_sheet = r_max - r_min + 1
    flat = np.zeros((_N_SUBPX, n_sheet * n_cols), np.float64)
    for j in range(_N_SUBPX):
        rr = np.rint(f_loc * k + j / _N_SUBPX).astype(np.int64) - r_min
        np.maximum.at(flat[j], rr * n_cols + cols, depth)
    sheets = flat.reshape(_N_SUBPX, n_sheet, n_cols).astype(np.float32)
    table: np.ndarray = np.zeros((n_rows, n_cols), np.float32)
    pos = (f_bottom - f_lo) * k
    base = np.floor(pos).astype(np.int64)
    sub = np.rint((pos - base) * _N_SUBPX).astype(np.int64)
    base[sub == _N_SUBPX] += 1
    sub[sub == _N_SUBPX] = 0
    for b0, j in zip(base + r_min, sub, strict=True):
        a, b = max(b0, 0), min(b0 + n_sheet, n_rows)
        if a < b:
            np.maximum(table[a:b], sheets[j, a - b0:b - b0], out=table[a:b])

    # Lug thickness: the plate has this extent along f.
    t_px = int(round(thick * k))
    if t_px >= 2:
        table = cv2.dilate(table, cv2.getStructuringElement(cv2.MORPH_RECT, (1, t_px)))
    rim = np.zeros(n_cols, np.float64)
    np.maximum.at(rim, np.rint(c_rim * k).astype(np.int64) + j_half, d_rim)
    table = np.maximum(table, rim.astype(np.float32)[None, :])

    # Across the track: D(f, y) = max over |c − y| ≤ w of table(f, c), w = (b/2) cos β.
    w_px = int(round(0.5 * width * cb * k))
    y_idx = np.arange(ch) + int(round(v_first))  # y of canvas row i, in px
    d_fy = _window_max(table, j_half, w_px, y_idx)  # (n_rows, ch)

    # Resample into the canvas: canvas pixel (i, j) has f = x cos β − y sin β.
    jj = (u_first + np.arange(cw, dtype=np.float64)) * m
    ii = (v_first + np.arange(ch, dtype=np.float64)) * m
    map_row = ((jj[None, :] * cb - ii[:, None] * sb - f_lo) * k).astype(np.float32)
    map_col = np.broadcast_to(np.arange(ch, dtype=np.float32)[:, None], (ch, cw))
    return cv2.remap(d_fy.T.copy(), map_row, np.ascontiguousarray(map_col),
                     interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=0.0)


def _window_max(table: np.ndarray, j_half: int, w_px: int, y_px: np.ndarray) -> np.ndarray:
    """max over columns j with |(j − j_half) − y| ≤ w of table[:, j], for each y in ``y_px``."""
    n_rows, n_cols = table.shape
    prefix = np.maximum.accumulate(table, axis=1)
    suffix = np.maximum.accumulate(table[:, ::-1], axis=1)[:, ::-1]
    lo = y_px - w_px + j_half  # first column of the window
    hi = y_px + w_px + j_half  # last column
    out = np.zeros((n_rows, y_px.size), np.float32)
    for col, (a, b) in enumerate(zip(lo, hi, strict=True)):
        a_c, b_c = max(a, 0), min(b, n_cols - 1)
        if a_c > b_c:
            continue
        if a_c == 0:
            out[:, col] = prefix[:, b_c]
        elif b_c == n_cols - 1:
            out[:, col] = suffix[:, a_c]
        else:  # window strictly inside the table (only when β is very large)
            out[:, col] = table[:, a_c:b_c + 1].max(axis=1)
    return out


def _shade(depth: np.ndarray, *, k: float, light: np.ndarray, ambient: float, z0: float,
           h: float) -> np.ndarray:
    """Relative brightness (1 on flat undisturbed ground) of a depth field, float32."""
    gx = cv2.Sobel(depth, cv2.CV_32F, 1, 0, ksize=3, scale=k / 8.0)
    gy = cv2.Sobel(depth, cv2.CV_32F, 0, 1, ksize=3, scale=k / 8.0)
    # Surface z = −depth, so the upward normal is (∂d/∂x, ∂d/∂y, 1)/norm.
    lam = (gx * light[0] + gy * light[1] + light[2]) / np.sqrt(gx * gx + gy * gy + 1.0)
    lam = np.maximum(lam, 0.0)
    bright = (ambient + (1.0 - ambient) * lam) / (ambient + (1.0 - ambient) * light[2])
    # Grooves below the rim floor see less sky (ambient occlusion), and pressed soil is a
    # little darker than loose soil.
    occl = np.clip((depth - z0) / h, 0.0, 1.0)
    # Without rim sinkage (z0 = 0) only the lugs' grooves are pressed.
    pressed = (np.clip(depth / (0.25 * z0), 0.0, 1.0) if z0 > 0.0
               else (depth > 0.0).astype(np.float32))
    return (bright * (1.0 - 0.35 * occl) * (1.0 - 0.06 * pressed)).astype(np.float32)


class ImprintCameraSensor:
    """Imprint camera behind one wheel, capturing at a fixed rate.

    Parameters
    ----------
    wheel
        The imaged wheel.
    rate_hz
        Capture rate [Hz].
    wheel_index
        Index of the imaged wheel, 0-based in the order of docs/design.md §3 (default 1: rear-left).
    track_offset_m
        Distance along the track from the wheel's contact point back to the image centre [m]
        (where the camera looks). Default: the wheel radius plus half the image's along-track
        extent, the nearest stretch of track the wheel does not hide.
    **render_options
        Keyword arguments passed on to :func:`render_imprint` (image size, scale, tilt, light,
        noise, …). ``rng`` and ``sinkage_m`` come with each capture instead. They are checked
        here, by rendering one image with them: a bad option raises :class:`ConfigError` at
        construction, not at a capture inside a simulator step (docs/design.md §3.6).
    """

    def __init__(self, wheel: WheelParams, rate_hz: float = 2.0, wheel_index: int = 1,
                 track_offset_m: float | None = None, **render_options: Any) -> None:
        self.wheel = wheel
        self.rate_hz = check_range("ImprintCameraSensor", "rate_hz", rate_hz, 0.0, 1000.0,
                                   lo_open=True)
        self.wheel_index = check_int("ImprintCameraSensor", "wheel_index", wheel_index, 0, 3)
        for bad in ("rng", "sinkage_m"):
            if bad in render_options:
                raise ConfigError(f"ImprintCameraSensor: {bad} is given per capture, "
                                  "not as a render option")
        self.render_options = dict(render_options)
        try:
            check = render_imprint(0.0, 0.0, wheel, rng=np.random.default_rng(0),
                                   **self.render_options)
        except TypeError as exc:  # an option render_imprint does not have
            raise ConfigError(f"ImprintCameraSensor: {exc}") from None
        size = check.camera.image_size
        k = check.camera.px_per_m
        if track_offset_m is None:
            track_offset_m = wheel.radius_m + 0.5 * size[1] / k
        self.track_offset_m = check_range("ImprintCameraSensor", "track_offset_m",
                                          track_offset_m, 0.0, 10.0)
        self._next_t_s: float | None = None

    @property
    def period_s(self) -> float:
        """Time between captures [s]."""
        return 1.0 / self.rate_hz

    def maybe_capture(self, t_s: float, slip: float, side_slip_rad: float,
                      sinkage_m: float | None, rng: np.random.Generator) -> ImprintImage | None:
        """Return an image if one is due at time ``t_s``, else ``None``.

        The first call captures; later captures follow every ``period_s`` (a late call
        captures once and re-synchronises). Slip is clipped to the renderable range
        [−0.5, 0.95], |β| to 60° and the sinkage [m] to [0, r/2] (a wheel sunk deeper leaves a
        track rendered as at r/2, and its truth says r/2); a NaN sinkage uses the default.
        Nothing here raises for the values it is given (docs/design.md §3.6).
        """
        if self._next_t_s is not None and t_s < self._next_t_s - 1e-9:
            return None
        nxt = t_s + self.period_s if self._next_t_s is None else self._next_t_s + self.period_s
        self._next_t_s = max(nxt, t_s + 0.5 * self.period_s)
        s = float(np.clip(slip, -0.5, 0.95))
        beta = float(np.clip(side_slip_rad, -math.pi / 3, math.pi / 3))
        if sinkage_m is not None and math.isfinite(sinkage_m):
            sinkage_m = float(np.clip(sinkage_m, 0.0, 0.5 * self.wheel.radius_m))
        else:
            sinkage_m = None
        shot = render_imprint(s, beta, self.wheel, sinkage_m=sinkage_m, rng=rng,
                              **self.render_options)
        camera = replace(shot.camera, track_offset_m=self.track_offset_m)
        return replace(shot, camera=camera, t_s=float(t_s), wheel_index=self.wheel_index)


__all__ = ["ImprintTruth", "ImprintImage", "ImprintCameraSensor", "render_imprint",
           "default_px_per_m", "default_sinkage_m"]
