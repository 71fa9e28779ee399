"""Vehicle profiles: how a simulated vehicle turns a velocity setpoint into motion, and what it reports.

``ideal`` is the first-order point mass of :mod:`autopilot_sim.model` with the configuration's
``tau_v_s`` and ``accel_max_m_s2``, its telemetry the true state: what the flight stack's missions
fly by default, so that a flight tracks the env's point mass.

``px4`` follows PX4's multicopter position controller (mc_pos_control, PositionControl.cpp) in
offboard with PX4's default gains (parameter reference, multicopter_position_control_gain_params):

=====================  =======  ===================================================================
parameter              default  use here
=====================  =======  ===================================================================
MPC_XY_P               0.95     horizontal position P gain [m/s per m] (a setpoint with a position)
MPC_Z_P                1.0      vertical position P gain
MPC_XY_VEL_P_ACC       1.8      horizontal velocity P gain [m/s^2 per m/s] (time constant 0.56 s)
MPC_XY_VEL_I_ACC       0.4      horizontal velocity I gain [m/s^2 per m]
MPC_XY_VEL_D_ACC       0.2      horizontal velocity D gain [m/s^2 per m/s^2], on the measured
                                acceleration (PX4 differentiates the filtered velocity estimate)
MPC_Z_VEL_P_ACC        4.0      vertical velocity P gain
MPC_Z_VEL_I_ACC        2.0      vertical velocity I gain
MPC_Z_VEL_D_ACC        0.0      vertical velocity D gain
MPC_TILTMAX_AIR        45 deg   the horizontal acceleration limit, g tan(45 deg) = 9.81 m/s^2
MPC_THR_HOVER          0.5      with MPC_THR_MAX 1.0 / MPC_THR_MIN 0.12: at most g (1/0.5 - 1) =
                                9.81 m/s^2 up and g (1 - 0.12/0.5) = 7.46 m/s^2 down
=====================  =======  ===================================================================

A SET_POSITION_TARGET_LOCAL_NED with a position (and a velocity, an acceleration) is a trajectory
point: PositionControl::_positionControl adds MPC_XY_P / MPC_Z_P times the position error to the
velocity setpoint (the feedforward), the position part first within the speed limits
(:func:`autopilot_sim.velocity_loop.position_loop_velocity`), and the velocity loop flies the sum.

The acceleration setpoint of a SET_POSITION_TARGET_LOCAL_NED (afx, afy, afz) is added as
feedforward, as PositionControl::_velocityControl adds the PID output to ``_acc_sp``. In offboard
the trajectory setpoint goes to the position controller directly (no flight task): MPC_ACC_HOR,
MPC_ACC_HOR_MAX, MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX and MPC_JERK_MAX shape the trajectory generators
of the position and auto modes and do not limit an offboard velocity setpoint; only the tilt and
thrust limits above do. The proportional part with the feedforward and the norm limit is
``uavlink.world.dynamics.response_accel``, the function the env's optional response steps too.

``ardupilot`` follows ArduCopter's GUIDED velocity control (AC_PosControl): the commanded horizontal
velocity and acceleration pass a jerk-limited kinematic shaper (``shape_vel_accel_xy``,
:func:`autopilot_sim.velocity_loop.shape_vel_accel`) before the same velocity PID, with ArduCopter's
defaults (AC_PosControl's POSCONTROL_* defines; the last two as documented in ArduPilot's parameter
list, not verified here):

=====================  ==========  ================================================================
parameter              default     use here
=====================  ==========  ================================================================
PSC_POSXY_P            1.0         horizontal position P gain
PSC_VELXY_P / _I / _D  2.0/1.0/0.5 horizontal velocity PID
PSC_POSZ_P, PSC_VELZ_P 1.0, 5.0    vertical position and velocity P gains
PSC_JERK_XY            5 m/s^3     the shaper's jerk limit (POSCONTROL_JERK_NE_MSSS)
WPNAV_ACCEL            250 cm/s^2  the shaper's acceleration limit
ANGLE_MAX              30 deg      the PID output limit, g tan(30 deg) = 5.66 m/s^2
=====================  ==========  ================================================================

The D term acts on the measured acceleration as under px4 (ArduPilot differentiates the velocity
error; with the shaped command's acceleration as feedforward the two agree in the steady state).

The estimate (LOCAL_POSITION_NED, GLOBAL_POSITION_INT, GPS_RAW_INT and the controller's feedback) is
EKF2-like: the true state ``latency_s`` ago plus first-order Gauss-Markov errors, seeded per vehicle
(:mod:`autopilot_sim.estimator`), so a lockstep run stays deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["VelocityLoop", "EstimatorNoise", "VehicleProfile", "PROFILES", "PROFILE_NAMES", "profile_named"]

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class VelocityLoop:
    """PX4's velocity PID with acceleration feedforward (gains in acceleration units), and the position
    P loop above it."""

    pos_p_xy: float = 0.95
    pos_p_z: float = 1.0
    p_xy: float = 1.8
    i_xy: float = 0.4
    d_xy: float = 0.2
    p_z: float = 4.0
    i_z: float = 2.0
    d_z: float = 0.0
    accel_xy_max_m_s2: float = GRAVITY_M_S2 * math.tan(math.radians(45.0))
    accel_up_max_m_s2: float = GRAVITY_M_S2 * (1.0 / 0.5 - 1.0)
    accel_down_max_m_s2: float = GRAVITY_M_S2 * (1.0 - 0.12 / 0.5)
    shape_accel_xy_m_s2: float | None = None
    """ArduPilot's kinematic shaper ahead of the PID (:func:`autopilot_sim.velocity_loop.shape_vel_accel`):
    the horizontal acceleration limit of the shaped command; None: no shaping (PX4 in offboard)."""
    shape_jerk_xy_m_s3: float | None = None
    """The shaper's horizontal jerk limit; set together with ``shape_accel_xy_m_s2``."""


@dataclass(frozen=True)
class EstimatorNoise:
    """Errors of the local-position estimate: Gauss-Markov processes (standard deviation, correlation
    time) on position and velocity, and the age of the estimate when it is used and streamed."""

    pos_sigma_m: float = 0.02
    """EKF2 fusing GNSS with the IMU: centimetre-level wander of a smooth estimate (the slow GNSS drift,
    common to a swarm flying in one place, is left out). Small enough that the flight stack's start
    check (0.1 m, 0.1 m/s on the true state) is met while the agents steer by the estimate."""
    pos_corr_s: float = 1.0
    vel_sigma_m_s: float = 0.02
    vel_corr_s: float = 0.5
    latency_s: float = 0.02
    """EKF2's output predictor brings the estimate to the IMU time; what remains is the uORB-to-MAVLink
    path (tens of milliseconds): two physics ticks at 100 Hz."""


@dataclass(frozen=True)
class VehicleProfile:
    name: str
    loop: VelocityLoop | None = None
    """None: the ideal first-order model of autopilot_sim.model."""
    estimator: EstimatorNoise | None = None
    """None: telemetry and control read the true state."""


PROFILES: dict[str, VehicleProfile] = {
    "ideal": VehicleProfile("ideal"),
    "px4": VehicleProfile("px4", VelocityLoop(), EstimatorNoise()),
    "ardupilot": VehicleProfile(
        "ardupilot",
        VelocityLoop(
            pos_p_xy=1.0,  # PSC_POSXY_P
            pos_p_z=1.0,  # PSC_POSZ_P
            p_xy=2.0,  # PSC_VELXY_P
            i_xy=1.0,  # PSC_VELXY_I
            d_xy=0.5,  # PSC_VELXY_D
            p_z=5.0,  # PSC_VELZ_P (the vertical velocity loop is P only; PSC_ACCZ_* sit below it)
            i_z=0.0,
            d_z=0.0,
            accel_xy_max_m_s2=GRAVITY_M_S2 * math.tan(math.radians(30.0)),  # ANGLE_MAX 30 deg
            shape_accel_xy_m_s2=2.5,  # WPNAV_ACCEL 250 cm/s^2
            shape_jerk_xy_m_s3=5.0,  # PSC_JERK_XY
        ),
        EstimatorNoise(),
    ),
}
PROFILE_NAMES = tuple(PROFILES)


def profile_named(name: str) -> VehicleProfile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"vehicle_profile: must be one of {', '.join(PROFILE_NAMES)}, got {name!r}") from None
