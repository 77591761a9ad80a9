"""A rover's control loop with slipctl, without the simulator and without ROS.

The rover software owns the loop: every 0.1 s it hands the estimator what its sensors
delivered since the last tick (here: fixes of an overhead camera, made by hand), and every
0.5 s it asks the controller for a command, which it would send to its motor drivers.

The hardware is played by a few lines (``StandInRover``): each wheel turns as commanded,
slips by 15 % and slides 8° to its right (downhill, as the test bed of [I] does on a 10° side
slope), and the body moves with the least-squares twist of the four wheels (the shared
kinematics of docs/design.md §7). Its camera reports the pose; at t = 1.3 s it delivers a
broken fix (NaN), which the estimator rejects and counts.

Run it from the repository: ``python examples/rover_loop.py``. docs/integration.md shows its
output.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from estimation.mocap import MocapConfig, MocapEstimator
from slipctl import PaperGains, RoverParams, VehicleState, WheelCommand
from slipctl.controllers import SlipCompensationController
from slipctl.kinematics import (
    rover_wheel_offsets,
    twist_from_wheel_velocities,
    wheel_velocities_from_slips,
)
from slipctl.messages import POSE_FIX, Measurement
from slipctl.path import StraightPath

ESTIMATOR_PERIOD_S = 0.1   # the loop's tick
CONTROL_PERIOD_S = 0.5     # the paper's control period: every 5th tick
CAMERA_STD = (0.001, 0.001, math.radians(0.1))  # fix noise the camera reports: x, y [m], yaw


class StandInRover:
    """Stands in for the hardware: moves under a command with a fixed slip, reports its pose."""

    def __init__(self, rover: RoverParams) -> None:
        self.offsets, self.r_s = rover_wheel_offsets(rover), rover.wheel.shearing_radius_m
        self.x = self.y = self.yaw = 0.0

    def move(self, command: WheelCommand, dt_s: float) -> None:
        vbx, vby = wheel_velocities_from_slips(command.omega_radps, np.full(4, 0.15),
                                               np.full(4, math.radians(-8.0)),
                                               command.steer_rad, self.r_s)
        vx, vy, w, _ = twist_from_wheel_velocities(vbx, vby, self.offsets)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        self.x += (c * vx - s * vy) * dt_s
        self.y += (s * vx + c * vy) * dt_s
        self.yaw += w * dt_s

    def camera_fix(self, t_s: float) -> Measurement:
        x = math.nan if abs(t_s - 1.3) < 1e-9 else self.x  # a frame decoded as garbage
        return Measurement(POSE_FIX, t_s, [x, self.y, self.yaw], CAMERA_STD)


def main() -> int:
    rover = RoverParams.ishigami_testbed()
    path = StraightPath(start_xy_m=(0.0, 0.0), heading_rad=0.0, length_m=1.07)
    estimator = MocapEstimator(rover, MocapConfig(position_noise_std_m=CAMERA_STD[0],
                                                  yaw_noise_std_rad=CAMERA_STD[2]))
    controller = SlipCompensationController(rover, PaperGains.table1())
    hardware = StandInRover(rover)

    # The rover starts at rest on the path's start, its pose surveyed to 5 mm and 0.5°.
    estimator.reset(VehicleState(0.0, 0.0, 0.0), t_s=0.0)
    command = WheelCommand.stop()
    every = round(CONTROL_PERIOD_S / ESTIMATOR_PERIOD_S)
    est_us, ctl_us = [], []
    print(" t [s] |  x [m]   y [m]  vy [m/s] beta0 [deg] | steer 1..4 [deg]        "
          "| omega 1..4 [rad/s]   | status")
    for k in range(0, 81):
        t = k * ESTIMATOR_PERIOD_S
        if k > 0:
            hardware.move(command, ESTIMATOR_PERIOD_S)  # the last 0.1 s of driving
        inbox = [hardware.camera_fix(t)] if k > 0 else []  # first frame at 0.1 s
        t0 = time.perf_counter()
        state, slip = estimator.step(inbox, command, t)
        est_us.append(1e6 * (time.perf_counter() - t0))
        if k % every:
            continue
        t0 = time.perf_counter()
        command, info = controller.step(state, slip, path, t)
        ctl_us.append(1e6 * (time.perf_counter() - t0))
        # Here the rover software sends command.steer_rad / command.omega_radps to its drives.
        steer = " ".join(f"{math.degrees(d):5.1f}" for d in command.steer_rad)
        omega = " ".join(f"{w:4.2f}" for w in command.omega_radps)
        status = info.status + (f" ({slip.reason})" if not slip.valid else "")
        if k % (4 * every):
            continue  # print every 2 s
        print(f"{t:6.1f} | {state.x_m:6.3f} {state.y_m:7.4f} {state.vy_mps:8.4f} "
              f"{math.degrees(slip.vehicle_slip_angle_rad):9.2f}   | {steer} | {omega} | {status}")
    print(f"rejected fixes: {estimator.rejected}")
    est_us.sort()
    ctl_us.sort()
    print(f"timing on this machine: estimator step median {est_us[len(est_us) // 2]:.0f} us, "
          f"controller step median {ctl_us[len(ctl_us) // 2]:.0f} us", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
