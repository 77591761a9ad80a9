"""Physical parameters of wheels, soils and rovers, and the paper's controller gains.

All dataclasses are frozen and validated on construction: an invalid value raises
:class:`slipctl.errors.ConfigError` naming the field and its valid range. Use
:func:`dataclasses.replace` to derive variants (e.g. in a parameter sweep).

Sources: wheels and soil of the lugged-wheel paper [D Sec. III-B, V-A]; the rover test bed and
gains of the slope-traversal paper [I Sec. IV-A, Table I]. docs/design.md §5 and §7 list the values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from slipctl._validate import check_int, check_range
from slipctl.errors import ConfigError

_DATACLASS = dict(frozen=True, slots=True, kw_only=True)

# Fitted lug shearing coefficients λ_s3 of wheel Wh2, by lug height in mm [D Sec. III-D].
_WH2_LAMBDA_S3 = {5: 0.05, 10: 0.65, 15: 0.75}


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


@dataclass(**_DATACLASS)
class WheelParams:
    """A rigid wheel with straight lugs (grousers).

    Parameters
    ----------
    radius_m
        Radius of the wheel rim without lugs, r [m].
    width_m
        Wheel width, b [m].
    lug_height_m
        Lug (grouser) height, h [m]; 0 for a smooth wheel.
    n_lugs
        Number of lugs around the rim, n.
    shear_coefficient
        Lug shearing coefficient λ_s ∈ [0, 1]; the shearing radius is r_s = r + λ_s h [D eq 2].
    """

    radius_m: float
    width_m: float
    lug_height_m: float = 0.0
    n_lugs: int = 0
    shear_coefficient: float = 0.5

    def __post_init__(self) -> None:
        o = "WheelParams"
        _set(self, "radius_m", check_range(o, "radius_m", self.radius_m, 0.0, None, lo_open=True))
        _set(self, "width_m", check_range(o, "width_m", self.width_m, 0.0, None, lo_open=True))
        _set(self, "lug_height_m", check_range(o, "lug_height_m", self.lug_height_m, 0.0,
                                               self.radius_m))
        _set(self, "n_lugs", check_int(o, "n_lugs", self.n_lugs, 0, 1000))
        _set(self, "shear_coefficient",
             check_range(o, "shear_coefficient", self.shear_coefficient, 0.0, 1.0))

    @property
    def shearing_radius_m(self) -> float:
        """Shearing radius r_s = r + λ_s h [m] [D eq 2]."""
        return self.radius_m + self.shear_coefficient * self.lug_height_m

    @property
    def lug_tip_radius_m(self) -> float:
        """Radius to the lug tips, r + h [m]."""
        return self.radius_m + self.lug_height_m

    @classmethod
    def ding_wh1(cls, lug_height_m: float = 0.010, shear_coefficient: float = 0.5) -> WheelParams:
        """Wheel Wh1 of [D]: r = 135 mm, b = 165 mm, 24 lugs, h ∈ {5, 10, 15} mm.

        [D] fits λ_s3 only for Wh2; Wh1 defaults to λ_s4 = 1/2 [D eq 6].
        """
        return cls(radius_m=0.135, width_m=0.165, lug_height_m=lug_height_m, n_lugs=24,
                   shear_coefficient=shear_coefficient)

    @classmethod
    def ding_wh2(cls, lug_height_m: float = 0.015,
                 shear_coefficient: float | None = None) -> WheelParams:
        """Wheel Wh2 of [D]: r = 157.35 mm, b = 165 mm, 30 lugs, h ∈ {5, 10, 15} mm.

        Without an explicit ``shear_coefficient`` the fitted λ_s3 of [D] is used for
        h = 5, 10, 15 mm (0.05, 0.65, 0.75) and λ_s4 = 1/2 for any other height.
        """
        if shear_coefficient is None:
            h_mm = lug_height_m * 1000.0
            shear_coefficient = 0.5
            for mm, lam in _WH2_LAMBDA_S3.items():
                if abs(h_mm - mm) < 1e-6:
                    shear_coefficient = lam
        return cls(radius_m=0.15735, width_m=0.165, lug_height_m=lug_height_m, n_lugs=30,
                   shear_coefficient=shear_coefficient)

    @classmethod
    def ishigami_testbed(cls) -> WheelParams:
        """Wheel of the four-wheel test bed of [I]: ⌀ 10 cm, 6.4 cm wide, 5 mm paddles.

        [I] does not give the number of paddles; 16 is assumed. λ_s = 1/2 (s4 of [D]).
        """
        return cls(radius_m=0.05, width_m=0.064, lug_height_m=0.005, n_lugs=16,
                   shear_coefficient=0.5)


@dataclass(**_DATACLASS)
class SoilParams:
    """Terramechanics parameters of a loose soil [D eqs 16–22].

    Parameters
    ----------
    k_c
        Cohesive modulus of sinkage [Pa/m^(n-1)].
    k_phi
        Frictional modulus of sinkage [Pa/m^n].
    sinkage_exponent
        Bekker sinkage exponent n (for reference; the stress uses N = n0 + n1 s).
    cohesion_Pa
        Soil cohesion c [Pa].
    friction_angle_rad
        Internal friction angle φ [rad].
    n0, n1
        Slip-sinkage exponent N = n0 + n1·s [D eq 16].
    shear_modulus_m
        Shear deformation modulus K [m] [D eq 21].
    lateral_shear_modulus_m
        Lateral shear deformation modulus K_y [m]; ``None`` means K_y = K (docs/design.md §5).
    c1, c2
        Maximum-stress angle θm = (c1 + c2 s) θ1 [D eq 19].
    c3
        Exit angle θ2 = c3 θ1 [D eq 18]; 0 as in docs/design.md §5.
    unit_weight_N_m3
        Unit weight γ = ρ g of the soil where it lies [N/m³], used only by the side-wall
        bulldozing term (:class:`slipctl.terramechanics.ContactModel`). Default 1500 kg/m³ × 9.81:
        dry loose sand (Toyoura sand, the sand of [I], lies between about 1340 and 1650 kg/m³
        from its loosest to its densest packing).
    """

    k_c: float
    k_phi: float
    sinkage_exponent: float
    cohesion_Pa: float
    friction_angle_rad: float
    n0: float
    n1: float
    shear_modulus_m: float
    lateral_shear_modulus_m: float | None = None
    c1: float = 0.5
    c2: float = -0.3
    c3: float = 0.0
    unit_weight_N_m3: float = 1500.0 * 9.81

    def __post_init__(self) -> None:
        o = "SoilParams"
        _set(self, "k_c", check_range(o, "k_c", self.k_c))
        _set(self, "k_phi", check_range(o, "k_phi", self.k_phi, 0.0, None, lo_open=True))
        _set(self, "sinkage_exponent",
             check_range(o, "sinkage_exponent", self.sinkage_exponent, 0.0, 5.0, lo_open=True))
        _set(self, "cohesion_Pa", check_range(o, "cohesion_Pa", self.cohesion_Pa, 0.0, None))
        _set(self, "friction_angle_rad",
             check_range(o, "friction_angle_rad", self.friction_angle_rad, 0.0, math.pi / 2,
                         hi_open=True))
        _set(self, "n0", check_range(o, "n0", self.n0, 0.0, 5.0, lo_open=True))
        _set(self, "n1", check_range(o, "n1", self.n1, -5.0, 5.0))
        _set(self, "shear_modulus_m",
             check_range(o, "shear_modulus_m", self.shear_modulus_m, 0.0, None, lo_open=True))
        if self.lateral_shear_modulus_m is not None:
            _set(self, "lateral_shear_modulus_m",
                 check_range(o, "lateral_shear_modulus_m", self.lateral_shear_modulus_m, 0.0,
                             None, lo_open=True))
        _set(self, "c1", check_range(o, "c1", self.c1, 0.0, 1.0, lo_open=True))
        _set(self, "c2", check_range(o, "c2", self.c2, -1.0, 1.0))
        _set(self, "c3", check_range(o, "c3", self.c3, -1.0, 1.0, hi_open=True))
        _set(self, "unit_weight_N_m3",
             check_range(o, "unit_weight_N_m3", self.unit_weight_N_m3, 0.0, 1e5))
        # θm must stay inside (θ2, θ1] over the whole slip range −1 ≤ s ≤ 1.
        for s in (-1.0, 1.0):
            ratio = self.c1 + self.c2 * s
            if not (self.c3 < ratio <= 1.0):
                raise ConfigError(
                    f"SoilParams.c1 + c2*s = {ratio:g} at s = {s:g} puts the maximum-stress angle "
                    f"outside (c3, 1] = ({self.c3:g}, 1]: choose c1, c2 with c3 < c1 ± c2 <= 1")
        # The exponent N = n0 + n1 s must stay positive for 0 <= s <= 1.
        if self.n0 + self.n1 <= 0.0:
            raise ConfigError(
                f"SoilParams.n0 + n1 = {self.n0 + self.n1:g} must be > 0 (N = n0 + n1*s at s = 1)")

    @property
    def lateral_shear_modulus(self) -> float:
        """K_y [m]: the lateral modulus, or K when none is set."""
        if self.lateral_shear_modulus_m is None:
            return self.shear_modulus_m
        return self.lateral_shear_modulus_m

    @classmethod
    def ding_simulant(cls, *, n0: float, n1: float, shear_modulus_m: float) -> SoilParams:
        """Ding's lunar soil simulant [D Sec. III-B] with a given slip-sinkage fit."""
        return cls(k_c=15.6e3, k_phi=2407.4e3, sinkage_exponent=1.10, cohesion_Pa=251.0,
                   friction_angle_rad=math.radians(31.9), n0=n0, n1=n1,
                   shear_modulus_m=shear_modulus_m)

    @classmethod
    def ding_simulant_wh1(cls) -> SoilParams:
        """Ding's simulant with the slip-sinkage fit of wheel Wh1: n0 0.76, n1 1.27, K 12 mm."""
        return cls.ding_simulant(n0=0.76, n1=1.27, shear_modulus_m=0.012)

    @classmethod
    def ding_simulant_testbed(cls) -> SoilParams:
        """Ding's simulant with the slip-sinkage exponent reduced to n1 = 0.3 (Wh2's n0, K).

        The default soil of the paper's side-slope scenario (docs/design.md §8): with the Wh2 fit
        n1 = 1.16 the 5-cm test-bed wheel of [I] sinks so deep (flat-ground slip ≈ 0.24) that
        no quasi-static equilibrium exists on 10° once the law steers uphill; n1 = 0.3 gives a
        flat-ground equilibrium slip ≈ 0.17.

        [D] gives no lateral shear data; the lateral modulus K_y = 6 mm (about half of K) is
        chosen so that the simulator's no-control drift matches [I Table II] at 5° and 10°
        (≈ 4–5 % and ≈ 9–10 % RMS of the 1.07 m path).
        """
        return cls(k_c=15.6e3, k_phi=2407.4e3, sinkage_exponent=1.10, cohesion_Pa=251.0,
                   friction_angle_rad=math.radians(31.9), n0=0.81, n1=0.3,
                   shear_modulus_m=0.011, lateral_shear_modulus_m=0.006)

    @classmethod
    def ding_simulant_wh2(cls) -> SoilParams:
        """Ding's simulant with the slip-sinkage fit of wheel Wh2: n0 0.81, n1 1.16, K 11 mm."""
        return cls.ding_simulant(n0=0.81, n1=1.16, shear_modulus_m=0.011)


@dataclass(**_DATACLASS)
class RoverParams:
    """A four-wheel, four-steer rover (wheel numbering of docs/design.md §3).

    Parameters
    ----------
    half_wheelbase_m
        l: longitudinal distance from the centre of gravity to the front/rear axle [m].
    half_tread_m
        d: lateral distance from the centre of gravity to the left/right wheels [m].
    mass_kg
        Total mass [kg].
    cg_height_m
        Height of the centre of gravity above the wheel contact plane [m].
    wheel
        The wheel (all four are alike).
    steer_limit_rad
        Steering range ±limit [rad].
    steer_rate_limit_radps
        Steering rate limit [rad/s].
    omega_limit_radps
        Largest wheel rate [rad/s].
    gravity_mps2
        Gravitational acceleration [m/s²] (Earth 9.81, Mars 3.71, Moon 1.62).
    """

    half_wheelbase_m: float
    half_tread_m: float
    mass_kg: float
    cg_height_m: float
    wheel: WheelParams
    steer_limit_rad: float = math.pi / 2
    steer_rate_limit_radps: float = 1.5
    omega_limit_radps: float = 3.0
    gravity_mps2: float = 9.81

    def __post_init__(self) -> None:
        o = "RoverParams"
        for name in ("half_wheelbase_m", "half_tread_m", "mass_kg"):
            _set(self, name, check_range(o, name, getattr(self, name), 0.0, None, lo_open=True))
        _set(self, "cg_height_m", check_range(o, "cg_height_m", self.cg_height_m, 0.0, None))
        if not isinstance(self.wheel, WheelParams):
            raise ConfigError(f"RoverParams.wheel = {self.wheel!r} must be a WheelParams")
        _set(self, "steer_limit_rad", check_range(o, "steer_limit_rad", self.steer_limit_rad,
                                                  0.0, math.pi, lo_open=True))
        for name in ("steer_rate_limit_radps", "omega_limit_radps", "gravity_mps2"):
            _set(self, name, check_range(o, name, getattr(self, name), 0.0, None, lo_open=True))

    @property
    def weight_N(self) -> float:
        """Weight m·g [N]."""
        return self.mass_kg * self.gravity_mps2

    @classmethod
    def ishigami_testbed(cls, wheel: WheelParams | None = None) -> RoverParams:
        """The four-wheel test bed of [I Sec. IV-A].

        Wheelbase 0.44 m, tread 0.30 m, 13.5 kg, steering ±90°. The CG height (0.12 m of a
        0.30 m tall rover), steering rate (1.5 rad/s) and wheel-rate limit (3 rad/s) are not
        given in [I] and are assumed.
        """
        return cls(half_wheelbase_m=0.22, half_tread_m=0.15, mass_kg=13.5, cg_height_m=0.12,
                   wheel=wheel if wheel is not None else WheelParams.ishigami_testbed(),
                   steer_limit_rad=math.pi / 2, steer_rate_limit_radps=1.5,
                   omega_limit_radps=3.0)


@dataclass(**_DATACLASS)
class PaperGains:
    """Gains and set-points of the slip-compensation law [I eqs 2, 3, 16; Table I].

    Parameters
    ----------
    k1, k2, k3
        Path-following gains on l_e [1/m²·…], θ_e and θ̇_e (front wheels) [I eq 2].
    k4, k5, k6
        Sideslip gains on β0, θ_e and θ̇_e (rear wheels) [I eq 3].
    v_d_mps
        Desired vehicle speed v_d [m/s].
    s_ref
        Reference slip ratio for slip regulation [I eq 16]; [I] uses 0.1–0.3.
    """

    k1: float = 10.0
    k2: float = 2.0
    k3: float = 0.30
    k4: float = 0.10
    k5: float = 0.30
    k6: float = 0.0
    v_d_mps: float = 0.045
    s_ref: float = 0.1

    def __post_init__(self) -> None:
        o = "PaperGains"
        for f in fields(self):
            if f.name.startswith("k"):
                _set(self, f.name, check_range(o, f.name, getattr(self, f.name), 0.0, 1e6))
        _set(self, "v_d_mps", check_range(o, "v_d_mps", self.v_d_mps, 0.0, 10.0, lo_open=True))
        _set(self, "s_ref", check_range(o, "s_ref", self.s_ref, 0.0, 0.9))

    @classmethod
    def table1(cls) -> PaperGains:
        """The gains of [I Table I] in docs/design.md §7's reading of the scrambled table."""
        return cls(k1=10.0, k2=2.0, k3=0.30, k4=0.10, k5=0.30, k6=0.0, v_d_mps=0.045, s_ref=0.1)


__all__ = ["WheelParams", "SoilParams", "RoverParams", "PaperGains"]
