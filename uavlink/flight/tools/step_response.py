"""The velocity step response of a vehicle profile, flown through MAVLink with no socket.

One autopilot_sim vehicle (its configuration from a mission) is armed, takes off and enters offboard
through its own message handling, as a client would make it; then a velocity setpoint steps from 0 to
``step_m_s`` north and the true velocity is sampled every physics tick. The rise time is the time
from the step to the first sample at or above ``fraction`` of the step.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

MAV = mavlink
VEL_MASK = 0x9C7


class _Client:
    """A minimal companion: encodes messages into the vehicle and steps its clock."""

    def __init__(self, vehicle: Any) -> None:
        self.v = vehicle
        self.enc = mavlink.MAVLink(None, 245, 190)
        self.t = 0.0
        self.dt = 1.0 / vehicle.config.physics_rate_hz

    def send(self, msg: Any) -> None:
        self.v.receive_bytes(msg.pack(self.enc), self.t)
        self.v.take_output()

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.enc.command_long_encode(self.v.sysid, 1, cmd, 0, *p))

    def setpoint(self, vn: float) -> None:
        self.send(
            self.enc.set_position_target_local_ned_encode(
                int(self.t * 1000), self.v.sysid, 1, MAV.MAV_FRAME_LOCAL_NED, VEL_MASK, 0, 0, 0, vn, 0, 0, 0, 0, 0, 0, 0
            )
        )

    def run(self, seconds: float, vn: float | None = None, each: Any = None) -> None:
        for _ in range(int(round(seconds / self.dt))):
            self.t = round(self.t + self.dt, 9)
            if vn is not None and round(self.t / self.dt) % 5 == 0:  # a 20 Hz setpoint stream
                self.setpoint(vn)
            self.v.tick(self.t)
            self.v.take_output()
            if each is not None:
                each(self)


def step_response(config: Any, step_m_s: float = 5.0, seconds: float = 4.0, fraction: float = 0.9) -> dict[str, Any]:
    """Fly the step; returns the rise time [s] (None if never reached), the overshoot [m/s] and the curve."""
    from autopilot_sim import Vehicle

    c = _Client(Vehicle(0, config))
    c.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    c.command(MAV.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
    c.run(1.0 + config.mis_takeoff_alt_m / config.takeoff_speed_m_s * 2.0)
    c.setpoint(0.0)
    c.command(MAV.MAV_CMD_DO_SET_MODE, 129, 6, 0)  # PX4 OFFBOARD after a second of setpoints
    c.run(1.5, vn=0.0)
    if c.v.mode_name != "OFFBOARD":
        raise RuntimeError(f"step response: the vehicle did not enter OFFBOARD (mode {c.v.mode_name})")
    curve: list[tuple[float, float]] = []
    t0 = c.t
    c.setpoint(step_m_s)
    c.run(seconds, vn=step_m_s, each=lambda cl: curve.append((round(cl.t - t0, 6), cl.v.vel_ned_m_s[0])))
    rise = next((t for t, v in curve if v >= fraction * step_m_s), None)
    return {
        "step_m_s": step_m_s,
        "rise_time_s": rise,
        "fraction": fraction,
        "overshoot_m_s": max(0.0, max(v for _, v in curve) - step_m_s),
        "curve": curve,
    }
