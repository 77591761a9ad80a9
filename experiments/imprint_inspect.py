"""Render one trace-imprint image, run the estimator and save every pipeline stage as PNG.

The stages follow [T Fig. 15]: input, view-corrected, Retinex, Otsu binary, opening,
small-region elimination, segmentation into trace units, extracted features. The carved depth
field of the renderer is saved too, so the image can be compared with what made it.

Usage::

    python -m experiments.imprint_inspect --slip 0.2 --side-slip-deg 10 --out DIR
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

import cv2
import numpy as np

from estimation.trace_imprint import ImprintEstimator
from sim.imprint import render_imprint
from slipctl.errors import ConfigError
from slipctl.params import WheelParams

_WHEELS = {
    "wh2": WheelParams.ding_wh2,
    "wh1": WheelParams.ding_wh1,
    "testbed": WheelParams.ishigami_testbed,
}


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
    est, stages = ImprintEstimator(wheel, shot.camera).estimate_with_stages(shot.image)

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create --out {out}: {exc.strerror or exc}") from None
    written = []
    for name, img in stages.items():
        path = out / f"stage_{name}.png"
        cv2.imwrite(str(path), img)
        written.append(path)
    depth = shot.depth_m
    scale = 255.0 / max(float(depth.max()), 1e-9)
    path = out / "depth.png"
    cv2.imwrite(str(path), np.clip(depth * scale, 0, 255).astype(np.uint8))
    written.append(path)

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
        print(f"estimate: none ({est.reason})")
    print(f"wrote {len(written)} images to {out}")
    return 0 if est.ok else 1


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(prog="python -m experiments.imprint_inspect",
                                     description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
