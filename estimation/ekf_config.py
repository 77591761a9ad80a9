"""Settings of :class:`~estimation.ekf.SlipEKF`: its noise models, rates and switches, and how
far its own rover and soil model is from the plant's (docs/design.md §9.4).

They live apart from the filter: a module that only reads or checks these settings need not
import filterpy.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from slipctl._validate import check_int, check_range, keep_in_range
from slipctl.errors import ConfigError
from slipctl.params import RoverParams, SoilParams


@dataclass(frozen=True, slots=True, kw_only=True)
class ModelPerturbation:
    """How far the estimator's rover, wheel and soil model is from the simulator's (1σ).

    Each run draws one multiplicative factor exp(σ z) per parameter (z standard normal; the
    friction angle is shifted by σ z instead), scaled by ``scale`` (0: the estimator knows the
    plant exactly). Why these sizes:

    - soil moduli and strength (k_c, k_φ, c, K, K_y): 20 % — planetary regolith parameters are
      known to tens of percent at best, and the lateral modulus of this project's test-bed soil
      was itself fitted (docs/design.md §8.9);
    - friction angle: 2° — a well-tested simulant's φ is known to a degree or two;
    - slip-sinkage exponents n0: 5 %, n1: 20 % — fitted per wheel in [D], not measured;
    - rover mass: 2 %, CG height: 10 % — weighed, but the CG height is a design estimate;
    - rim radius: 0.3 %, lug height: 5 % — measured geometry, worn lugs.

    The shear coefficient λ_s is not perturbed: it fixes the slip *definition* (r_s) that the
    controller, the truth and the estimator share.
    """

    scale: float = 1.0
    soil_modulus_rel: float = 0.2
    friction_angle_rad: float = math.radians(2.0)
    n0_rel: float = 0.05
    n1_rel: float = 0.2
    mass_rel: float = 0.02
    cg_height_rel: float = 0.1
    radius_rel: float = 0.003
    lug_height_rel: float = 0.05

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            keep_in_range(self, "ModelPerturbation", f.name, 0.0, 10.0)

    def apply(self, rover: RoverParams, soil: SoilParams,
              rng: np.random.Generator) -> tuple[RoverParams, SoilParams]:
        """The estimator's (rover, soil): the given ones perturbed by one draw from ``rng``."""
        z = rng.standard_normal(12)
        k = self.scale
        if k == 0.0:
            return rover, soil

        def f(rel: float, i: int) -> float:
            return math.exp(k * rel * float(z[i]))

        w = rover.wheel
        # The rim radius moves, the shearing radius (slip definition) is kept: λ_s compensates.
        radius = w.radius_m * f(self.radius_rel, 0)
        lug = w.lug_height_m * f(self.lug_height_rel, 1)
        lam = w.shear_coefficient
        if lug > 0.0:
            lam = min(max((w.shearing_radius_m - radius) / lug, 0.0), 1.0)
        wheel = dataclasses.replace(w, radius_m=radius, lug_height_m=min(lug, radius),
                                    shear_coefficient=lam)
        rov = dataclasses.replace(rover, wheel=wheel, mass_kg=rover.mass_kg * f(self.mass_rel, 2),
                                  cg_height_m=rover.cg_height_m * f(self.cg_height_rel, 3))
        ky = soil.lateral_shear_modulus_m
        phi = soil.friction_angle_rad + k * self.friction_angle_rad * float(z[9])
        sl = dataclasses.replace(
            soil, k_c=soil.k_c * f(self.soil_modulus_rel, 4),
            k_phi=soil.k_phi * f(self.soil_modulus_rel, 5),
            cohesion_Pa=soil.cohesion_Pa * f(self.soil_modulus_rel, 6),
            shear_modulus_m=soil.shear_modulus_m * f(self.soil_modulus_rel, 7),
            lateral_shear_modulus_m=None if ky is None else ky * f(self.soil_modulus_rel, 8),
            friction_angle_rad=min(max(phi, math.radians(5.0)), math.radians(60.0)),
            n0=soil.n0 * f(self.n0_rel, 10), n1=soil.n1 * f(self.n1_rel, 11))
        return rov, sl


#: The on/off fields of :class:`EkfConfig`; every other field but ``perturbation`` is a number.
_SWITCHES = ("use_imprint", "use_inversion", "combined_slip", "bulldozing",
             "soil_patch_in_strength")


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfConfig:
    """Noise models, rates and switches of :class:`~estimation.ekf.SlipEKF`.

    Process noise is given as random-walk intensities σ (the state changes by N(0, σ² dt) per
    step dt); measurement noise comes with the messages (``Measurement.std``) plus the model
    terms below.

    Parameters
    ----------
    twist_walk_mps_per_sqrt_s, yaw_rate_walk_radps_per_sqrt_s
        Change of v_x, v_y and of ω that the held-slip model does not predict. The twist's
        4 mm/s/√s leaves the NEES below its band on 12–25 % of the steps; 3 mm/s/√s would be
        consistent but makes the slip valid early enough to drive into a soil change that the
        filter does not see (docs/design.md §9.5).
    lateral_walk_mps_per_sqrt_s
        The walk of v_y alone when given (``None``: ``twist_walk_mps_per_sqrt_s``). On the
        side-slope traverses the true lateral velocity changes at half to two thirds of the rate
        of the longitudinal one (docs/design.md §9.5).
    pose_walk_m_per_sqrt_s, heading_walk_rad_per_sqrt_s
        Integration error of position and heading.
    attitude_walk_rad_per_sqrt_s
        Roll/pitch error of integrating the (biased) gyro x/y rates.
    gyro_bias_walk_radps_per_sqrt_s, inversion_bias_walk_per_sqrt_s
        Drift of the gyro z bias and of the inversion's slip bias.
    steer_walk_rad_per_sqrt_s, wheel_rate_walk_radps_per_sqrt_s
        How far the servos and motors may stray from the estimator's actuator model.
    gyro_bias_std_radps, attitude_std_rad, inversion_bias_std, wheel_rate_std_radps
        Prior standard deviations at reset (the pose/twist prior comes with the initial state).
    wheel_tau_s
        Time constant of the estimator's wheel-motor model [s]: the wheel's velocity loop, 0.1 s
        on the test bed (its data, docs/design.md §8.13).
    steer_tau_s
        Time constant of the estimator's steering-servo model [s]: a first-order position loop
        under the rover's steering-rate limit (the test bed's servos have 0.1 s, docs/design.md
        §8.13). 0, the default: a servo that slews at the rate limit until it arrives, which
        did as well on the EKF evaluation (docs/design.md §9.5).
    motor_stall_torque_Nm, motor_no_load_radps
        The wheel motors' torque line, T_avail(ω) = T_stall (1 − |ω|/ω0), from their data sheet
        (the test bed's, as the simulator's actuators, docs/design.md §8.6). A wheel whose
        measured motor torque exceeds T_avail of its command cannot reach the command: the
        motor model then drives it toward the rate on the torque line at the measured torque,
        ω0 (1 − T/T_stall), instead (the plant's torque limit, §8.11). ``motor_stall_torque_Nm
        = 0`` takes the motors to reach every command.
    start_slip_std, start_angle_std_rad
        How well the estimator's own quasi-static model predicts the slips of wheels that start
        from rest (the force balance of :mod:`slipctl.force_balance` with its own soil, solved
        then): over the perturbed models of :class:`ModelPerturbation` that prediction is off
        by 0.088 RMS in slip and 3.1° in slip angle on a 10° slope (docs/design.md §9.4).
    start_slip
        Slip assumed for a starting wheel when that force balance has no solution [-].
    combined_slip, bulldozing
        Contact options of the estimator's terramechanics, in that force balance and in the
        torque inversion (:class:`slipctl.terramechanics.ContactModel`): shear strength shared
        by the longitudinal and lateral slip, and the sidewall's bulldozing resistance. With
        both off (the contact of [D] alone) the force balance of a rover on a 10° side slope
        puts the slips 0.035 and 2.5° below those of a plant with them, and the inversion of a
        wheel at slip 0.2 and slip angle −11° (−20°) returns 0.18 (0.14) (docs/design.md §9.4).
    max_predict_dt_s
        Longest single prediction step [s] (longer gaps are subdivided).
    accel_model_std_mps2
        Accelerometer error beyond its white noise: turn-on bias and the v̇ the quasi-static
        model leaves out [m/s²].
    inversion_rate_hz
        Rate of the terramechanics inversion on the averaged torques [Hz].
    inversion_load_std_N
        Uncertainty of the static wheel loads fed to the inversion [N], > 0 (the inversion's
        covariance is J⁻¹RJ⁻ᵀ with this R: it needs some).
    inversion_model_std
        Slip error of the inversion beyond its measurement noise, the common bias b_s and the
        soil errors e_i: white per-sample error [-].
    steer_zero_std_rad, steer_zero_walk_rad_per_sqrt_s
        Prior std and drift of each wheel's steering zero error o_i (states 24–27): the trim
        of a servo and the alignment of a wheel are not known to better than a degree or two;
        the steering encoders reveal it once a servo has settled.
    soil_patch_slip_std, soil_patch_length_m
        The per-wheel soil error e_i of the inversion (states 20–23): stationary std [-] and
        correlation length over the wheel's travel [m]. Sized from the patchy sand the
        estimator expects (strength varying by ~10 % over ~15 cm, docs/design.md §8): the
        estimator's own inversion, fed the torque of slip 0.3 on a soil 10 % stronger or
        weaker, returns a slip 0.05–0.06 off.
    soil_patch_in_strength, soil_patch_strength_std
        What the soil error e_i under a wheel is. False, the default: a slip, added to the
        inversion's slip as it is, of stationary std ``soil_patch_slip_std``. True: the log of
        the ground's shear strength over the model's, ε_i, of stationary std
        ``soil_patch_strength_std`` [-] (the ~10 % of the patchy sand above). It moves the
        inversion's slip by κ_i ε_i, κ_i = ∂s/∂ε of the inversion at its solution
        (:attr:`estimation.terramechanics.Inversion.slip_per_log_strength`): 0.24 at slip 0.1,
        0.57 at 0.3, 1.06 at 0.5 and 1.8 at 0.7 on the test bed. A patch then moves the slip
        read by more the more the wheel slips, as it does (docs/design.md §9.4); the common
        bias b_s stays a slip (a soil model off as a whole is not off in strength alone).
    imprint_slip_std, imprint_angle_std_rad
        Floors of the imprint estimate's uncertainty.
    slip_drift_per_sqrt_s, slip_angle_drift_rad_per_sqrt_s
        How much slip and slip angle change over the imprint's delay beyond the held-slip model
        and its drift rates (added to its variance as σ² × delay).
    slip_rate_tau_s, slip_rate_std_per_s, slip_angle_rate_std_radps,
    slip_rate_walk_per_s_sqrt_s, slip_angle_rate_walk_radps_per_sqrt_s
        The common drift rates ṡ, β̇ of the wheels' slips (states 18–19): correlation time
        [s], prior std and random-walk intensity. They carry a trend — slip rising as a turn
        climbs the slope — across the imprint's delay.
    gate_probability
        χ² quantile of the NIS gate.
    gate_lockout_count
        After this many consecutive gate rejections of one sensor, its next measurement is taken
        (re-acquisition; counted in :attr:`SlipEKF.reacquired`): a ground velocity (visual
        odometry) re-opens the covariance of v_x, v_y by its residual and is taken with its
        own noise; any other with its noise inflated to put its NIS on the gate. A reading of
        the sensor that passes its gate, alone or in a stacked update, ends the run of
        rejections.
    bias_watch_tau_s, bias_watch_threshold
        Gyro-bias change detection: a moving mean (time constant [s], at 100 Hz) of the
        normalised gyro residual that leaves ± threshold × its std re-opens the bias's
        covariance by the size of the shift. Not while a wheel starts from rest (the start's
        lurch is the body's yaw, not a bias).
    bias_watch_driving_min_radps, bias_watch_driving_persist_s
        While driving, the watch acts only on a gyro residual at least this large [rad/s]
        that has kept its sign for at least this long [s]. Driving, a lasting residual is as
        likely the body's own yaw that the held-slip map lacks as a bias: in turns it is
        0.1–0.4 °/s, in a slide it reaches several °/s but changes sign within a tenth of a
        second; a bias fault of a degree per second or more keeps its sign (docs/design.md
        §9.4).
    imprint_start_skip_m
        Images of track laid within this distance after a wheel started from rest are not used:
        the start's slip transient (a few relaxation lengths, ≈ 14 mm each for the test bed's
        wheel) is long over when the image comes.
    imu_samples_per_update
        IMU samples gathered into one stacked update when nothing else arrives with them
        (the filter still predicts at every sample; a sample waits at most this many IMU
        periods, and its residual is taken against the prediction at its own time).
    use_imprint, use_inversion
        Switches for ablations.
    visual_odometry_scale_std
        Std of the visual odometry's scale error e_vo [-]: the sensor measures
        (1 + e_vo)(v_x, v_y), e_vo a constant that the filter carries in its covariance but
        never estimates (a consider state, docs/design.md §9.6).
    min_wheel_speed_mps
        Below this circumferential speed a wheel's slip is undefined (reported invalid).
    standstill_std_mps
        While every wheel is commanded and estimated at rest, a zero-twist pseudo-measurement
        with this std (yaw rate: divided by the half wheelbase) holds the rover still and
        calibrates the gyro bias.
    valid_slip_std, valid_angle_std_rad
        A wheel's slip is reported valid while its standard deviations stay below these.
    perturbation
        How whoever builds the filter's rover and soil model from the simulator's should
        perturb it (experiments do; the filter itself takes the models it is given).
    """

    twist_walk_mps_per_sqrt_s: float = 0.004
    lateral_walk_mps_per_sqrt_s: float | None = None
    yaw_rate_walk_radps_per_sqrt_s: float = 0.01
    pose_walk_m_per_sqrt_s: float = 2e-4
    heading_walk_rad_per_sqrt_s: float = 2e-4
    attitude_walk_rad_per_sqrt_s: float = math.radians(0.1)
    gyro_bias_walk_radps_per_sqrt_s: float = 2e-5
    inversion_bias_walk_per_sqrt_s: float = 0.005
    steer_walk_rad_per_sqrt_s: float = 0.2
    wheel_rate_walk_radps_per_sqrt_s: float = 0.5
    gyro_bias_std_radps: float = math.radians(0.05)
    attitude_std_rad: float = math.radians(10.0)
    inversion_bias_std: float = 0.1
    wheel_rate_std_radps: float = 0.02
    wheel_tau_s: float = 0.1
    steer_tau_s: float = 0.0
    motor_stall_torque_Nm: float = 1.5
    motor_no_load_radps: float = 3.0
    start_slip_std: float = 0.09
    start_angle_std_rad: float = math.radians(3.1)
    start_slip: float = 0.15
    combined_slip: bool = True
    bulldozing: bool = True
    max_predict_dt_s: float = 0.02
    accel_model_std_mps2: float = 0.05
    inversion_rate_hz: float = 2.0
    inversion_load_std_N: float = 1.5
    inversion_model_std: float = 0.03
    soil_patch_slip_std: float = 0.06
    soil_patch_in_strength: bool = False
    soil_patch_strength_std: float = 0.1
    steer_zero_std_rad: float = math.radians(2.0)
    steer_zero_walk_rad_per_sqrt_s: float = 1e-4
    soil_patch_length_m: float = 0.15
    imprint_slip_std: float = 0.005
    imprint_angle_std_rad: float = math.radians(0.3)
    slip_drift_per_sqrt_s: float = 0.005
    slip_angle_drift_rad_per_sqrt_s: float = math.radians(0.2)
    slip_rate_tau_s: float = 10.0
    slip_rate_std_per_s: float = 0.01
    slip_angle_rate_std_radps: float = math.radians(0.3)
    slip_rate_walk_per_s_sqrt_s: float = 0.005
    slip_angle_rate_walk_radps_per_sqrt_s: float = math.radians(0.15)
    gate_probability: float = 0.99
    gate_lockout_count: int = 4
    bias_watch_tau_s: float = 1.0
    bias_watch_threshold: float = 5.0
    bias_watch_driving_min_radps: float = math.radians(1.0)
    bias_watch_driving_persist_s: float = 0.1
    imu_samples_per_update: int = 2
    imprint_start_skip_m: float = 0.05
    use_imprint: bool = True
    use_inversion: bool = True
    visual_odometry_scale_std: float = 0.01
    min_wheel_speed_mps: float = 1e-3
    standstill_std_mps: float = 1e-4
    valid_slip_std: float = 0.1
    valid_angle_std_rad: float = math.radians(10.0)
    perturbation: ModelPerturbation = field(default_factory=ModelPerturbation)

    def __post_init__(self) -> None:
        o = "EkfConfig"
        if not isinstance(self.perturbation, ModelPerturbation):
            raise ConfigError(f"{o}.perturbation = {self.perturbation!r} must be a "
                              "ModelPerturbation")
        for f in dataclasses.fields(self):
            if f.name == "perturbation" or (f.name == "lateral_walk_mps_per_sqrt_s"
                                            and getattr(self, f.name) is None):
                continue
            v = getattr(self, f.name)
            if f.name in _SWITCHES:
                if not isinstance(v, bool):
                    raise ConfigError(f"{o}.{f.name} = {v!r} must be true or false")
                continue
            # A bool or a string is no number here, whatever float() makes of it (False would
            # be a zero step and a prediction that never ends).
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.number)):
                raise ConfigError(f"{o}.{f.name} = {v!r} is not a number")
            if f.name in ("imu_samples_per_update", "gate_lockout_count"):
                v = check_int(o, f.name, v, 1, 1000)
            elif f.name == "gate_probability":
                v = check_range(o, f.name, v, 0.5, 1.0, hi_open=True)
            elif f.name == "start_slip":
                v = check_range(o, f.name, v, -0.9, 0.9)
            elif f.name in ("wheel_tau_s", "max_predict_dt_s", "inversion_rate_hz",
                            "inversion_load_std_N", "motor_no_load_radps",
                            "slip_rate_tau_s", "standstill_std_mps", "bias_watch_tau_s",
                            "soil_patch_length_m",
                            "bias_watch_threshold",
                            "min_wheel_speed_mps", "valid_slip_std", "valid_angle_std_rad"):
                v = check_range(o, f.name, v, 0.0, 1e6, lo_open=True)
            else:
                v = check_range(o, f.name, v, 0.0, 1e6)
            object.__setattr__(self, f.name, v)


__all__ = ["EkfConfig", "ModelPerturbation"]
