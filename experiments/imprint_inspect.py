"""Render one trace-imprint image, run the estimator and save every pipeline stage as PNG.

The stages follow [T Fig. 15]: input, view-corrected, Retinex, Otsu binary, opening,
small-region elimination, segmentation into trace units, extracted features. Every stage is
written, also when the estimator refuses the image (stages it did not reach are computed on
what it had found, and say so). Each picture has a title, a caption saying what it shows, a
scale bar in mm and a key for the lines drawn over it; the last one prints the estimate beside
the truth. The carved depth field of the renderer is saved too (``depth.png``), so the image
can be compared with what made it.

Usage::

    slipctl imprint --slip 0.2 --side-slip-deg 10 --out DIR
"""

from __future__ import annotations

import argparse
import io
import math
import re
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from estimation.trace_imprint import STAGES, ImprintEstimator, ImprintInspection, unit_lines
from experiments.storage import atomic_write_bytes
from sim.imprint import ImprintImage, render_imprint
from slipctl.errors import ConfigError
from slipctl.params import WheelParams

_WHEELS = {
    "wh2": WheelParams.ding_wh2,
    "wh1": WheelParams.ding_wh1,
    "testbed": WheelParams.ishigami_testbed,
}

# Title and caption of each stage picture.
STAGE_TEXT = {
    "0_input": ("input image", "What the camera sees: the track of the wheel, lit from one "
                "side, with an illumination gradient, blur and noise."),
    "1_view_corrected": ("view correction", "The image mapped to the ground plane by the "
                         "camera's homography; the grid is 10 mm on the ground, so a square "
                         "here is square on the soil (identity for a nadir camera)."),
    "2_retinex": ("Retinex illumination correction", "Log image minus the log of a blurred "
                  "surround, over the track rows: shading and the light gradient removed, "
                  "the trace units stand out."),
    "3_binary": ("Otsu threshold", "Dark (lug-sheared) parts of the analysed band in white, "
                 "threshold chosen by Otsu's method."),
    "4_opened": ("morphological opening", "The binary band after an opening with a 3 px "
                 "disc: single-pixel noise and thin bridges removed."),
    "5_filtered": ("small regions removed", "Components smaller than the minimum area are "
                   "dropped; removed pixels in gray."),
    "6_segmentation": ("segmentation into trace units", "Components that cross most of the "
                       "band, one colour each: the trace units whose spacing is Δx_p."),
    "7_features": ("features", "Contours, analysed band and the fitted unit lines (spacing "
                   "Δx_p, lean β) over the view-corrected image."),
}

_KEY = {"contour": ("tab:cyan", "-", "trace contours (b_all apart)"),
        "band": ("gold", "--", "analysed band (departure-phase lines only)"),
        "units": ("magenta", "-", "fitted trace-unit lines (Δx_p apart, leaning by β)")}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of the imprint inspection to ``parser``."""
    parser.add_argument("--slip", type=float, default=0.2, help="slip ratio s (default 0.2)")
    parser.add_argument("--side-slip-deg", type=float, default=10.0,
                        help="side-slip angle β in degrees (default 10)")
    parser.add_argument("--tilt-deg", type=float, default=0.0,
                        help="camera tilt from nadir in degrees (default 0)")
    parser.add_argument("--sinkage-mm", type=float, default=None,
                        help="rim sinkage in mm (default: 6 %% of the wheel radius)")
    parser.add_argument("--noise", type=float, default=3.0,
                        help="sensor noise standard deviation in gray levels (default 3)")
    parser.add_argument("--wheel", choices=sorted(_WHEELS), default="wh2",
                        help="wheel preset (default wh2: Ding's Wh2, 30 lugs, h = 15 mm)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", type=Path, default=Path("results/imprint"),
                        help="directory for the PNG files (default results/imprint)")


# The renderer's parameters as the flags that set them: (flag, factor from the parameter's
# unit to the flag's, unit name).
_FLAGS = {
    "render_imprint.slip": ("--slip", 1.0, ""),
    "render_imprint.side_slip_rad": ("--side-slip-deg", 180.0 / math.pi, " deg"),
    "render_imprint.sinkage_m": ("--sinkage-mm", 1e3, " mm"),
    "render_imprint.noise_std": ("--noise", 1.0, " gray levels"),
    "ImprintCamera.tilt_rad": ("--tilt-deg", 180.0 / math.pi, " deg"),
}
_RANGE_ERROR = re.compile(r"^(?P<field>[\w.]+) = (?P<value>\S+) (?P<what>is out of range|is not "
                          r"finite|is not a number): must be in (?P<lo>[\[(])(?P<a>[^,]+), "
                          r"(?P<b>[^\])]+)(?P<hi>[\])])$")


def flag_message(exc: ConfigError, args: argparse.Namespace) -> str:
    """A renderer's range error told in the flag's own units (degrees, mm), e.g.
    ``--side-slip-deg 95 is out of range: must be in [-60, 60] deg``; other errors unchanged."""
    m = _RANGE_ERROR.match(str(exc))
    if m is None or m["field"] not in _FLAGS:
        return str(exc)
    flag, k, unit = _FLAGS[m["field"]]
    given = getattr(args, flag[2:].replace("-", "_"))

    def conv(x: str) -> str:
        try:
            return f"{float(x) * k:.4g}"
        except ValueError:
            return x

    return (f"{flag} {given:g} {m['what']}: must be in {m['lo']}{conv(m['a'])}, "
            f"{conv(m['b'])}{m['hi']}{unit}")


def run(args: argparse.Namespace) -> int:
    """Render, estimate, write the stage images and print truth and estimate.

    Returns 0 when the estimator gave an estimate, 1 when it reported a failure.
    """
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a folder")
    wheel = _WHEELS[args.wheel]()
    rng = np.random.default_rng(args.seed)
    try:
        shot = render_imprint(
            args.slip, math.radians(args.side_slip_deg), wheel,
            sinkage_m=None if args.sinkage_mm is None else args.sinkage_mm * 1e-3,
            camera_tilt_rad=math.radians(args.tilt_deg), noise_std=args.noise, rng=rng)
    except ConfigError as exc:
        raise ConfigError(flag_message(exc, args)) from None
    insp = ImprintEstimator(wheel, shot.camera).inspect(shot.image)
    est = insp.estimate

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create --out {out}: {exc.strerror or exc}") from None
    written = write_stage_pictures(insp, shot, out)

    t = shot.truth
    print(f"wheel {args.wheel}: r = {wheel.radius_m * 1e3:.1f} mm, "
          f"b = {wheel.width_m * 1e3:.0f} mm, n = {wheel.n_lugs}, "
          f"h = {wheel.lug_height_m * 1e3:.0f} mm, "
          f"r_s = {wheel.shearing_radius_m * 1e3:.2f} mm; "
          f"{shot.camera.px_per_m:.0f} px/m, tilt {args.tilt_deg:g} deg")
    print(f"truth:    s = {t.slip:.4f}  beta = {math.degrees(t.side_slip_rad):7.3f} deg  "
          f"dx_p = {t.dx_p_m * 1e3:.3f} mm  theta1 = {math.degrees(t.theta1_rad):.3f} deg  "
          f"sinkage = {t.sinkage_m * 1e3:.2f} mm")
    if est.ok:
        print(f"estimate: s = {est.slip:.4f}  beta = {math.degrees(est.side_slip_rad):7.3f} deg  "
              f"dx_p = {est.dx_p_m * 1e3:.3f} mm  theta1 = {math.degrees(est.theta1_rad):.3f} deg")
        print(f"          +- s {est.slip_std:.4f}, beta {math.degrees(est.side_slip_std_rad):.3f} "
              f"deg, dx_p {est.dx_p_std_m * 1e3:.3f} mm")
        print(f"          dx_p spectral {est.dx_p_spectral_m * 1e3:.3f} mm, segmentation "
              f"{est.dx_p_segmentation_m * 1e3:.3f} mm ({est.n_units} units); theta1 Hough "
              f"{math.degrees(est.theta1_hough_rad):.2f} deg; track width "
              f"{est.track_width_m * 1e3:.1f} mm; spectral SNR {est.spectral_snr:.0f}")
        print(f"error:    s {est.slip - t.slip:+.4f}  beta "
              f"{math.degrees(est.side_slip_rad - t.side_slip_rad):+.3f} deg")
    else:
        print(f"estimate: none ({est.reason}, at the {insp.failed_step})")
        if insp.filled:
            print(f"          stages not reached, computed for inspection: "
                  f"{', '.join(insp.filled)}")
    print(f"wrote {len(written)} images to {out}")
    return 0 if est.ok else 1


# --- pictures --------------------------------------------------------------------------------


def _nice_length_mm(span_mm: float) -> float:
    """A round scale-bar length near a fifth of ``span_mm``."""
    target = span_mm / 5.0
    for v in (1, 2, 5, 10, 20, 50, 100, 200, 500):
        if v >= target:
            return float(v)
    return 1000.0


def _scale_bar(ax: Any, width: float, height: float, length_mm: float | None = None,
               units_per_mm: float = 1.0, where: str = "") -> None:
    """A white bar with a black edge and its length in mm, bottom left of an image whose axes
    span ``width`` × ``height`` in units of ``1 / units_per_mm`` mm."""
    from matplotlib.patches import Rectangle

    if length_mm is None:
        length_mm = _nice_length_mm(width / units_per_mm)
    length = length_mm * units_per_mm
    x0, y0 = 0.04 * width, 0.94 * height
    thick = 0.012 * height
    ax.add_patch(Rectangle((x0, y0 - thick), length, thick, facecolor="white",
                           edgecolor="black", lw=1.0, zorder=5))
    ax.text(x0 + 0.5 * length, y0 - thick - 0.01 * height, f"{length_mm:g} mm{where}",
            color="white", ha="center", va="bottom", fontsize=9, zorder=6,
            bbox={"facecolor": "black", "alpha": 0.6, "pad": 1.5, "edgecolor": "none"})


def _observed_px_per_mm(camera: Any) -> float:
    """Scale of the observed (perspective) image at its centre [px/mm]: the observed length
    of a 10 mm ground segment along the track through the centre of the rectified view."""
    hgt, wid = camera.image_size
    half = 5e-3 * camera.px_per_m
    u, v = camera.rect_to_observed(np.array([0.5 * wid - half, 0.5 * wid + half]),
                                   np.array([0.5 * hgt, 0.5 * hgt]))
    return float(math.hypot(u[1] - u[0], v[1] - v[0])) / 10.0


def _truth_and_estimate(insp: ImprintInspection, shot: ImprintImage) -> str:
    t, e = shot.truth, insp.estimate
    lines = [f"truth:     s = {t.slip:.3f}   β = {math.degrees(t.side_slip_rad):+.2f}°   "
             f"Δx_p = {t.dx_p_m * 1e3:.2f} mm"]
    if e.ok:
        lines.append(f"estimate:  s = {e.slip:.3f} ± {e.slip_std:.3f}   "
                     f"β = {math.degrees(e.side_slip_rad):+.2f}° ± "
                     f"{math.degrees(e.side_slip_std_rad):.2f}°   Δx_p = {e.dx_p_m * 1e3:.2f} mm")
        lines.append(f"error:     Δs = {e.slip - t.slip:+.4f}   "
                     f"Δβ = {math.degrees(e.side_slip_rad - t.side_slip_rad):+.2f}°")
    else:
        lines.append(f"estimate:  none — {e.reason} (at the {insp.failed_step})")
    return "\n".join(lines)


def _stage_figure(name: str, insp: ImprintInspection, shot: ImprintImage) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D

    img = insp.stages[name]
    geom = insp.geometry
    hgt, wid = img.shape
    mm = 1e3 / shot.camera.px_per_m  # mm per pixel of the view-corrected image
    w_mm, h_mm = wid * mm, hgt * mm
    index = STAGES.index(name)
    title, caption = STAGE_TEXT[name]
    final = name == STAGES[-1]
    # The input of a tilted camera is a perspective view: no single scale, pixel axes.
    perspective = name == "0_input" and not shot.camera.is_nadir
    if perspective:
        w_mm, h_mm = float(wid), float(hgt)
        caption += (" Tilted camera: a perspective view, in pixels; the scale bar holds at "
                    "the image centre only.")
    extent = (0.0, w_mm, h_mm, 0.0)

    note = ""
    if name in insp.filled:
        rows = ("the analysed band" if "va" in geom
                else "the track rows found" if "v_top" in geom else "the whole image")
        note = (f"Not reached by the estimator, which stopped at the {insp.failed_step} "
                f"({insp.estimate.reason}); "
                + ("features drawn as far as they were measured." if final
                   else f"computed here on {rows} to show why."))
    elif not insp.estimate.ok and insp.failed_step == "input check":
        note = f"Refused by the input check: {insp.estimate.reason}."
    cap_lines = textwrap.wrap(caption, 100)
    note_lines = textwrap.wrap(note, 100)
    box_lines = _truth_and_estimate(insp, shot).splitlines() if final else []
    line_in = 0.2
    text_in = 0.25 + line_in * (len(cap_lines) + len(note_lines)
                                + (len(box_lines) + 1.2 if box_lines else 0))
    img_in, title_in, label_in = 5.2, 0.45, 0.5
    fig_h = title_in + img_in + label_in + text_in
    fig = plt.figure(figsize=(8.0, fig_h))
    ax = fig.add_axes((0.09, (text_in + label_in) / fig_h, 0.88, img_in / fig_h))

    if name == "6_segmentation":
        cmap = ListedColormap(np.vstack([[0.0, 0.0, 0.0, 1.0],
                                         plt.get_cmap("tab20")(np.linspace(0, 1, 255))]))
        ax.imshow(img, cmap=cmap, vmin=0, vmax=255, extent=extent, interpolation="nearest")
    elif name == "5_filtered":
        # Kept components white, pixels removed by the area filter gray.
        removed = (insp.stages["4_opened"] > 0) & (img == 0)
        show = np.where(img > 0, 255, np.where(removed, 110, 0)).astype(np.uint8)
        ax.imshow(show, cmap="gray", vmin=0, vmax=255, extent=extent, interpolation="nearest")
    else:
        ax.imshow(img, cmap="gray", vmin=0, vmax=255, extent=extent, interpolation="nearest")

    keys = []
    if name == "1_view_corrected":
        for x in np.arange(10.0, w_mm, 10.0):
            ax.axvline(x, color="white", alpha=0.25, lw=0.6)
        for y in np.arange(10.0, h_mm, 10.0):
            ax.axhline(y, color="white", alpha=0.25, lw=0.6)
    if name in ("2_retinex", "7_features") and "v_top" in geom:
        c, ls, _ = _KEY["contour"]
        for v in (geom["v_top"], geom["v_bot"]):
            ax.axhline(v * mm, color=c, ls=ls, lw=1.4)
        keys.append("contour")
    if index >= 2 and "va" in geom:
        c, ls, _ = _KEY["band"]
        for v in (geom["va"], geom["vb"] - 1):
            ax.axhline(v * mm, color=c, ls=ls, lw=1.4)
        keys.append("band")
    if final:
        lines = unit_lines(geom, wid, hgt)
        c, ls, _ = _KEY["units"]
        for (u1, v1), (u2, v2) in lines:
            ax.plot([u1 * mm, u2 * mm], [v1 * mm, v2 * mm], color=c, ls=ls, lw=1.0)
        if lines:
            keys.append("units")
    ax.set_xlim(0.0, w_mm)
    ax.set_ylim(h_mm, 0.0)
    if perspective:
        ax.set_xlabel("image column [px]")
        ax.set_ylabel("image row [px]")
        _scale_bar(ax, w_mm, h_mm, units_per_mm=_observed_px_per_mm(shot.camera),
                   where=" at the centre")
    else:
        ax.set_xlabel("along the track [mm]")
        ax.set_ylabel("across the track [mm]")
        _scale_bar(ax, w_mm, h_mm)
    if keys:
        handles = [Line2D([], [], color=_KEY[k][0], ls=_KEY[k][1], lw=1.6, label=_KEY[k][2])
                   for k in keys]
        ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.85)

    fig.suptitle(f"stage {index + 1} of {len(STAGES)}: {title}", fontsize=13,
                 y=1.0 - 0.12 / fig_h, va="top")
    y = text_in - 0.2
    if box_lines:
        fig.text(0.09, y / fig_h, "\n".join(box_lines), fontsize=10, family="monospace",
                 va="top", bbox={"facecolor": "#f4f4f4", "edgecolor": "gray", "pad": 5})
        y -= line_in * (len(box_lines) + 1.2)
    for text, color in ((cap_lines, "black"), (note_lines, "tab:red")):
        for line in text:
            fig.text(0.09, y / fig_h, line, fontsize=9, color=color, va="top")
            y -= line_in
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, pil_kwargs={"compress_level": 1})
    plt.close(fig)
    return buf.getvalue()


def _depth_figure(shot: ImprintImage) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    depth_mm = np.asarray(shot.depth_m) * 1e3
    hgt, wid = depth_mm.shape
    mm = 1e3 / shot.camera.px_per_m
    w_mm, h_mm = wid * mm, hgt * mm
    fig = plt.figure(figsize=(8.0, 6.4))
    ax = fig.add_axes((0.08, 0.14, 0.76, 0.76))
    im = ax.imshow(depth_mm, cmap="viridis", extent=(0.0, w_mm, h_mm, 0.0),
                   interpolation="nearest")
    cax = fig.add_axes((0.86, 0.14, 0.03, 0.76))
    fig.colorbar(im, cax=cax, label="depth below the surface [mm]")
    ax.set_xlabel("along the track [mm]")
    ax.set_ylabel("across the track [mm]")
    _scale_bar(ax, w_mm, h_mm)
    t = shot.truth
    fig.suptitle(f"rendered depth field: s = {t.slip:.3f}, β = {math.degrees(t.side_slip_rad):+.2f}°,"
                 f" Δx_p = {t.dx_p_m * 1e3:.2f} mm", fontsize=12, y=0.97)
    fig.text(0.08, 0.05, "The soil carved by the lugs and the rim (what the image shows, before "
             "light, camera and noise).", fontsize=9)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, pil_kwargs={"compress_level": 1})
    plt.close(fig)
    return buf.getvalue()


def write_stage_pictures(insp: ImprintInspection, shot: ImprintImage, out: Path) -> list[Path]:
    """Write ``stage_<name>.png`` for every stage and ``depth.png`` into ``out``; return the
    paths, in pipeline order."""
    written = []
    for name in STAGES:
        path = out / f"stage_{name}.png"
        atomic_write_bytes(path, _stage_figure(name, insp, shot))
        written.append(path)
    path = out / "depth.png"
    atomic_write_bytes(path, _depth_figure(shot))
    written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(prog="python -m experiments.imprint_inspect",
                                     description=(__doc__ or "").split("\n\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
