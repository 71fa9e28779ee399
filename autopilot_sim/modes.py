"""Flight-mode tables for the PX4 and ArduCopter flavours.

PX4 encodes ``custom_mode = main << 16 | sub << 24`` (sub only for AUTO).
ArduCopter's custom_mode is the mode number. Each mode maps to a
behaviour the simulator implements:

========  ==========================================================
hold      hold position (on the ground: sit)
takeoff   climb to the takeoff altitude (PX4 then goes AUTO.LOITER)
land      descend and land
rtl       climb to RTL_RETURN_ALT, fly home, land
offboard  follow SET_POSITION_TARGET_LOCAL_NED (PX4 OFFBOARD)
guided    follow setpoints, 3 s velocity timeout (ArduCopter GUIDED)
========  ==========================================================

A mode with a ``deny`` reason is rejected by DO_SET_MODE with that reason
(PX4 needs RC for the manual modes; we have no mission engine).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ModeInfo", "PX4_MODES", "AP_MODES", "px4_custom_mode", "px4_mode_from_custom", "HOLD_MODE", "INITIAL_MODE"]


@dataclass(frozen=True)
class ModeInfo:
    name: str
    custom_mode: int
    behaviour: str
    armable: bool = True
    deny: str | None = None


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def px4_mode_from_custom(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


_px4 = [
    ("MANUAL", 1, 0, "hold", True, "no RC: manual modes unavailable"),
    ("ALTCTL", 2, 0, "hold", True, "no RC: manual modes unavailable"),
    ("POSCTL", 3, 0, "hold", True, "no RC: manual modes unavailable"),
    ("AUTO.READY", 4, 1, "hold", True, None),
    ("AUTO.TAKEOFF", 4, 2, "takeoff", False, None),
    ("AUTO.LOITER", 4, 3, "hold", True, None),
    ("AUTO.MISSION", 4, 4, "hold", False, "no mission loaded"),
    ("AUTO.RTL", 4, 5, "rtl", False, None),
    ("AUTO.LAND", 4, 6, "land", False, None),
    ("ACRO", 5, 0, "hold", True, "no RC: manual modes unavailable"),
    ("OFFBOARD", 6, 0, "offboard", True, None),
    ("STABILIZED", 7, 0, "hold", True, "no RC: manual modes unavailable"),
]

PX4_MODES: dict[str, ModeInfo] = {
    name: ModeInfo(name, px4_custom_mode(main, sub), beh, armable, deny) for name, main, sub, beh, armable, deny in _px4
}

_ap = [
    ("STABILIZE", 0, "hold", True, None),
    ("ACRO", 1, "hold", True, None),
    ("ALT_HOLD", 2, "hold", True, None),
    ("AUTO", 3, "hold", False, "no mission loaded"),
    ("GUIDED", 4, "guided", True, None),
    ("LOITER", 5, "hold", True, None),
    ("RTL", 6, "rtl", False, None),
    ("CIRCLE", 7, "hold", False, "CIRCLE not simulated"),
    ("LAND", 9, "land", False, None),
    ("POSHOLD", 16, "hold", True, None),
    ("BRAKE", 17, "hold", True, None),
]

AP_MODES: dict[str, ModeInfo] = {name: ModeInfo(name, num, beh, armable, deny) for name, num, beh, armable, deny in _ap}

#: the mode a failsafe or geofence breach switches to, per flavour
HOLD_MODE = {"px4": "AUTO.LOITER", "ardupilot": "LOITER"}
#: the mode at boot
INITIAL_MODE = {"px4": "AUTO.LOITER", "ardupilot": "STABILIZE"}
