"""The MAVLink receiver: bytes in, handled messages out (PX4's mavlink_receiver).

:meth:`Receiver.receive_bytes` parses one datagram, checks each frame's signature
(:mod:`signing`, when a key is set), counts every frame that is dropped (one counter per reason),
and hands the rest to :meth:`Receiver.handle`, which routes commands (with PX4's resend and flood
rules), the PARAM protocol and setpoints to the commander and the stream senders. It returns
whether the datagram held at least one valid frame for this vehicle: the run loop answers only
such a sender (as PX4 does), never the last source of any datagram.

* A COMMAND_ACK for every COMMAND_LONG / COMMAND_INT addressed to us. A resend (same source,
  command and params within ``command_resend_window_s``, or a non-zero ``confirmation``) gets the
  first ack again and no second action.
* Bad input is counted in :class:`Counters` and never moves the vehicle.
"""

from __future__ import annotations

import math
import struct
from collections import deque

from pymavlink.dialects.v20 import common as mavlink

from .commander import Commander, Setpoint
from .counters import Counters
from .outbox import Outbox
from .params import PARAM_SPECS, PARAM_TYPE_INT32, VehicleConfig
from .signing import BAD, OK, REPLAYED, Signing
from .streams import AUTOPILOT_VERSION_ID, Streams

__all__ = ["Receiver"]

MAV = mavlink
RES_ACCEPTED = MAV.MAV_RESULT_ACCEPTED
RES_TEMP_REJECTED = MAV.MAV_RESULT_TEMPORARILY_REJECTED
RES_DENIED = MAV.MAV_RESULT_DENIED
RES_UNSUPPORTED = MAV.MAV_RESULT_UNSUPPORTED
RES_FAILED = MAV.MAV_RESULT_FAILED


class Receiver:
    def __init__(
        self,
        sysid: int,
        compid: int,
        config: VehicleConfig,
        params: dict[str, float],
        counters: Counters,
        commander: Commander,
        streams: Streams,
        outbox: Outbox,
        signing: Signing | None,
        record_received: bool = False,
    ) -> None:
        self.sysid, self.compid = sysid, compid
        self.config = config
        self.flavour = config.flavour
        self.params = params
        self.counters = counters
        self.c = commander
        self.streams = streams
        self.out = outbox
        self.signing = signing
        # The parser never holds the key: pymavlink's check would update signing state before it verifies.
        self._rx = MAV.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._rx.robust_parsing = True
        self.record_received = record_received
        self._received: list[bytes] = []
        self._param_specs = {p.name: p for p in PARAM_SPECS}
        self._param_names = [p.name for p in PARAM_SPECS]
        self.heard_client = False
        self.client_sysid: int | None = None
        self.setpoint_seen = False  # set on every setpoint addressed to us; the lockstep barrier clears it
        self._cmd_cache: dict[tuple[int, int, int], tuple[tuple, float, int]] = {}
        self._cmd_times: dict[tuple[int, int], deque[float]] = {}

    def take_received(self) -> list[bytes]:
        """Return and forget the raw frames of decoded input (only with ``record_received``)."""
        r = self._received
        if r:
            self._received = []
        return r

    def receive_bytes(self, data: bytes, now_s: float) -> bool:
        """Parse one datagram (any number of frames) and handle each message. True when at least one
        frame was a valid message for this vehicle (signed with our key when signing is on).

        Each datagram is parsed on its own: bytes left over at its end are a truncated frame and are
        dropped."""
        c = self.counters
        c.rx_datagrams += 1
        c.rx_bytes += len(data)
        rx = self._rx
        try:
            msgs = rx.parse_buffer(data)
        except Exception:  # pymavlink should not raise in robust mode; never let it crash us
            msgs = None
            c.bad_other += 1
        if rx.buf_len() > 0:
            c.truncated += 1
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = MAV.HEADER_LEN_V1 + 2
        if not msgs:
            return False
        valid = False
        for m in msgs:
            mid = m.get_msgId()
            if mid == MAV.MAVLINK_MSG_ID_BAD_DATA:
                self._count_bad(m)
                continue
            if mid == MAV.MAVLINK_MSG_ID_UNKNOWN:
                c.unknown_msgid += 1
                continue
            frame = bytes(m.get_msgbuf())
            if self.signing is not None:
                verdict = self.signing.check(frame)
                if verdict != OK:
                    if verdict == BAD:
                        c.bad_signature += 1
                    elif verdict == REPLAYED:
                        c.signature_replays += 1
                    else:
                        c.unsigned_rejected += 1
                    continue
            if self.record_received:
                self._received.append(frame)
            try:
                valid = self.handle(m, now_s) or valid
            except Exception:  # a handler bug must not take the vehicle down
                c.bad_other += 1
        return valid

    def _count_bad(self, m) -> None:
        reason = getattr(m, "reason", "") or ""
        c = self.counters
        if "prefix" in reason:
            c.bad_prefix += 1
        elif "CRC" in reason:
            c.bad_crc += 1
        elif "length" in reason:
            c.bad_length += 1
        else:
            c.bad_other += 1

    def handle(self, msg, now_s: float) -> bool:
        """Handle one parsed (and, with signing, verified) message at sim time ``now_s``.

        Returns True when the message was for this vehicle and handled (its sender is then a peer
        worth answering); False when it was counted as not for us."""
        c = self.counters
        c.rx_messages += 1
        src_sys = msg.get_srcSystem()
        src = (src_sys, msg.get_srcComponent())
        if src_sys == self.sysid:
            c.own_sysid_echo += 1
            return False
        tgt = getattr(msg, "target_system", 0)
        mtype = msg.get_type()
        if tgt not in (0, self.sysid):
            c.foreign_target += 1
            return False
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if getattr(msg, "target_component", 0) not in (0, self.compid) or tgt != self.sysid and tgt != 0:
                c.foreign_target += 1
                return False
            self._mark_heard(src_sys)
            self._on_command(msg, mtype, src, now_s)
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if tgt != self.sysid and tgt != 0:
                c.foreign_target += 1
                return False
            self._mark_heard(src_sys)
            self._on_setpoint(msg, now_s)
        elif mtype == "HEARTBEAT":
            if msg.type != MAV.MAV_TYPE_GCS and msg.autopilot != MAV.MAV_AUTOPILOT_INVALID:
                c.ignored_messages += 1  # another vehicle
                return False
            self._mark_heard(src_sys)
        elif mtype == "PARAM_REQUEST_READ":
            self._mark_heard(src_sys)
            self._on_param_read(msg, now_s)
        elif mtype == "PARAM_REQUEST_LIST":
            self._mark_heard(src_sys)
            for i in range(len(self._param_names)):
                self._send_param(i)
        elif mtype == "PARAM_SET":
            self._mark_heard(src_sys)
            self._on_param_set(msg, now_s)
        elif mtype == "PING":
            self._mark_heard(src_sys)
            if msg.target_system == 0:
                self.out.send(self.out.mav.ping_encode(msg.time_usec, msg.seq, src[0], src[1]))
        elif mtype == "TIMESYNC":
            self._mark_heard(src_sys)
            if msg.tc1 == 0:
                self.out.send(self.out.mav.timesync_encode(int(now_s * 1e9), msg.ts1))
        elif mtype == "SET_MODE":
            self._mark_heard(src_sys)
            result, reason = self.c.set_mode_custom(msg.base_mode, msg.custom_mode, now_s)
            if reason:
                self.out.statustext(MAV.MAV_SEVERITY_WARNING, reason, now_s)
            self.out.ack(MAV.MAVLINK_MSG_ID_SET_MODE, result, src)
        elif mtype == "MISSION_REQUEST_LIST":
            self._mark_heard(src_sys)
            self.out.send(self.out.mav.mission_count_encode(src[0], src[1], 0, getattr(msg, "mission_type", 0)))
        else:
            c.ignored_messages += 1
            return False
        return True

    def _mark_heard(self, src_sys: int) -> None:
        if not self.heard_client:
            self.heard_client = True
        self.client_sysid = src_sys

    def _on_command(self, msg, mtype: str, src: tuple[int, int], now_s: float) -> None:
        c = self.counters
        c.commands += 1
        cmd = msg.command
        if mtype == "COMMAND_LONG":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            confirmation = msg.confirmation
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            confirmation = 0
        # flood control (per source, sliding 1 s window of sim time)
        times = self._cmd_times.get(src)
        if times is None:
            times = self._cmd_times[src] = deque()
        while times and now_s - times[0] >= 1.0:
            times.popleft()
        if len(times) >= self.config.command_flood_per_s:
            c.commands_flood_rejected += 1
            self.out.ack(cmd, RES_TEMP_REJECTED, src)
            self.out.statustext(MAV.MAV_SEVERITY_WARNING, "Command flood: commands rejected", now_s, key="flood")
            return
        times.append(now_s)
        # resend detection: NaN-safe key of the params
        pkey = tuple("nan" if x != x else x for x in p)
        ckey = (src[0], src[1], cmd)
        prev = self._cmd_cache.get(ckey)
        # Only an accepted command can be acted on twice; a denied one is simply evaluated again.
        if (
            prev is not None
            and prev[0] == pkey
            and prev[2] == RES_ACCEPTED
            and (
                now_s - prev[1] <= self.config.command_resend_window_s or (confirmation > 0 and now_s - prev[1] <= 5.0)
            )
        ):
            c.command_resends += 1
            self._cmd_cache[ckey] = (pkey, now_s, prev[2])
            self.out.ack(cmd, prev[2], src)
            return
        result, reason, after = self._dispatch(cmd, p, src, now_s)
        if result == RES_ACCEPTED:
            c.commands_accepted += 1
        elif result == RES_UNSUPPORTED:
            c.commands_unsupported += 1
        elif result == RES_FAILED:
            c.commands_failed += 1
        else:
            c.commands_denied += 1
        self._cmd_cache[ckey] = (pkey, now_s, result)
        self.out.ack(cmd, result, src)
        if reason:
            sev = MAV.MAV_SEVERITY_WARNING if result != RES_ACCEPTED else MAV.MAV_SEVERITY_INFO
            self.out.statustext(sev, reason, now_s)
        if after is not None:
            after()

    def _dispatch(self, cmd: int, p, src, now_s: float):
        """Return (result, statustext reason or None, callable to run after the ack or None)."""
        c = self.c
        if cmd == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            return c.cmd_arm(p, now_s)
        if cmd == MAV.MAV_CMD_NAV_TAKEOFF:
            return c.cmd_takeoff(p, now_s)
        if cmd == MAV.MAV_CMD_NAV_LAND:
            return c.cmd_land(now_s)
        if cmd == MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return c.cmd_rtl(now_s)
        if cmd == MAV.MAV_CMD_DO_SET_MODE:
            base = p[0]
            if not _is_int(base) or not (int(base) & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return RES_DENIED, "Set mode denied: custom mode flag not set", None
            if self.flavour == "px4":
                main = p[1]
                sub = 0.0 if p[2] != p[2] else p[2]
                if not _is_int(main) or not _is_int(sub) or not (0 <= main <= 255 and 0 <= sub <= 255):
                    return RES_DENIED, "Set mode denied: invalid mode params", None
                if int(main) != 4:
                    sub = 0
                custom = (int(main) << 16) | (int(sub) << 24)
            else:
                if not _is_int(p[1]) or not (0 <= p[1] <= 255):
                    return RES_DENIED, "Set mode denied: invalid mode number", None
                custom = int(p[1])
            res, reason = self.c.set_mode_custom(int(base), custom, now_s)
            return res, reason, None
        if cmd == MAV.MAV_CMD_REQUEST_MESSAGE:
            mid = p[0]
            if not _is_int(mid) or mid < 0:
                return RES_DENIED, "Request denied: invalid message id", None
            mid = int(mid)
            if mid == AUTOPILOT_VERSION_ID:
                return RES_ACCEPTED, None, self.streams.emit_autopilot_version
            if mid == MAV.MAVLINK_MSG_ID_PARAM_VALUE:
                return RES_UNSUPPORTED, None, None
            fn = self.streams.one_shot(mid)
            if fn is None:
                return RES_UNSUPPORTED, None, None
            return RES_ACCEPTED, None, (lambda: fn(now_s))
        if cmd == MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return RES_ACCEPTED, None, self.streams.emit_autopilot_version
        if cmd == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self.streams.set_interval(p, now_s)
        if cmd == MAV.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = p[0]
            if not _is_int(mid) or mid < 0:
                return RES_DENIED, "Get interval denied: invalid message id", None
            mid = int(mid)
            iv = self.streams.interval_us(mid)
            return RES_ACCEPTED, None, (lambda: self.out.send(self.out.mav.message_interval_encode(mid, iv)))
        if cmd == MAV.MAV_CMD_DO_REPOSITION:
            return c.cmd_reposition(p, now_s)
        return RES_UNSUPPORTED, f"Command {cmd} unsupported", None

    def _on_setpoint(self, m, now_s: float) -> None:
        self.setpoint_seen = True
        sp = self._parse_setpoint(m, now_s)
        if isinstance(sp, str):
            self.counters.bad_setpoints += 1
            self.out.statustext(MAV.MAV_SEVERITY_WARNING, "Setpoint rejected: " + sp, now_s, key="badsp")
            return
        self.counters.setpoints_accepted += 1
        self.c.accept_setpoint(sp, now_s)

    def _parse_setpoint(self, m, now_s: float):
        """A :class:`Setpoint`, or the reason (str) the message cannot be one."""
        cfg = self.config
        mask = m.type_mask
        frame = m.coordinate_frame
        pos_bits, vel_bits, acc_bits = mask & 0x7, mask & 0x38, mask & 0x1C0
        if pos_bits not in (0, 0x7) or vel_bits not in (0, 0x38) or acc_bits not in (0, 0x1C0):
            return "partial type_mask unsupported"
        pos_used, vel_used, acc_used = pos_bits == 0, vel_bits == 0, acc_bits == 0
        if not pos_used and not vel_used:
            return "no position or velocity in type_mask"
        if acc_used and mask & 0x200:
            return "force setpoints unsupported"
        yaw_used = not (mask & 0x400)
        rate_used = not (mask & 0x800)
        if frame not in (MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_BODY_NED):
            return f"frame {frame} unsupported"
        if frame == MAV.MAV_FRAME_BODY_NED and pos_used:
            return "position in BODY_NED unsupported"
        vals = []
        if pos_used:
            vals += [m.x, m.y, m.z]
        if vel_used:
            vals += [m.vx, m.vy, m.vz]
        if acc_used:
            vals += [m.afx, m.afy, m.afz]
        if yaw_used:
            vals.append(m.yaw)
        if rate_used:
            vals.append(m.yaw_rate)
        for v in vals:
            if not math.isfinite(v):
                return "non-finite value"
        n = e = d = math.nan
        vn = ve = vd = 0.0
        if pos_used:
            lim = cfg.setpoint_range_absurd_m
            if abs(m.x) > lim or abs(m.y) > lim or abs(m.z) > lim:
                return "position out of range"
            n, e, d = m.x, m.y, min(m.z, 0.0)
        if vel_used:
            vn, ve, vd = m.vx, m.vy, m.vz
            speed = math.sqrt(vn * vn + ve * ve + vd * vd)
            if speed > cfg.setpoint_speed_absurd_m_s:
                return f"speed {speed:.0f} m/s absurd"
            if frame == MAV.MAV_FRAME_BODY_NED:
                cy, sy = math.cos(self.c.state.yaw_rad), math.sin(self.c.state.yaw_rad)
                vn, ve = cy * vn - sy * ve, sy * vn + cy * ve
            vmax = self.params["MPC_XY_VEL_MAX"]
            h = math.hypot(vn, ve)
            if h > vmax:
                vn, ve = vn * vmax / h, ve * vmax / h
        yaw = m.yaw if yaw_used else math.nan
        if yaw_used and abs(yaw) > 4 * math.pi:
            return "yaw out of range"
        rate = m.yaw_rate if rate_used else math.nan
        if rate_used and abs(rate) > 20.0:
            return "yaw rate out of range"
        an = ae = ad = 0.0
        if acc_used:
            an, ae, ad = m.afx, m.afy, m.afz
            if math.sqrt(an * an + ae * ae + ad * ad) > cfg.setpoint_accel_absurd_m_s2:
                return "acceleration absurd"
            if frame == MAV.MAV_FRAME_BODY_NED:
                cy, sy = math.cos(self.c.state.yaw_rad), math.sin(self.c.state.yaw_rad)
                an, ae = cy * an - sy * ae, sy * an + cy * ae
        kind = "position" if pos_used else "velocity"
        return Setpoint(kind, n, e, d, vn, ve, vd, yaw, rate, now_s, an, ae, ad)

    def _param_float(self, name: str) -> tuple[float, int]:
        spec = self._param_specs[name]
        v = self.params[name]
        if spec.param_type == PARAM_TYPE_INT32:
            iv = int(v)
            if self.flavour == "px4":  # PX4 encodes integers bytewise
                return struct.unpack("<f", struct.pack("<i", iv))[0], spec.param_type
            return float(iv), spec.param_type
        return float(v), spec.param_type

    def _send_param(self, index: int) -> None:
        name = self._param_names[index]
        value, ptype = self._param_float(name)
        self.out.send(
            self.out.mav.param_value_encode(name.encode("ascii"), value, ptype, len(self._param_names), index)
        )

    def _on_param_read(self, m, now_s: float) -> None:
        idx = m.param_index
        if idx >= 0:
            if idx < len(self._param_names):
                self._send_param(idx)
            else:
                self.counters.params_unknown += 1
            return
        name = _param_name(m.param_id)
        if name in self._param_specs:
            self._send_param(self._param_names.index(name))
        else:
            self.counters.params_unknown += 1

    def _on_param_set(self, m, now_s: float) -> None:
        name = _param_name(m.param_id)
        spec = self._param_specs.get(name)
        if spec is None:
            self.counters.params_unknown += 1
            self.out.statustext(MAV.MAV_SEVERITY_WARNING, f"Param {name[:16]} unknown", now_s)
            return
        value = m.param_value
        if spec.param_type == PARAM_TYPE_INT32:
            if m.param_type == PARAM_TYPE_INT32 and self.flavour == "px4":  # bytewise encoding
                value = float(struct.unpack("<i", struct.pack("<f", value))[0])
        ok = (
            not spec.read_only
            and math.isfinite(value)
            and spec.min_value <= value <= spec.max_value
            and (spec.param_type != PARAM_TYPE_INT32 or value == int(value))
        )
        if ok:
            self.params[name] = float(value)
            self.counters.params_set += 1
        else:
            self.counters.params_rejected += 1
            self.out.statustext(MAV.MAV_SEVERITY_WARNING, f"Param {name} rejected: out of range", now_s)
        self._send_param(self._param_names.index(name))


def _is_int(x: float) -> bool:
    return x == x and math.isfinite(x) and float(x).is_integer()


def _param_name(pid) -> str:
    if isinstance(pid, (bytes, bytearray)):
        pid = pid.split(b"\x00", 1)[0].decode("ascii", "replace")
    return str(pid).split("\x00", 1)[0]
