"""The commander: arming, flight modes, navigation and failsafes (PX4's commander + navigator).

A state machine over the point-mass model with no socket and no clock: the receiver calls its
``cmd_*`` / ``set_mode_custom`` / ``accept_setpoint`` entry points with the sim time of the
message, the run loop calls :meth:`Commander.advance` with the sim time to reach. What it wants to
tell the operator goes through the injected ``say(severity, text, now_s, key)`` (STATUSTEXT).

Rules (design.md#mavlink-and-processes):

* PX4 offboard: DO_SET_MODE(OFFBOARD) is DENIED with no recent setpoint. With a setpoint stream
  that has not yet run ``offboard_min_duration_s`` at more than ``offboard_min_rate_hz`` it is
  ACCEPTED and the vehicle enters OFFBOARD as soon as the stream qualifies. No valid setpoint for
  COM_OF_LOSS_T in OFFBOARD -> Hold (AUTO.LOITER); still in that Hold after COM_FAIL_ACT_T ->
  COM_OBL_RC_ACT (3 Return, 4 Land, 5 Hold).
* Auto-disarm COM_DISARM_LAND after touchdown, COM_DISARM_PRFLT after arming without taking off.
* ArduCopter GUIDED: a velocity target older than 3 s is replaced by a position hold; the mode
  stays GUIDED.
* Geofence box: leaving it gives a STATUSTEXT and (GF_ACTION 2) Hold at the nearest point inside.
* Battery drains with current, warns at BAT_LOW_THR and BAT_CRIT_THR, forces Land when empty.

The failsafe checks (offboard loss, auto-disarm, battery, geofence) are in
:mod:`autopilot_sim.failsafes`; the setpoint type in :mod:`autopilot_sim.setpoint`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from .counters import Counters
from .estimator import Estimator
from .failsafes import Failsafes
from .geo import geodetic_to_ned
from .model import ModelLimits, PointMassState, position_velocity_cmd, step_accel
from .model import step as model_step
from .modes import AP_MODES, INITIAL_MODE, PX4_MODES, ModeInfo, px4_mode_from_custom
from .params import VehicleConfig
from .profiles import profile_named
from .setpoint import Setpoint
from .velocity_loop import LoopState, loop_accel, position_loop_velocity

__all__ = ["Commander", "Setpoint", "FAULT_BITS", "FORCE_MAGIC"]

MAV = mavlink
FORCE_MAGIC = 21196
RES_ACCEPTED = MAV.MAV_RESULT_ACCEPTED
RES_DENIED = MAV.MAV_RESULT_DENIED

LANDED_ON_GROUND = MAV.MAV_LANDED_STATE_ON_GROUND
LANDED_IN_AIR = MAV.MAV_LANDED_STATE_IN_AIR
LANDED_TAKEOFF = MAV.MAV_LANDED_STATE_TAKEOFF
LANDED_LANDING = MAV.MAV_LANDED_STATE_LANDING
LANDED_NAMES = {
    LANDED_ON_GROUND: "ON_GROUND",
    LANDED_IN_AIR: "IN_AIR",
    LANDED_TAKEOFF: "TAKEOFF",
    LANDED_LANDING: "LANDING",
}
FAULT_BITS = {
    "gyro": MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO,
    "accel": MAV.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "mag": MAV.MAV_SYS_STATUS_SENSOR_3D_MAG,
    "gps": MAV.MAV_SYS_STATUS_SENSOR_GPS,
    "baro": MAV.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
}

Say = Callable[..., None]


class Commander(Failsafes):
    def __init__(self, config: VehicleConfig, params: dict[str, float], counters: Counters, say: Say) -> None:
        self.config = config
        self.flavour = config.flavour
        self.params = params
        self.counters = counters
        self.say = say
        self._modes: dict[str, ModeInfo] = PX4_MODES if self.flavour == "px4" else AP_MODES
        self._mode_by_custom = {m.custom_mode: m for m in self._modes.values()}

        self.state = PointMassState()
        self.profile = profile_named(config.vehicle_profile)
        self._loop = LoopState() if self.profile.loop is not None else None
        self._ff = (0.0, 0.0, 0.0)
        self._estimator = (
            Estimator(
                self.profile.estimator, config.estimate_seed, int(params["MAV_SYS_ID"]), 1.0 / config.physics_rate_hz
            )
            if self.profile.estimator is not None
            else None
        )
        self._estimate_live = False
        self.time_s = 0.0
        self._last_physics_s: float | None = None
        self.faults: set = set()

        self.armed = False
        self.mode: ModeInfo = self._modes[INITIAL_MODE[self.flavour]]
        self._nav = "idle"  # idle | hold | takeoff | land | rtl | setpoint
        self._hold = (0.0, 0.0, 0.0)
        self._takeoff_d = 0.0
        self._rtl_phase = "climb"
        self._armed_at: float | None = None
        self._airborne_since_arm = False
        self._landed_at: float | None = None
        self._was_airborne = False

        self._sp: Setpoint | None = None
        self._sp_last_s: float | None = None
        self._sp_run_start_s: float | None = None
        self._offboard_pending_since: float | None = None
        self._failsafe_since: float | None = None
        self._fence_outside = False

        self.battery_consumed_mah = 0.0
        self.battery_level = 0  # 0 ok, 1 low, 2 critical, 3 empty
        self.amps = 0.0
        self._limits_cache = None
        self._max_dt = 1.0 / config.physics_rate_hz

    # ------------------------------------------------------------------ commands (from the receiver)
    def cmd_land(self, now_s: float):
        if not self.armed:
            return RES_DENIED, "Land denied: not armed", None
        self.set_mode(self.mode_named("land"), now_s)
        return RES_ACCEPTED, None, None

    def cmd_rtl(self, now_s: float):
        if not self.armed or self.state.on_ground:
            return RES_DENIED, "RTL denied: not flying", None
        self.set_mode(self.mode_named("rtl"), now_s)
        return RES_ACCEPTED, None, None

    def mode_named(self, behaviour: str) -> ModeInfo:
        names = {
            "px4": {"land": "AUTO.LAND", "rtl": "AUTO.RTL", "hold": "AUTO.LOITER", "takeoff": "AUTO.TAKEOFF"},
            "ardupilot": {"land": "LAND", "rtl": "RTL", "hold": "LOITER", "takeoff": "GUIDED"},
        }
        return self._modes[names[self.flavour][behaviour]]

    def prearm_failure(self) -> str | None:
        if self.faults:
            return f"Preflight Fail: {sorted(self.faults)[0]} unhealthy"
        if self.battery_fraction < self.params["BAT_CRIT_THR"]:
            return "Preflight Fail: battery critical"
        if not self.inside_fence():
            return "Preflight Fail: outside geofence"
        return None

    def cmd_arm(self, p, now_s: float):
        want = p[0]
        force = p[1] == FORCE_MAGIC
        if want == 1.0:
            if self.armed:
                return RES_ACCEPTED, None, None
            if not force:
                fail = self.prearm_failure()
                if fail:
                    return RES_DENIED, fail, None
                if not self.mode.armable:
                    return RES_DENIED, f"Arming denied: not in {self.mode.name}", None
                if not self.state.on_ground:
                    return RES_DENIED, "Arming denied: not landed", None
            self._arm(now_s)
            return RES_ACCEPTED, "Armed by external command", None
        if want == 0.0:
            if not self.armed:
                return RES_ACCEPTED, None, None
            if not self.state.on_ground and not force:
                return RES_DENIED, "Disarming denied: not landed", None
            self._disarm(now_s, "Disarmed by external command")
            return RES_ACCEPTED, None, None
        return RES_DENIED, "Arm command: param1 must be 0 or 1", None

    def _arm(self, now_s: float) -> None:
        self.armed = True
        self._armed_at = now_s
        self._airborne_since_arm = not self.state.on_ground
        self._landed_at = None
        if self._nav == "idle":
            self._enter_behaviour(self.mode, now_s)

    def _disarm(self, now_s: float, why: str) -> None:
        self.armed = False
        self._armed_at = None
        self._landed_at = None
        self._failsafe_since = None
        self._offboard_pending_since = None
        self._nav = "idle"
        if self.flavour == "px4" and self.mode.behaviour in ("land", "rtl", "takeoff"):
            self.mode = self._modes["AUTO.LOITER"]
        self.say(MAV.MAV_SEVERITY_INFO, why, now_s, key="disarm")

    def cmd_takeoff(self, p, now_s: float):
        if not self.armed:
            return RES_DENIED, "Takeoff denied: not armed", None
        if not self.state.on_ground:
            return RES_DENIED, "Takeoff denied: already flying", None
        alt = p[6]
        if self.flavour == "px4":
            if alt != alt:
                rel = self.params["MIS_TAKEOFF_ALT"]
            elif math.isfinite(alt):
                rel = alt - self.config.home_alt_m  # PX4: param7 is AMSL
            else:
                return RES_DENIED, "Takeoff denied: altitude not finite", None
        else:
            if alt != alt or not math.isfinite(alt) or alt <= 0:
                return RES_DENIED, "Takeoff denied: altitude must be > 0", None
            if self.mode.name != "GUIDED":
                return RES_DENIED, "Takeoff denied: mode not GUIDED", None
            rel = alt
        if not (0.5 <= rel <= self.params["GF_MAX_VER_DIST"]):
            return RES_DENIED, f"Takeoff denied: altitude {rel:.1f} m above home out of range", None
        if self.flavour == "px4":
            self.mode = self._modes["AUTO.TAKEOFF"]
            self._cancel_mode_side_states()
        s = self.state
        self._nav = "takeoff"
        self._takeoff_d = -rel
        self._hold = (s.n_m, s.e_m, -rel)
        return RES_ACCEPTED, None, None

    def cmd_reposition(self, p, now_s: float):
        if not self.armed or self.state.on_ground:
            return RES_DENIED, "Reposition denied: not flying", None
        lat, lon, alt = p[4] * 1e-7 if abs(p[4]) > 1000 else p[4], p[5] * 1e-7 if abs(p[5]) > 1000 else p[5], p[6]
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            return RES_DENIED, "Reposition denied: invalid position", None
        cfg = self.config
        n, e, d = geodetic_to_ned(
            lat,
            lon,
            alt if math.isfinite(alt) else cfg.home_alt_m - self.state.d_m,
            cfg.home_lat_deg,
            cfg.home_lon_deg,
            cfg.home_alt_m,
        )
        if max(abs(n), abs(e)) > cfg.setpoint_range_absurd_m:
            return RES_DENIED, "Reposition denied: too far", None
        self.set_mode(self.mode_named("hold"), now_s)
        self._hold = (n, e, min(d, -0.5))
        return RES_ACCEPTED, None, None

    def set_mode_custom(self, base_mode: int, custom_mode: int, now_s: float):
        """Change mode from a custom_mode value. Returns (result, reason or None)."""
        if not (base_mode & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return RES_DENIED, "Set mode denied: custom mode flag not set"
        info = self._mode_by_custom.get(custom_mode)
        if info is None:
            if self.flavour == "px4":
                main, sub = px4_mode_from_custom(custom_mode)
                return RES_DENIED, f"Set mode denied: unknown mode {main}/{sub}"
            return RES_DENIED, f"Set mode denied: unknown mode {custom_mode}"
        if info.deny:
            return RES_DENIED, f"{info.name} denied: {info.deny}"
        if info is self.mode and self._offboard_pending_since is None:
            return RES_ACCEPTED, None
        beh = info.behaviour
        if beh in ("land", "rtl", "takeoff") and self.flavour == "px4" and (not self.armed or self.state.on_ground):
            return RES_DENIED, f"{info.name} denied: not flying"
        if beh == "offboard":
            if self._sp_last_s is None or now_s - self._sp_last_s > self.params["COM_OF_LOSS_T"]:
                return RES_DENIED, "Offboard denied: no setpoint stream"
            if self._stream_qualifies(now_s):
                self.set_mode(info, now_s)
            else:
                self._offboard_pending_since = now_s
            return RES_ACCEPTED, None
        self.set_mode(info, now_s)
        return RES_ACCEPTED, None

    def _cancel_mode_side_states(self) -> None:
        self._offboard_pending_since = None
        self._failsafe_since = None

    def set_mode(self, info: ModeInfo, now_s: float) -> None:
        self._cancel_mode_side_states()
        self.mode = info
        self._enter_behaviour(info, now_s)

    def _enter_behaviour(self, info: ModeInfo, now_s: float) -> None:
        s = self.state
        beh = info.behaviour
        if not self.armed:
            self._nav = "idle"
            return
        if beh == "land":
            self._nav = "land"
            self._hold = (s.n_m, s.e_m, 0.0)
        elif beh == "rtl":
            self._nav = "rtl"
            self._rtl_phase = "climb"
        elif beh == "offboard":
            self._nav = "setpoint"
        elif beh == "guided":
            if self._nav != "takeoff":
                self._nav = "hold"
                self._hold = (s.n_m, s.e_m, s.d_m)
            self._sp = None
        elif beh == "takeoff":
            self._nav = "takeoff"
            alt = self.params["MIS_TAKEOFF_ALT"]
            self._takeoff_d = -alt
            self._hold = (s.n_m, s.e_m, -alt)
        else:
            self._nav = "hold" if not s.on_ground else "idle"
            self._hold = (s.n_m, s.e_m, s.d_m)

    def _stream_qualifies(self, now_s: float) -> bool:
        cfg = self.config
        if self._sp_last_s is None or self._sp_run_start_s is None:
            return False
        return (
            now_s - self._sp_last_s <= 1.0 / cfg.offboard_min_rate_hz
            and now_s - self._sp_run_start_s > cfg.offboard_min_duration_s
        )

    def accept_setpoint(self, sp: Setpoint, now_s: float) -> None:
        """A valid setpoint (parsed and checked by the receiver): it feeds offboard entry and loss."""
        gap = 1.0 / self.config.offboard_min_rate_hz
        if self._sp_last_s is None or now_s - self._sp_last_s > gap:
            self._sp_run_start_s = now_s
        self._sp_last_s = now_s
        self._sp = sp
        if self.mode.behaviour == "guided" and self.armed and self._nav != "takeoff":
            self._nav = "setpoint"

    def _limits(self) -> ModelLimits:
        p = self.params
        key = (p["MPC_XY_VEL_MAX"], p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"])
        if self._limits_cache is None or self._limits_cache[0] != key:
            cfg = self.config
            self._limits_cache = (
                key,
                ModelLimits(
                    cfg.tau_v_s,
                    cfg.accel_max_m_s2,
                    key[0],
                    key[1],
                    max(key[2], p["MPC_LAND_SPEED"]),
                    cfg.yaw_rate_max_rad_s,
                ),
            )
        return self._limits_cache[1]

    def advance(self, now_s: float) -> None:
        """Advance physics, timers and failsafes to sim time ``now_s`` (steps of at most 1/physics_rate_hz)."""
        if self._last_physics_s is None:
            self._last_physics_s = now_s
        dt_total = now_s - self._last_physics_s
        if dt_total > 0:
            max_dt = self._max_dt
            if dt_total / max_dt - 1e-9 <= 1.0:  # the run loop's case, one step: the same numbers as below
                self._physics_step(self._last_physics_s + dt_total, dt_total)
                self._last_physics_s = now_s
                self.time_s = now_s
                return
            n = max(1, int(math.ceil(dt_total / max_dt - 1e-9)))
            dt = dt_total / n
            t = self._last_physics_s
            for _ in range(n):
                t += dt
                self._physics_step(t, dt)
            self._last_physics_s = now_s
        self.time_s = now_s

    @property
    def estimate(self):
        """What the vehicle believes (the streams report it): the true state under the ideal profile,
        the EKF2-like estimate under px4 (see :mod:`autopilot_sim.estimator`)."""
        if self._estimator is None:
            return self.state
        if not self._estimate_live:  # before the first physics step: the start position, no error yet
            self._estimator.reset(self.state)
        return self._estimator.current

    def _physics_step(self, t: float, dt: float) -> None:
        s = self.state
        self._timers(t)
        self._ff = (0.0, 0.0, 0.0)
        vn, ve, vd, yaw = self._velocity_command(t, dt)
        if self._loop is None or not self.armed:
            model_step(s, vn, ve, vd, yaw, self._limits(), dt, motors_on=self.armed, ff=self._ff)
        else:
            if s.on_ground:  # PX4 holds its integrators at zero until the vehicle flies
                self._loop.reset()
            if s.on_ground and vd >= 0.0:  # landed and no climb asked: no corrections (PX4's takeoff state)
                an = ae = ad = 0.0
            else:
                est = self.estimate
                an, ae, ad = loop_accel(self._loop, est.vel_ned_m_s, (vn, ve, vd), self._ff, self.profile.loop, dt)
            step_accel(s, an, ae, ad, yaw, self._limits(), dt)
        if self._estimator is not None:
            if not self._estimate_live:
                self._estimator.reset(s)
                self._estimate_live = True
            self._estimator.update(s, dt)
        if not s.on_ground:
            self._was_airborne = True
            if self.armed:
                self._airborne_since_arm = True
                self._landed_at = None
        elif self._was_airborne:
            self._was_airborne = False
            if self.armed:
                self._landed_at = t
                if self._nav in ("land", "rtl"):
                    self._nav = "idle"
        self._battery(t, dt)
        self._geofence(t)

    def _velocity_command(self, t: float, dt: float):
        s = self.state
        p = self.params
        nav = self._nav
        if not self.armed or nav == "idle":
            return 0.0, 0.0, 0.0 if s.on_ground else p["MPC_LAND_SPEED"], math.nan
        cfg = self.config
        vxy = p["MPC_XY_VEL_MAX"]
        gain = cfg.position_gain_1_s
        brake = cfg.accel_max_m_s2 * 0.5
        if nav == "setpoint":
            sp = self._sp
            if sp is None:
                nav = "hold"
            else:
                yaw = sp.yaw
                if yaw != yaw and sp.yaw_rate == sp.yaw_rate:
                    yaw = s.yaw_rad + sp.yaw_rate * dt
                self._ff = (sp.an, sp.ae, sp.ad)
                if sp.kind == "velocity":
                    return sp.vn, sp.ve, sp.vd, yaw
                if self._loop is not None:  # px4: PX4's position loop on the estimate
                    vn, ve, vd = position_loop_velocity(
                        self.estimate.pos_ned_m,
                        (sp.n, sp.e, sp.d),
                        (sp.vn, sp.ve, sp.vd),
                        self.profile.loop,
                        vxy,
                        p["MPC_Z_VEL_MAX_UP"],
                        p["MPC_Z_VEL_MAX_DN"],
                    )
                    return vn, ve, vd, yaw
                vn, ve, vd = position_velocity_cmd(
                    s,
                    sp.n,
                    sp.e,
                    sp.d,
                    gain,
                    brake,
                    vxy,
                    p["MPC_Z_VEL_MAX_UP"],
                    p["MPC_Z_VEL_MAX_DN"],
                    sp.vn,
                    sp.ve,
                    sp.vd,
                )
                return vn, ve, vd, yaw
        if nav == "hold":
            h = self._hold
            vn, ve, vd = position_velocity_cmd(
                s, h[0], h[1], h[2], gain, brake, vxy, p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
            )
            return vn, ve, vd, math.nan
        if nav == "takeoff":
            h = self._hold
            vn, ve, _ = position_velocity_cmd(s, h[0], h[1], h[2], gain, brake, vxy, 0, 0)
            err = self._takeoff_d - s.d_m  # negative while below target
            vd = max(-p["MPC_TKO_SPEED"], 2.0 * gain * err)
            if abs(err) < 0.1:
                if self.flavour == "px4":
                    self.mode = self._modes["AUTO.LOITER"]
                self._nav = "hold"
                self._hold = (h[0], h[1], self._takeoff_d)
            return vn, ve, vd, math.nan
        if nav == "land":
            h = self._hold
            vn, ve, _ = position_velocity_cmd(s, h[0], h[1], 0.0, gain, brake, vxy, 0, 0)
            vd = p["MPC_LAND_SPEED"] if -s.d_m < 10.0 else p["MPC_Z_VEL_MAX_DN"]
            return vn, ve, vd, math.nan
        if nav == "rtl":
            alt = min(max(p["RTL_RETURN_ALT"], -s.d_m), p["GF_MAX_VER_DIST"] - 1.0)
            if self._rtl_phase == "climb":
                self._hold = (s.n_m, s.e_m, -alt) if s.on_ground or abs(s.d_m + alt) > 0.3 else self._hold
                vd = max(-p["MPC_Z_VEL_MAX_UP"], min(p["MPC_Z_VEL_MAX_DN"], gain * (-alt - s.d_m)))
                if abs(s.d_m + alt) < 0.3:
                    self._rtl_phase = "return"
                    self._hold = (0.0, 0.0, s.d_m)
                return 0.0, 0.0, vd, math.nan
            if self._rtl_phase == "return":
                h = self._hold
                vn, ve, vd = position_velocity_cmd(
                    s, 0.0, 0.0, h[2], gain, brake, vxy, p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
                )
                if math.hypot(s.n_m, s.e_m) < 0.5 and math.hypot(s.vn_m_s, s.ve_m_s) < 0.3:
                    self._rtl_phase = "land"
                return vn, ve, vd, math.nan
            vn, ve, _ = position_velocity_cmd(s, 0.0, 0.0, 0.0, gain, brake, vxy, 0, 0)
            vd = p["MPC_LAND_SPEED"] if -s.d_m < 10.0 else p["MPC_Z_VEL_MAX_DN"]
            return vn, ve, vd, math.nan
        return 0.0, 0.0, 0.0, math.nan

    @property
    def landed_state(self) -> int:
        s = self.state
        if s.on_ground:
            return LANDED_ON_GROUND
        if self._nav == "takeoff":
            return LANDED_TAKEOFF
        if self._nav == "land" or (self._nav == "rtl" and self._rtl_phase == "land"):
            return LANDED_LANDING
        return LANDED_IN_AIR

    @property
    def battery_fraction(self) -> float:
        return max(0.0, 1.0 - self.battery_consumed_mah / self.config.battery_capacity_mah)

    def inject_fault(self, name: str) -> None:
        """Mark a sensor unhealthy ("gyro", "accel", "mag", "gps", "baro"); pre-arm then fails."""
        if name not in FAULT_BITS:
            raise ValueError(f"fault: unknown sensor {name!r}, expected one of {sorted(FAULT_BITS)}")
        self.faults.add(name)

    def clear_faults(self) -> None:
        self.faults.clear()
