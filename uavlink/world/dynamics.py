"""UAV point-mass dynamics and ground-node random-waypoint mobility (design.md#world).

``velocity_setpoint`` is the one function that turns a force into the next
velocity; the env integrates it and the flight stack sends it as a MAVLink
velocity setpoint, so training and flying cannot drift apart.

``velocity_response`` is the one function that turns a velocity command (and
an acceleration feedforward) into the vehicle's next velocity, a first-order
lag: the env's optional vehicle response (``WorldParams.response_tau_s``) and
the ``px4`` vehicle profile of autopilot_sim both step it, and
``reference_velocity`` is the agent's integrated velocity reference that both
the env option and the flight stack's ``reference`` setpoint rule follow;
``reference_trajectory`` adds the position reference of the ``trajectory``
rule, moved by ``wall_move`` as ``uav_step`` moves the env's point mass.

Vectors have a trailing axis of 2 (x east, y north). Norms are taken as
sqrt(x*x + y*y) on the two components (the same bits as a sum over the
axis, and much cheaper than a reduction over a size-2 axis in torch).
"""

from __future__ import annotations

from typing import Any

from . import gather
from .params import WorldParams
from .xp import backend, clip_min, gt_float, lt_float, numel

_EPS = 1e-9


def _norm(x: Any, y: Any) -> Any:
    return backend(x).sqrt(x * x + y * y)


def norm_xy(v: Any) -> Any:
    """[..., 2] -> [...]: sqrt(x*x + y*y)."""
    if gather.enabled(v, numel(v)):
        return gather.norm_xy(v)
    return _norm(v[..., 0], v[..., 1])


def scale_xy(v: Any, s: Any) -> Any:
    """v [..., 2] times s [...] on both components."""
    if gather.enabled(v, numel(v)):
        return v * gather.repeat_xy(s)
    return v * s[..., None]


def divide_xy(v: Any, s: Any) -> Any:
    """v [..., 2] divided by s [...] on both components."""
    if gather.enabled(v, numel(v)):
        return v / gather.repeat_xy(s)
    return v / s[..., None]


def clip_norm(v: Any, max_norm: float) -> Any:
    """Scale vectors on the last axis down to at most ``max_norm`` (direction kept).

    The scale max / max(|v|, max) is 1.0 exactly below the limit and
    max / |v| above it, with no select.
    """
    if v.shape[-1] == 2:
        return scale_xy(v, max_norm / clip_min(norm_xy(v), max_norm))
    xp = backend(v)
    n = xp.sqrt(xp.sum(v * v, -1)[..., None])
    return v * (max_norm / clip_min(n, max_norm))


def clip_force(force_n: Any, p: WorldParams) -> Any:
    """Clip an action into the box [-F_max, F_max]^2."""
    return backend(force_n).clip(force_n, -p.max_force_n, p.max_force_n)


def velocity_setpoint(vel_m_s: Any, force_n: Any, p: WorldParams) -> Any:
    """v_sp = clip_norm(v + F/m dt, v_max). The force must already be clipped."""
    return clip_norm(vel_m_s + force_n * (p.dt_s / p.uav_mass_kg), p.max_speed_m_s)


def response_accel(vel_m_s: Any, vel_cmd_m_s: Any, accel_ff_m_s2: Any, gain_1_s: Any, accel_max_m_s2: float) -> Any:
    """a = clip_norm(gain (v_cmd - v) + a_ff, a_max): a proportional velocity loop (time constant
    1 / gain) plus the acceleration feedforward, its norm limited (a multicopter's tilt limit).

    Vectors on the last axis (2 or 3 components); ``gain_1_s`` is a number or broadcasts against
    the vectors' leading axes (one gain per episode: ``[B, 1, 1]``)."""
    return clip_norm((vel_cmd_m_s - vel_m_s) * gain_1_s + accel_ff_m_s2, accel_max_m_s2)


def velocity_response(
    vel_m_s: Any, vel_cmd_m_s: Any, accel_ff_m_s2: Any, gain_1_s: Any, accel_max_m_s2: float, dt_s: float
) -> Any:
    """The velocity after ``dt_s`` of :func:`response_accel` (explicit Euler). With zero feedforward and
    no saturation a step of the command is reached as 1 - (1 - gain dt)^n after n steps, the
    discrete form of 1 - exp(-t / tau); a constant feedforward alone changes the velocity by a_ff dt
    per step. A command latency is the caller's (a buffer of past commands)."""
    return vel_m_s + response_accel(vel_m_s, vel_cmd_m_s, accel_ff_m_s2, gain_1_s, accel_max_m_s2) * dt_s


def reference_velocity(vref_m_s: Any, vel_m_s: Any, force_n: Any, p: WorldParams) -> tuple[Any, Any]:
    """The next integrated velocity reference and its feedforward: v_ref <- clip_norm(v_ref + F/m dt,
    v_max), re-based on the measured velocity first where the two differ by more than
    ``p.reference_resync_m_s`` (the vehicle could not follow: a wall, a saturation); the feedforward
    is the reference's own change over the step, (v_ref' - v_ref) / dt, which is F/m below v_max.
    The force must already be clipped.

    Where the vehicle tracks its command exactly (the paper's point mass: v = v_ref) the reference is
    :func:`velocity_setpoint` of the measured velocity."""
    xp = backend(vel_m_s)
    keep = norm_xy(vref_m_s - vel_m_s) <= p.reference_resync_m_s
    base = xp.where(keep[..., None], vref_m_s, vel_m_s)
    ref = velocity_setpoint(base, force_n, p)
    return ref, (ref - base) * (1.0 / p.dt_s)


def wall_move(pos_m: Any, v_m_s: Any, p: WorldParams) -> tuple[Any, Any]:
    """The point mass's move at the velocity ``v_m_s`` for one dt: the position clamped to the area and
    the velocity component into a wall zeroed."""
    xp = backend(pos_m)
    new = pos_m + v_m_s * p.dt_s
    # into a wall: (new < 0 and v < 0) or (new > area and v > 0); the two never both hold.
    into = lt_float(new, 0.0) * lt_float(v_m_s, 0.0) + gt_float(new, p.area_m) * gt_float(v_m_s, 0.0)
    return xp.clip(new, 0.0, p.area_m), v_m_s * (1.0 - into)


def uav_step(pos_m: Any, vel_m_s: Any, force_n: Any, p: WorldParams) -> tuple[Any, Any]:
    """One dt of the point mass; positions are clamped to the area and the
    velocity component into a wall is zeroed."""
    return wall_move(pos_m, velocity_setpoint(vel_m_s, clip_force(force_n, p), p), p)


#: The agent's position reference (setpoint rule 'trajectory') is re-based on the measured position where
#: the two are further apart than this, m: the vehicle could not follow (a wall, a saturation, a gust);
#: the position loop would otherwise fly a long way back at full speed. Several times the px4 profile's
#: tracking error under the velocity-only rules (about 1.4 m RMS), well below the area.
TRAJECTORY_RESYNC_M = 3.0


def reference_trajectory(
    pref_m: Any, vref_m_s: Any, pos_m: Any, vel_m_s: Any, force_n: Any, p: WorldParams
) -> tuple[Any, Any, Any, Any]:
    """The agent's trajectory reference one dt on: the velocity reference of :func:`reference_velocity`
    (re-based on the measured velocity beyond ``p.reference_resync_m_s``) and a position reference moved
    by it through :func:`wall_move`, re-based on the measured position beyond ``TRAJECTORY_RESYNC_M``
    first. Where the reference is not re-based this is exactly :func:`uav_step` of (p_ref, v_ref): the
    env's point mass flown by the agent beside the vehicle. The force must already be clipped.

    Returns (position reference, velocity reference after the walls, velocity setpoint before the
    walls, its feedforward)."""
    xp = backend(pos_m)
    keep = norm_xy(pref_m - pos_m) <= TRAJECTORY_RESYNC_M
    base = xp.where(keep[..., None], pref_m, pos_m)
    ref, accel_ff = reference_velocity(vref_m_s, vel_m_s, force_n, p)
    pos_next, vref_next = wall_move(base, ref, p)
    return pos_next, vref_next, ref, accel_ff


def uav_response_step(
    pos_m: Any, vel_m_s: Any, vref_m_s: Any, force_n: Any, gain_1_s: Any, p: WorldParams
) -> tuple[Any, Any, Any]:
    """One dt of a UAV with a first-order vehicle response (``p.has_response``): the reference
    integrates the force (``reference_velocity``), the velocity follows it through
    ``velocity_response`` with the reference's feedforward, within v_max. The walls act as in
    ``uav_step``, on the velocity and the reference. Returns (position, velocity, reference)."""
    xp = backend(pos_m)
    ref, accel_ff = reference_velocity(vref_m_s, vel_m_s, clip_force(force_n, p), p)
    v = velocity_response(vel_m_s, ref, accel_ff, gain_1_s, p.response_accel_max_m_s2, p.dt_s)
    v = clip_norm(v, p.max_speed_m_s)
    new = pos_m + v * p.dt_s
    into = lt_float(new, 0.0) * lt_float(v, 0.0) + gt_float(new, p.area_m) * gt_float(v, 0.0)
    return xp.clip(new, 0.0, p.area_m), v * (1.0 - into), ref * (1.0 - into)


def node_velocity(node_pos_m: Any, waypoint_m: Any, speed_m_s: Any) -> Any:
    """Velocity of a random-waypoint node: its speed, toward its current waypoint.

    where(|d| > eps, d / max(|d|, eps), 0) * speed, with the select folded
    into the speed factor (the same values).
    """
    d = waypoint_m - node_pos_m
    n = norm_xy(d)
    return scale_xy(divide_xy(d, clip_min(n, _EPS)), gt_float(n, _EPS) * speed_m_s)


def node_velocity_xy(node_pos_m: Any, waypoint_m: Any, speed_m_s: Any) -> tuple[Any, Any]:
    """``node_velocity`` as its (x, y) components, each [..., N]."""
    v = node_velocity(node_pos_m, waypoint_m, speed_m_s)
    return v[..., 0], v[..., 1]


def node_move(node_pos_m: Any, waypoint_m: Any, speed_m_s: Any, p: WorldParams) -> tuple[Any, Any, Any]:
    """The part of ``node_step`` before the arrivals: every node moved speed*dt
    toward its waypoint (arrived ones overshoot), the distance to the waypoint
    and the travel of this step (a node arrives iff distance <= travel)."""
    d = waypoint_m - node_pos_m
    dist = norm_xy(d)
    travel = speed_m_s * p.dt_s
    frac = travel / clip_min(dist, _EPS)
    return node_pos_m + scale_xy(d, frac), dist, travel


def node_step(node_pos_m: Any, waypoint_m: Any, speed_m_s: Any, p: WorldParams) -> tuple[Any, Any]:
    """Move each node speed*dt toward its waypoint. A node that reaches it stops
    there for this step; the caller gives it a fresh waypoint and speed (no pause).

    Returns the new positions and the bool mask of nodes that arrived.
    """
    moved, dist, travel = node_move(node_pos_m, waypoint_m, speed_m_s, p)
    arrived = dist <= travel
    return backend(moved).where(arrived[..., None], waypoint_m, moved), arrived
