"""Flat-earth conversion between the local NED frame (origin at home) and geodetic coordinates."""

from __future__ import annotations

import math

__all__ = ["EARTH_RADIUS_M", "ned_to_geodetic", "geodetic_to_ned"]

EARTH_RADIUS_M = 6378137.0


def ned_to_geodetic(n_m: float, e_m: float, d_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float):
    """Flat-earth conversion about the home point; returns (lat_deg, lon_deg, alt_amsl_m)."""
    lat = lat0_deg + math.degrees(n_m / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(e_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon, alt0_m - d_m


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float):
    n = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    e = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return n, e, alt0_m - alt_m
