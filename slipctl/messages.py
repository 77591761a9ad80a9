"""Sensor messages: the contract between whatever produces sensor data and the estimators.

The simulator (:mod:`sim`) produces these, rover software builds them from its own drivers, and
the estimators (:mod:`estimation`) consume them; neither side imports the other. A message is
plain data with a time stamp and carries no truth.

- :class:`Measurement` — one sample of a vector sensor: gyro, accelerometer, wheel encoders,
  steering encoders, motor torque, pose fix, visual odometry (names and sizes in
  :data:`SENSOR_DIMS`).
- :class:`ImageFrame` — one image of the imprint camera behind a wheel.

Units and frames (docs/design.md §3): SI units, radians; body x forward, y left, z along the
surface normal; wheel arrays in the order 1 front-left, 2 rear-left, 3 rear-right,
4 front-right.

=====================  ====  ==========================================================
sensor                 size  value
=====================  ====  ==========================================================
``gyro``               3     body angular rate (ω_x, ω_y, ω_z) [rad/s]
``accel``              3     specific force f = a − g in the body frame [m/s²]
``wheel_encoders``     4     wheel rates ω_i [rad/s]
``steering_encoders``  4     steering angles δ_i [rad]
``motor_torque``       4     wheel torques T_i from motor current [N·m]
``pose_fix``           3     external pose (x [m], y [m], yaw [rad]) of the CG
``visual_odometry``    2     ground velocity of the CG in the body frame (v_x, v_y) [m/s]
=====================  ====  ==========================================================

Constructors convert and freeze arrays but do not judge values: a message with NaN or the wrong
length is legal data, and it is the estimator's job to reject (and count) it inside its loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from slipctl.errors import ShapeError
from slipctl.imprint_camera import ImprintCamera

GYRO = "gyro"
ACCEL = "accel"
WHEEL_ENCODERS = "wheel_encoders"
STEERING_ENCODERS = "steering_encoders"
MOTOR_TORQUE = "motor_torque"
POSE_FIX = "pose_fix"
VISUAL_ODOMETRY = "visual_odometry"
#: Sensor name of the imprint camera (its messages are :class:`ImageFrame`).
IMPRINT = "imprint"

#: Names of the built-in vector sensors and the size of their measurement vectors.
SENSOR_DIMS: dict[str, int] = {GYRO: 3, ACCEL: 3, WHEEL_ENCODERS: 4, STEERING_ENCODERS: 4,
                               MOTOR_TORQUE: 4, POSE_FIX: 3, VISUAL_ODOMETRY: 2}
SENSOR_NAMES: tuple[str, ...] = tuple(SENSOR_DIMS)


def frozen_array(x: Any) -> np.ndarray:
    """``x`` as a read-only float array; read-only float arrays pass through without a copy."""
    if isinstance(x, np.ndarray) and x.dtype == np.float64 and not x.flags.writeable:
        return x
    a = np.array(x, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, slots=True)
class Measurement:
    """One sample of one vector sensor.

    Parameters
    ----------
    sensor
        Sensor name (see :data:`SENSOR_NAMES`).
    t_s
        Time the sample was taken [s].
    value
        Measured values (read-only array), in the sensor's units (module table).
    std
        Standard deviation of the sensor's white noise, same shape as ``value`` (a scalar is
        broadcast); biases are not included.

    Raises
    ------
    ShapeError
        If ``std`` is neither a scalar nor of a shape that broadcasts to ``value``'s (a caller
        error, docs/design.md §3.5; a ``value`` of the wrong length for its sensor is data
        for the estimator to reject).
    """

    sensor: str
    t_s: float
    value: np.ndarray
    std: np.ndarray

    def __post_init__(self) -> None:
        v = frozen_array(self.value)
        s = frozen_array(self.std)
        if s.shape != v.shape:
            try:
                b = np.broadcast_to(s, v.shape)
            except ValueError:
                raise ShapeError(f"Measurement.std of shape {s.shape} does not match value of "
                                 f"shape {v.shape}") from None
            s = frozen_array(b)
        object.__setattr__(self, "value", v)
        object.__setattr__(self, "std", s)
        object.__setattr__(self, "t_s", float(self.t_s))

    def __eq__(self, other: object) -> bool:
        # The generated __eq__ would compare arrays with ==, whose truth value is ambiguous.
        if not isinstance(other, Measurement):
            return NotImplemented
        return (self.sensor == other.sensor and self.t_s == other.t_s
                and np.array_equal(self.value, other.value, equal_nan=True)
                and np.array_equal(self.std, other.std, equal_nan=True))


def trusted_measurement(sensor: str, t_s: float, value: np.ndarray,
                        std: np.ndarray) -> Measurement:
    """A Measurement from already read-only float arrays of one shape, skipping the checks.

    For producers in a hot loop (the simulator's sensors) that build the arrays themselves.
    """
    m = object.__new__(Measurement)
    object.__setattr__(m, "sensor", sensor)
    object.__setattr__(m, "t_s", t_s)
    object.__setattr__(m, "value", value)
    object.__setattr__(m, "std", std)
    return m


@dataclass(frozen=True, slots=True, eq=False)
class ImageFrame:
    """One image of the imprint camera looking at the track behind a wheel.

    Parameters
    ----------
    t_s
        Time the image was taken [s].
    wheel_index
        Index of the imaged wheel, 0-based in the wheel order (1 front-left → 0).
    image
        Gray image, uint8, shape ``camera.image_size``.
    camera
        The camera model (scale and view homography) the image was taken with.
    """

    t_s: float
    wheel_index: int
    image: np.ndarray
    camera: ImprintCamera

    @property
    def sensor(self) -> str:
        """Always :data:`IMPRINT`, so message streams can be dispatched on ``sensor``."""
        return IMPRINT


#: Anything an estimator may receive.
Message = Measurement | ImageFrame

__all__ = ["GYRO", "ACCEL", "WHEEL_ENCODERS", "STEERING_ENCODERS", "MOTOR_TORQUE", "POSE_FIX",
           "VISUAL_ODOMETRY",
           "IMPRINT", "SENSOR_DIMS", "SENSOR_NAMES", "Measurement", "ImageFrame", "Message",
           "frozen_array", "trusted_measurement"]
