"""Env coordinates <-> local NED, written once (design.md#links-and-frames).

Env: x east, y north, origin at the south-west corner of the area, UAVs at
an altitude above ground. NED: origin at the centre of the area,
north = y - area/2, east = x - area/2, down = -altitude.
"""

from __future__ import annotations

from typing import Any

from .xp import namespace


def env_to_ned(xy_m: Any, altitude_m: Any, area_m: float) -> Any:
    """[..., 2] env (x, y) plus altitude -> [..., 3] NED (north, east, down)."""
    xp = namespace(xy_m)
    half = 0.5 * area_m
    alt = xp.asarray(altitude_m, dtype=xy_m.dtype)
    alt = xp.broadcast_to(alt, xy_m.shape[:-1])
    return xp.stack([xy_m[..., 1] - half, xy_m[..., 0] - half, -alt], axis=-1)


def ned_to_env(ned_m: Any, area_m: float) -> tuple[Any, Any]:
    """[..., 3] NED -> ([..., 2] env (x, y), [...] altitude)."""
    xp = namespace(ned_m)
    half = 0.5 * area_m
    xy = xp.stack([ned_m[..., 1] + half, ned_m[..., 0] + half], axis=-1)
    return xy, -ned_m[..., 2]


def env_vel_to_ned(vel_xy_m_s: Any, vel_down_m_s: Any = 0.0) -> Any:
    """[..., 2] env velocity (east, north) -> [..., 3] NED velocity."""
    xp = namespace(vel_xy_m_s)
    vd = xp.broadcast_to(xp.asarray(vel_down_m_s, dtype=vel_xy_m_s.dtype), vel_xy_m_s.shape[:-1])
    return xp.stack([vel_xy_m_s[..., 1], vel_xy_m_s[..., 0], vd], axis=-1)


def ned_vel_to_env(vel_ned_m_s: Any) -> Any:
    """[..., 3] NED velocity -> [..., 2] env velocity (east, north)."""
    xp = namespace(vel_ned_m_s)
    return xp.stack([vel_ned_m_s[..., 1], vel_ned_m_s[..., 0]], axis=-1)
