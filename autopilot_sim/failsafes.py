"""The commander's failsafes: offboard entry and loss (with its escalation), the ArduCopter GUIDED
velocity timeout, auto-disarm, battery levels and the geofence (PX4's commander failsafe checks).

``Failsafes`` is a part of :class:`autopilot_sim.commander.Commander`, which holds the state these
checks read and change; they run once per physics step (``_timers`` before the motion,
``_battery`` and ``_geofence`` after it).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from .modes import HOLD_MODE
from .setpoint import Setpoint

MAV = mavlink


class Failsafes:
    """The failsafe checks of :class:`~autopilot_sim.commander.Commander` (a base class of it)."""

    def _timers(self, t: float) -> None:
        p = self.params
        s = self.state
        # offboard entry once the stream qualifies
        if self._offboard_pending_since is not None:
            if self._stream_qualifies(t):
                self._offboard_pending_since = None
                self.set_mode(self._modes["OFFBOARD"], t)
            elif self._sp_last_s is None or t - self._sp_last_s > p["COM_OF_LOSS_T"]:
                self._offboard_pending_since = None
                self.say(MAV.MAV_SEVERITY_WARNING, "Offboard entry cancelled: setpoints stopped", t)
        if not self.armed:
            return
        # offboard loss -> Hold
        if self.mode.behaviour == "offboard":
            if self._sp_last_s is None or t - self._sp_last_s > p["COM_OF_LOSS_T"]:
                self.counters.offboard_losses += 1
                self.set_mode(self._modes[HOLD_MODE[self.flavour]], t)
                self._failsafe_since = t
                self.say(MAV.MAV_SEVERITY_CRITICAL, "Failsafe: offboard control lost, Hold", t)
        elif self._failsafe_since is not None and t - self._failsafe_since >= p["COM_FAIL_ACT_T"]:
            self._failsafe_since = None
            act = int(p["COM_OBL_RC_ACT"])
            if act in (3, 4) and not s.on_ground:
                self.counters.failsafe_escalations += 1
                self.set_mode(self.mode_named("rtl" if act == 3 else "land"), t)
                self.say(MAV.MAV_SEVERITY_CRITICAL, "Failsafe: " + ("Return" if act == 3 else "Land"), t)
        # ArduCopter GUIDED velocity timeout
        if (
            self.mode.behaviour == "guided"
            and self._nav == "setpoint"
            and self._sp is not None
            and self._sp.kind == "velocity"
            and (self._sp.vn != 0.0 or self._sp.ve != 0.0 or self._sp.vd != 0.0)
            and t - self._sp.time_s > self.config.guided_velocity_timeout_s
        ):
            self.counters.guided_timeouts += 1
            self._sp = Setpoint("velocity", math.nan, math.nan, math.nan, 0.0, 0.0, 0.0, math.nan, math.nan, t)
        # auto-disarm
        if s.on_ground:
            if self._landed_at is not None:
                dl = p["COM_DISARM_LAND"]
                if dl > 0 and t - self._landed_at >= dl:
                    self.counters.auto_disarms += 1
                    self._disarm(t, "Auto-disarmed after landing")
                    return
            elif not self._airborne_since_arm and self._armed_at is not None:
                dp = p["COM_DISARM_PRFLT"]
                if dp > 0 and t - self._armed_at >= dp and self._nav != "takeoff" and not self._climb_commanded():
                    self.counters.auto_disarms += 1
                    self._disarm(t, "Auto-disarmed: no takeoff")

    def _climb_commanded(self) -> bool:
        sp = self._sp
        return (
            self._nav == "setpoint"
            and sp is not None
            and ((sp.kind == "velocity" and sp.vd < 0) or (sp.kind == "position" and sp.d < -0.1))
        )

    def _battery(self, t: float, dt: float) -> None:
        cfg = self.config
        s = self.state
        if not self.armed:
            return
        if s.on_ground:
            amps = cfg.battery_current_idle_a
        else:
            speed = math.sqrt(s.vn_m_s**2 + s.ve_m_s**2 + s.vd_m_s**2)
            amps = cfg.battery_current_hover_a + cfg.battery_current_per_m_s_a * speed
        self.amps = amps
        self.battery_consumed_mah += amps * dt / 3.6
        frac = self.battery_fraction
        p = self.params
        level = 3 if frac <= 0.0 else 2 if frac < p["BAT_CRIT_THR"] else 1 if frac < p["BAT_LOW_THR"] else 0
        if level > self.battery_level:
            self.battery_level = level
            self.counters.battery_warnings += 1
            if level == 1:
                self.say(MAV.MAV_SEVERITY_WARNING, "Low battery level! Return advised", t)
            elif level == 2:
                self.say(MAV.MAV_SEVERITY_CRITICAL, "Critical battery level! Land now", t)
            else:
                self.say(MAV.MAV_SEVERITY_EMERGENCY, "Battery empty: landing", t)
                if not s.on_ground and self.mode.behaviour != "land":
                    self.set_mode(self.mode_named("land"), t)

    def inside_fence(self) -> bool:
        s = self.state
        cfg = self.config
        return (
            cfg.geofence_north_m[0] <= s.n_m <= cfg.geofence_north_m[1]
            and cfg.geofence_east_m[0] <= s.e_m <= cfg.geofence_east_m[1]
            and -s.d_m <= self.params["GF_MAX_VER_DIST"]
        )

    def _geofence(self, t: float) -> None:
        inside = self.inside_fence()
        if inside:
            self._fence_outside = False
            return
        if self._fence_outside or not self.armed or self.state.on_ground:
            return
        self._fence_outside = True
        self.counters.geofence_breaches += 1
        act = int(self.params["GF_ACTION"])
        if act == 0:
            return
        if act == 2 and self.mode.behaviour not in ("land", "rtl"):
            self.say(MAV.MAV_SEVERITY_CRITICAL, "Geofence breached: holding", t, key="fence")
            self.set_mode(self.mode_named("hold"), t)
            s, cfg = self.state, self.config
            self._hold = (
                min(max(s.n_m, cfg.geofence_north_m[0]), cfg.geofence_north_m[1]),
                min(max(s.e_m, cfg.geofence_east_m[0]), cfg.geofence_east_m[1]),
                max(s.d_m, -(self.params["GF_MAX_VER_DIST"] - 1.0)),
            )
            self._nav = "hold"
        else:
            self.say(MAV.MAV_SEVERITY_WARNING, "Geofence breached", t, key="fence")
