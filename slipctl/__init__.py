"""slipctl: slip-compensated path following for planetary rovers on loose-soil slopes.

The core package: parameters, slip definitions, four-wheel kinematics, terramechanics, paths and
controllers. It has no I/O and never imports the simulator, the estimators or the experiments.
"""

from slipctl.errors import ConfigError, ShapeError, SlipctlError
from slipctl.params import PaperGains, RoverParams, SoilParams, WheelParams
from slipctl.types import SlipState, StepInfo, VehicleState, WheelCommand

__version__ = "0.1.0"

__all__ = [
    "ConfigError", "ShapeError", "SlipctlError",
    "PaperGains", "RoverParams", "SoilParams", "WheelParams",
    "SlipState", "StepInfo", "VehicleState", "WheelCommand",
]
