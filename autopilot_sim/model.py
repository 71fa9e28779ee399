"""3-D point-mass vehicle model with first-order velocity tracking.

Frame: local NED, origin at home, metres; ``z`` is down, so altitude above
home is ``-z`` and the ground is ``z = 0``.

One step (dt seconds, nothing else; no clock, no I/O, deterministic)::

    a_des = (v_cmd - v) / tau_v + a_ff       first-order velocity tracking (+ acceleration feedforward)
    a     = clip_norm(a_des, accel_max)      acceleration limit (3-D norm)
    v    += a dt; clip_norm(v_xy, v_max); clip(v_z, -v_up, +v_down)
    p    += v dt
    ground contact: z >= 0 -> z = 0, and no downward or (while landed)
    horizontal motion

:func:`step_accel` is the same step for an acceleration chosen elsewhere (the px4 profile's
velocity loop, :mod:`autopilot_sim.velocity_loop`): speed limits, ground contact, integration.

Controllers that produce ``v_cmd`` (position hold, takeoff and land
profiles) are helper functions here too, so the state machine only picks
a target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["PointMassState", "ModelLimits", "step", "step_accel", "position_velocity_cmd", "wrap_pi"]


class PointMassState:
    """Mutable state of one vehicle, stepped in place by :func:`step`."""

    __slots__ = (
        "n_m",
        "e_m",
        "d_m",
        "vn_m_s",
        "ve_m_s",
        "vd_m_s",
        "an_m_s2",
        "ae_m_s2",
        "ad_m_s2",
        "yaw_rad",
        "yaw_rate_rad_s",
        "on_ground",
    )

    def __init__(self) -> None:
        self.n_m = 0.0
        self.e_m = 0.0
        self.d_m = 0.0
        self.vn_m_s = 0.0
        self.ve_m_s = 0.0
        self.vd_m_s = 0.0
        self.an_m_s2 = 0.0
        self.ae_m_s2 = 0.0
        self.ad_m_s2 = 0.0
        self.yaw_rad = 0.0
        self.yaw_rate_rad_s = 0.0
        self.on_ground = True

    @property
    def pos_ned_m(self):
        return (self.n_m, self.e_m, self.d_m)

    @property
    def vel_ned_m_s(self):
        return (self.vn_m_s, self.ve_m_s, self.vd_m_s)


@dataclass(frozen=True)
class ModelLimits:
    tau_v_s: float
    accel_max_m_s2: float
    v_max_m_s: float
    v_max_up_m_s: float
    v_max_down_m_s: float
    yaw_rate_max_rad_s: float


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def step(
    s: PointMassState,
    vn_cmd: float,
    ve_cmd: float,
    vd_cmd: float,
    yaw_cmd_rad: float,
    lim: ModelLimits,
    dt: float,
    motors_on: bool = True,
    ff: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> PointMassState:
    """Advance ``s`` by ``dt`` seconds towards the commanded NED velocity; returns ``s``.

    ``yaw_cmd_rad`` may be NaN (keep yaw). ``ff`` is the setpoint's acceleration
    feedforward (NED). With ``motors_on`` False the vehicle falls (accel_max
    downwards) until ground contact.
    """
    if not motors_on:
        if s.on_ground:
            vn_cmd = ve_cmd = vd_cmd = 0.0
        else:
            vn_cmd, ve_cmd, vd_cmd = s.vn_m_s, s.ve_m_s, 1e3
        yaw_cmd_rad = math.nan
        ff = (0.0, 0.0, 0.0)
    an, ae, ad = _limited_accel(s, vn_cmd, ve_cmd, vd_cmd, lim, ff)
    vn, ve, vd = _next_velocity(s, an, ae, ad, vn_cmd, ve_cmd, vd_cmd, lim, dt, motors_on)
    _integrate(s, vn, ve, vd, dt)
    _track_yaw(s, yaw_cmd_rad, lim, dt)
    return s


def step_accel(
    s: PointMassState, an: float, ae: float, ad: float, yaw_cmd_rad: float, lim: ModelLimits, dt: float
) -> PointMassState:
    """Advance ``s`` by ``dt`` seconds under the NED acceleration (an, ae, ad), motors on: the speed
    limits, ground contact and yaw tracking of :func:`step`, no first-order tracking; returns ``s``."""
    vn, ve, vd = s.vn_m_s + an * dt, s.ve_m_s + ae * dt, s.vd_m_s + ad * dt
    vn, ve, vd = _speed_limits(s, vn, ve, vd, lim, True)
    _integrate(s, vn, ve, vd, dt)
    _track_yaw(s, yaw_cmd_rad, lim, dt)
    return s


def _limited_accel(
    s: PointMassState,
    vn_cmd: float,
    ve_cmd: float,
    vd_cmd: float,
    lim: ModelLimits,
    ff: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[float, float, float]:
    """First-order velocity tracking plus the feedforward, the 3-D acceleration norm clipped to accel_max."""
    inv_tau = 1.0 / lim.tau_v_s
    an = (vn_cmd - s.vn_m_s) * inv_tau
    ae = (ve_cmd - s.ve_m_s) * inv_tau
    ad = (vd_cmd - s.vd_m_s) * inv_tau
    if ff[0] or ff[1] or ff[2]:  # (a zero feedforward leaves the ideal model's numbers as they were)
        an, ae, ad = an + ff[0], ae + ff[1], ad + ff[2]
    a2 = an * an + ae * ae + ad * ad
    amax = lim.accel_max_m_s2
    if a2 > amax * amax:
        k = amax / math.sqrt(a2)
        an *= k
        ae *= k
        ad *= k
    return an, ae, ad


def _next_velocity(
    s: PointMassState,
    an: float,
    ae: float,
    ad: float,
    vn_cmd: float,
    ve_cmd: float,
    vd_cmd: float,
    lim: ModelLimits,
    dt: float,
    motors_on: bool,
) -> tuple[float, float, float]:
    """The velocity after ``dt``: no overshoot of the command, speed limits, a landed vehicle held still."""
    # Do not overshoot the command within one step.
    vn = s.vn_m_s + an * dt
    ve = s.ve_m_s + ae * dt
    vd = s.vd_m_s + ad * dt
    if (vn - vn_cmd) * (s.vn_m_s - vn_cmd) < 0:
        vn = vn_cmd
    if (ve - ve_cmd) * (s.ve_m_s - ve_cmd) < 0:
        ve = ve_cmd
    if (vd - vd_cmd) * (s.vd_m_s - vd_cmd) < 0:
        vd = vd_cmd
    return _speed_limits(s, vn, ve, vd, lim, motors_on)


def _speed_limits(
    s: PointMassState, vn: float, ve: float, vd: float, lim: ModelLimits, motors_on: bool
) -> tuple[float, float, float]:
    """The horizontal and vertical speed limits; a landed vehicle moves only when it climbs."""
    h2 = vn * vn + ve * ve
    vmax = lim.v_max_m_s
    if h2 > vmax * vmax:
        k = vmax / math.sqrt(h2)
        vn *= k
        ve *= k
    if motors_on:
        if vd < -lim.v_max_up_m_s:
            vd = -lim.v_max_up_m_s
        elif vd > lim.v_max_down_m_s:
            vd = lim.v_max_down_m_s
    # Ground: a landed vehicle moves only when it climbs.
    if s.on_ground and vd >= 0.0:
        vn = ve = vd = 0.0
    return vn, ve, vd


def _integrate(s: PointMassState, vn: float, ve: float, vd: float, dt: float) -> None:
    """Store the new velocity (and the acceleration it implies) and move; ground contact at z = 0."""
    s.an_m_s2 = (vn - s.vn_m_s) / dt
    s.ae_m_s2 = (ve - s.ve_m_s) / dt
    s.ad_m_s2 = (vd - s.vd_m_s) / dt
    s.vn_m_s, s.ve_m_s, s.vd_m_s = vn, ve, vd
    s.n_m += vn * dt
    s.e_m += ve * dt
    d = s.d_m + vd * dt
    if d >= 0.0:
        d = 0.0
        if s.vd_m_s > 0.0:
            s.vd_m_s = 0.0
        s.on_ground = True
    else:
        s.on_ground = False
    s.d_m = d


def _track_yaw(s: PointMassState, yaw_cmd_rad: float, lim: ModelLimits, dt: float) -> None:
    """Yaw: rate-limited tracking of the command; NaN keeps the heading."""
    if yaw_cmd_rad == yaw_cmd_rad:  # not NaN
        err = wrap_pi(yaw_cmd_rad - s.yaw_rad)
        rmax = lim.yaw_rate_max_rad_s * dt
        if err > rmax:
            err = rmax
        elif err < -rmax:
            err = -rmax
        s.yaw_rate_rad_s = err / dt
        s.yaw_rad = wrap_pi(s.yaw_rad + err)
    else:
        s.yaw_rate_rad_s = 0.0


def position_velocity_cmd(
    s: PointMassState,
    n_sp: float,
    e_sp: float,
    d_sp: float,
    gain_1_s: float,
    accel_brake_m_s2: float,
    v_xy_max: float,
    v_up_max: float,
    v_down_max: float,
    ff_n: float = 0.0,
    ff_e: float = 0.0,
    ff_d: float = 0.0,
):
    """Velocity command that drives ``s`` to a position: P control with a braking-distance limit."""
    en = n_sp - s.n_m
    ee = e_sp - s.e_m
    ed = d_sp - s.d_m
    dist_xy = math.hypot(en, ee)
    if dist_xy > 1e-9:
        sp = min(gain_1_s * dist_xy, math.sqrt(2.0 * accel_brake_m_s2 * dist_xy), v_xy_max)
        vn = en / dist_xy * sp + ff_n
        ve = ee / dist_xy * sp + ff_e
    else:
        vn, ve = ff_n, ff_e
    vd = gain_1_s * ed + ff_d
    if vd < -v_up_max:
        vd = -v_up_max
    elif vd > v_down_max:
        vd = v_down_max
    return vn, ve, vd
