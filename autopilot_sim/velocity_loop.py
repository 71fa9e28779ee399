"""PX4's offboard velocity control as pure functions: a velocity setpoint (plus the acceleration
feedforward) and the estimated state -> the acceleration the vehicle flies (profile ``px4``).

Per axis group (horizontal 2-D norm, vertical)::

    a_ff' = a_ff + I - D a_prev                  integral and derivative terms, as feedforward
    a_xy  = clip_norm(P_xy (v_sp - v) + a_ff', a_xy_max)   uavlink.world.dynamics.response_accel
    a_z   = clip(P_z (v_sp - v) + a_ff', -a_up_max, a_down_max)
    I    += I_gain (v_sp - v) dt                 frozen while the output saturates (anti-windup)

A setpoint with a position goes through PX4's position loop first
(PositionControl::_positionControl, :func:`position_loop_velocity`)::

    v_p   = (MPC_XY_P, MPC_XY_P, MPC_Z_P) * (p_sp - p)      p: the estimate
    v_sp  = constrain_xy(v_p, v_ff, v_xy_max), clip(v_p,z + v_ff,z, -v_up, v_down)

``constrain_xy`` (ControlMath::constrainXY) keeps the position part and adds as much of the
feedforward as the horizontal limit leaves, along its direction.

Under a profile with a kinematic shaper (``ardupilot``) the horizontal command and feedforward first
pass :func:`shape_vel_accel` (ArduPilot's ``shape_vel_accel_xy``): the loop flies the shaped velocity
with the shaped acceleration as feedforward.

``a_prev`` is the acceleration of the previous physics tick: PX4's D term acts on the derivative
of the filtered velocity estimate, which at 100 Hz is that. The gains and limits are
:class:`autopilot_sim.profiles.VelocityLoop`.
"""

from __future__ import annotations

import math

import numpy as np

from uavlink.world import dynamics

from .profiles import VelocityLoop

__all__ = ["LoopState", "loop_accel", "shape_vel_accel", "sqrt_controller", "position_loop_velocity", "constrain_xy"]


class LoopState:
    """The integrators and the previous acceleration of one vehicle (NED)."""

    __slots__ = ("int_n", "int_e", "int_d", "acc_n", "acc_e", "acc_d", "shaped_v", "shaped_a")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.int_n = self.int_e = self.int_d = 0.0
        self.acc_n = self.acc_e = self.acc_d = 0.0
        self.shaped_v = (0.0, 0.0)  # the shaper's horizontal velocity and acceleration (NE)
        self.shaped_a = (0.0, 0.0)


def sqrt_controller(error: float, p: float, second_ord_lim: float) -> float:
    """ArduPilot's sqrt_controller: ``p * error`` near zero, and beyond ``second_ord_lim / p^2`` the
    output that stops the error at the rate limit ``second_ord_lim`` (sqrt of twice limit times error)."""
    linear = second_ord_lim / (p * p)
    if abs(error) <= linear:
        return p * error
    return math.copysign(math.sqrt(2.0 * second_ord_lim * (abs(error) - 0.5 * linear)), error)


def shape_vel_accel(
    v: tuple[float, float],
    a: tuple[float, float],
    v_target: tuple[float, float],
    a_target: tuple[float, float],
    accel_max: float,
    jerk_max: float,
    dt: float,
) -> tuple[tuple[float, float], tuple[float, float]]:
    """One tick of a jerk-limited kinematic shaper (ArduPilot's shape_vel_accel_xy) from the shaped
    velocity ``v`` and acceleration ``a`` toward ``v_target`` with the feedforward ``a_target``:
    the acceleration wanted is the feedforward plus a sqrt controller on the velocity error (gain
    jerk / accel, so the error closes without overshoot), its norm at most ``accel_max``; the
    acceleration moves toward it by at most ``jerk_max * dt``. Returns the new (v, a)."""
    en, ee = v_target[0] - v[0], v_target[1] - v[1]
    err = math.hypot(en, ee)
    want_n, want_e = a_target
    if err > 0.0:
        corr = sqrt_controller(err, jerk_max / accel_max, jerk_max) / err
        want_n, want_e = want_n + corr * en, want_e + corr * ee
    norm = math.hypot(want_n, want_e)
    if norm > accel_max:
        want_n, want_e = want_n * accel_max / norm, want_e * accel_max / norm
    dn, de = want_n - a[0], want_e - a[1]
    step = math.hypot(dn, de)
    if step > jerk_max * dt:
        dn, de = dn * jerk_max * dt / step, de * jerk_max * dt / step
    an, ae = a[0] + dn, a[1] + de
    return (v[0] + an * dt, v[1] + ae * dt), (an, ae)


def loop_accel(
    st: LoopState,
    vel: tuple[float, float, float],
    cmd: tuple[float, float, float],
    ff: tuple[float, float, float],
    g: VelocityLoop,
    dt: float,
) -> tuple[float, float, float]:
    """The NED acceleration for the estimated velocity ``vel``, the command ``cmd`` and the feedforward
    ``ff``; updates the integrators and the stored acceleration in ``st``. With a shaper in ``g``
    the horizontal command and feedforward are shaped first (:func:`shape_vel_accel`)."""
    if g.shape_accel_xy_m_s2 is not None and g.shape_jerk_xy_m_s3 is not None:
        st.shaped_v, st.shaped_a = shape_vel_accel(
            st.shaped_v, st.shaped_a, (cmd[0], cmd[1]), (ff[0], ff[1]), g.shape_accel_xy_m_s2, g.shape_jerk_xy_m_s3, dt
        )
        cmd = (st.shaped_v[0], st.shaped_v[1], cmd[2])
        ff = (st.shaped_a[0], st.shaped_a[1], ff[2])
    en, ee, ed = cmd[0] - vel[0], cmd[1] - vel[1], cmd[2] - vel[2]
    ff_xy = np.array(
        [ff[0] + st.int_n - g.d_xy * st.acc_n, ff[1] + st.int_e - g.d_xy * st.acc_e],
        np.float64,
    )
    a_xy = dynamics.response_accel(  # the env's response function (one code path)
        np.array(vel[:2], np.float64), np.array(cmd[:2], np.float64), ff_xy, g.p_xy, g.accel_xy_max_m_s2
    )
    an, ae = float(a_xy[0]), float(a_xy[1])
    raw_d = g.p_z * ed + ff[2] + st.int_d - g.d_z * st.acc_d
    ad = min(max(raw_d, -g.accel_up_max_m_s2), g.accel_down_max_m_s2)
    # anti-windup: the integrators move only while their axis group is not saturated
    if an * an + ae * ae < g.accel_xy_max_m_s2 * g.accel_xy_max_m_s2 * (1.0 - 1e-9):
        st.int_n += g.i_xy * en * dt
        st.int_e += g.i_xy * ee * dt
    if ad == raw_d:
        st.int_d += g.i_z * ed * dt
    st.acc_n, st.acc_e, st.acc_d = an, ae, ad
    return an, ae, ad


def constrain_xy(v0: tuple[float, float], v1: tuple[float, float], vmax: float) -> tuple[float, float]:
    """ControlMath::constrainXY: v0 + s v1 with the largest s in [0, 1] whose norm is at most ``vmax``;
    v0 alone scaled to ``vmax`` where it is already beyond it (the position part has priority)."""
    sx, sy = v0[0] + v1[0], v0[1] + v1[1]
    if sx * sx + sy * sy <= vmax * vmax:
        return sx, sy
    n0 = math.hypot(v0[0], v0[1])
    if n0 >= vmax:
        return v0[0] * vmax / n0, v0[1] * vmax / n0
    # |v0 + s v1| = vmax: a s^2 + b s + c = 0 with a > 0, c < 0, so one positive root (s < 1 here)
    a = v1[0] * v1[0] + v1[1] * v1[1]
    b = 2.0 * (v0[0] * v1[0] + v0[1] * v1[1])
    c = n0 * n0 - vmax * vmax
    s = (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    return v0[0] + s * v1[0], v0[1] + s * v1[1]


def position_loop_velocity(
    pos: tuple[float, float, float],
    pos_sp: tuple[float, float, float],
    vel_ff: tuple[float, float, float],
    g: VelocityLoop,
    v_xy_max: float,
    v_up_max: float,
    v_down_max: float,
) -> tuple[float, float, float]:
    """PX4's position P loop (PositionControl::_positionControl): the NED velocity setpoint for the
    estimated position ``pos``, a position setpoint and the velocity feedforward ``vel_ff``."""
    vp = (g.pos_p_xy * (pos_sp[0] - pos[0]), g.pos_p_xy * (pos_sp[1] - pos[1]))
    vn, ve = constrain_xy(vp, (vel_ff[0], vel_ff[1]), v_xy_max)
    vd = g.pos_p_z * (pos_sp[2] - pos[2]) + vel_ff[2]
    return vn, ve, min(max(vd, -v_up_max), v_down_max)
