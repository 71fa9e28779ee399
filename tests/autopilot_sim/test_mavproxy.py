"""MAVProxy (the real `mavproxy.py`, headless) as the client, plus the SYS_STATUS geofence bits it reads.

MAVProxy runs as a subprocess with its interactive shell on a pipe: commands are written to its stdin
one at a time, as a user would type them, and its console output is read back. No GUI module is
loaded (no --console, no --map), so it needs no wxPython. HOME points at the test's tmp dir so no
~/.mavproxyrc or startup script of the machine is run. Closing stdin ends MAVProxy (EOF).

`set param_ftp 0`: MAVProxy first tries to fetch parameters over MAVFTP, which the simulator does not
implement; without this it waits ~12 s for the FTP timeout before falling back to PARAM_REQUEST_LIST.

Known MAVProxy 1.8 / pymavlink 2.4 limitation: `mode NAME` is broken against a PX4 autopilot (pymavlink's
set_mode_px4 is handed px4_map's tuple and fails with "required argument is not a float"), so the PX4 test
changes mode with `long DO_SET_MODE ...`, which is what `mode` would have sent.
"""

import math
import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time

import pytest
from apsim_helpers import Link
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from autopilot_sim import PARAM_SPECS, AutopilotSim, SimConfig, Vehicle, VehicleConfig


def _mavproxy_exe():
    exe = os.path.join(os.path.dirname(sys.executable), "mavproxy.py")
    return exe if os.path.exists(exe) else shutil.which("mavproxy.py")


needs_mavproxy = pytest.mark.skipif(_mavproxy_exe() is None, reason="MAVProxy is not installed")


# Every wait below ends as soon as its line or state shows up; the slack only keeps a MAVProxy process
# that a busy machine slows (pytest-xdist's other worker beside training runs) from failing the test:
# "AP: Armed by external command" once came, but the "ARMED" line not within 3 s.
LOAD_SLACK = 3.0


class MavProxy:
    """A headless mavproxy.py on a pipe. ``send`` types a command; ``expect`` waits for console output."""

    def __init__(self, remote_port, state_dir, logfile="flight.tlog"):
        env = dict(os.environ, PYTHONUNBUFFERED="1", HOME=str(state_dir), MAVLINK20="1")
        env.pop("DISPLAY", None)
        self.state_dir = str(state_dir)
        self.tlog = os.path.join(self.state_dir, logfile)
        self.lines = []
        self._q = queue.Queue()
        self.p = subprocess.Popen(
            [
                sys.executable,
                _mavproxy_exe(),
                f"--master=udpin:127.0.0.1:{remote_port}",
                f"--state-basedir={self.state_dir}",
                f"--logfile={logfile}",
                "--cmd=set param_ftp 0",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            cwd=self.state_dir,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.p.stdout:
            self._q.put(line.rstrip("\n"))
        self._q.put(None)

    def send(self, cmd):
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()

    def expect(self, pattern, timeout_s=5.0):
        """The first new console line matching ``pattern`` (regex); AssertionError with the output if none."""
        rx = re.compile(pattern)
        timeout_s *= LOAD_SLACK
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                break
            try:
                line = self._q.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                raise AssertionError(f"MAVProxy exited waiting for {pattern!r}:\n" + "\n".join(self.lines[-40:]))
            self.lines.append(line)
            if rx.search(line):
                return line
        raise AssertionError(
            f"no MAVProxy output matching {pattern!r} in {timeout_s} s:\n" + "\n".join(self.lines[-40:])
        )

    def close(self):
        """EOF on stdin ends MAVProxy; returns all of its console output."""
        try:
            self.p.stdin.close()
        except OSError:
            pass
        try:
            self.p.wait(10)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait(5)
        self._reader.join(5)
        while True:
            try:
                line = self._q.get_nowait()
            except queue.Empty:
                break
            if line is not None:
                self.lines.append(line)
        return "\n".join(self.lines)


def _wait_truth(sim, pred, timeout_s, what):
    timeout_s *= LOAD_SLACK
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        t = sim.truth(0)
        if pred(t):
            return t
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}: {sim.truth(0)}")


def _climb(sim, target_alt_m, timeout_s):
    """Sample the true altitude until it passes target; returns the samples (they must be rising)."""
    alts = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        alts.append(-sim.truth(0).pos_ned_m[2])
        if alts[-1] > target_alt_m:
            return alts
        time.sleep(0.25)
    raise AssertionError(f"no climb to {target_alt_m} m in {timeout_s} s: {alts}")


def _read_tlog(path):
    """What pymavlink reads back from a tlog: the vehicle's modes in order, armed seen, max relative
    altitude, the GCS's commands and the vehicle's acks."""
    mlog = mavutil.mavlink_connection(path)
    modes, armed, max_alt, cmds, acks = [], False, 0.0, [], []
    while True:
        m = mlog.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT", "COMMAND_LONG", "COMMAND_ACK"])
        if m is None:
            break
        t, src = m.get_type(), m.get_srcSystem()
        if t == "HEARTBEAT" and src == 1:
            mode = mavutil.mode_string_v10(m)
            if not modes or modes[-1] != mode:
                modes.append(mode)
            armed |= bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        elif t == "GLOBAL_POSITION_INT" and src == 1:
            max_alt = max(max_alt, m.relative_alt / 1000.0)
        elif t == "COMMAND_LONG" and src == 255:
            cmds.append(m.command)
        elif t == "COMMAND_ACK" and src == 1:
            acks.append((m.command, m.result))
    mlog.close()
    return modes, armed, max_alt, cmds, acks


@needs_mavproxy
@pytest.mark.timeout(90)
def test_mavproxy_flies_ardupilot_guided_takeoff_and_land(port_base, tmp_path):
    listen, remote = port_base
    sim = AutopilotSim(
        SimConfig(count=1, vehicle=VehicleConfig(flavour="ardupilot"), listen_base_port=listen, remote_base_port=remote)
    )
    with sim:
        mp = MavProxy(remote, tmp_path)
        try:
            mp.expect(r"Detected vehicle 1:1", 15)
            mp.expect(r"Mode STABILIZE", 5)  # heartbeat decoded as ArduCopter
            mp.expect(rf"Received {len(PARAM_SPECS)} parameters", 10)  # PARAM_REQUEST_LIST
            mp.send("param set MPC_LAND_SPEED 2.0")  # faster landing; checks PARAM_SET through MAVProxy
            _wait_truth(sim, lambda t: sim.vehicles[0].params["MPC_LAND_SPEED"] == 2.0, 5, "PARAM_SET")

            mp.send("mode GUIDED")
            mp.expect(r"DO_SET_MODE: ACCEPTED", 5)
            mp.expect(r"Mode GUIDED", 3)
            assert sim.truth(0).mode == "GUIDED"
            mp.send("arm throttle")
            mp.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", 5)
            mp.expect(r"^ARMED", 3)
            assert sim.truth(0).armed
            mp.send("takeoff 5")
            mp.expect(r"NAV_TAKEOFF: ACCEPTED", 5)
            alts = _climb(sim, 4.7, 10)
            assert len(alts) >= 4 and all(b >= a for a, b in zip(alts, alts[1:])), alts
            _wait_truth(
                sim, lambda t: abs(t.pos_ned_m[2] + 5.0) < 0.2 and t.landed_state == "IN_AIR", 5, "hover at 5 m"
            )
            assert sim.truth(0).mode == "GUIDED"

            mp.send("mode LAND")
            mp.expect(r"Mode LAND", 3)
            _wait_truth(sim, lambda t: t.landed_state == "ON_GROUND", 8, "touchdown")
            mp.expect(r"^DISARMED", 5)  # COM_DISARM_LAND after touchdown
            assert not sim.truth(0).armed and sim.truth(0).pos_ned_m[2] == 0.0
        finally:
            out = mp.close()
    c = sim.counters(0)
    assert c["commands_denied"] == 0 and c["commands_unsupported"] == 0 and c["commands_failed"] == 0, c
    assert c["params_set"] == 1 and c["auto_disarms"] == 1
    assert "fence breach" not in out, out  # SYS_STATUS geofence health (see the test below)
    assert "Traceback" not in out and "ERROR in command" not in out, out

    # MAVProxy's own tlog, read back with pymavlink
    assert os.path.exists(mp.tlog), os.listdir(tmp_path)
    modes, armed, max_alt, cmds, acks = _read_tlog(mp.tlog)
    assert modes == ["STABILIZE", "GUIDED", "LAND"], modes
    assert armed and 4.7 < max_alt < 5.5, (armed, max_alt)
    for cmd in (M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF):
        assert cmd in cmds, cmds  # MAVProxy logs what it sent too
        assert (cmd, M.MAV_RESULT_ACCEPTED) in acks, acks


@needs_mavproxy
@pytest.mark.timeout(90)
def test_mavproxy_px4_modes_arm_takeoff_land(port_base, tmp_path):
    listen, remote = port_base
    vcfg = VehicleConfig(flavour="px4")
    sim = AutopilotSim(SimConfig(count=1, vehicle=vcfg, listen_base_port=listen, remote_base_port=remote))
    with sim:
        mp = MavProxy(remote, tmp_path)
        try:
            mp.expect(r"Detected vehicle 1:1", 15)
            mp.expect(r"Mode LOITER", 5)  # PX4 AUTO.LOITER, from custom_mode main 4 sub 3
            mp.send("arm throttle")
            mp.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", 5)
            mp.expect(r"^ARMED", 3)
            # PX4 reads NAV_TAKEOFF param7 as AMSL: 4 m above home
            mp.send(f"takeoff {vcfg.home_alt_m + 4.0:.1f}")
            mp.expect(r"NAV_TAKEOFF: ACCEPTED", 5)
            mp.expect(r"Mode TAKEOFF", 3)
            alts = _climb(sim, 2.0, 6)
            assert all(b >= a for a, b in zip(alts, alts[1:])), alts
            # AUTO.LAND: DO_SET_MODE(custom | auto flags, main 4, sub 6), as `mode LAND` should send
            mp.send("long DO_SET_MODE 29 4 6")
            mp.expect(r"DO_SET_MODE: ACCEPTED", 5)
            mp.expect(r"Mode LAND", 3)
            t = _wait_truth(sim, lambda t: t.vel_ned_m_s[2] > 0.3, 3, "descent")
            assert t.mode == "AUTO.LAND"
        finally:
            out = mp.close()
    assert "fence breach" not in out and "Traceback" not in out, out
    modes, armed, max_alt, cmds, acks = _read_tlog(mp.tlog)
    assert modes[:3] == ["LOITER", "TAKEOFF", "LAND"], modes
    assert armed and max_alt > 2.0


def _sys_status_fence_bits(link):
    s = link.last("SYS_STATUS")
    g = M.MAV_SYS_STATUS_GEOFENCE
    return (
        bool(s.onboard_control_sensors_present & g),
        bool(s.onboard_control_sensors_enabled & g),
        bool(s.onboard_control_sensors_health & g),
    )


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_sys_status_geofence_bits(flavour):
    """MAVProxy's fence module says "fence breach" whenever SYS_STATUS's GEOFENCE health bit is clear,
    present or not. Like ArduPilot, the sim now reports the fence present and enabled when GF_ACTION is
    not 0, and healthy unless it is breached."""
    link = Link(Vehicle(0, VehicleConfig(flavour=flavour, geofence_north_m=(-3.0, 3.0))))
    link.run(0.3)
    assert _sys_status_fence_bits(link) == (True, True, True)
    # fly north out of the 3 m fence: unhealthy while outside, then Hold brings it back inside
    if flavour == "ardupilot":
        assert link.command(176, 129, 4).result == 0  # GUIDED
    assert link.command(400, 1).result == 0
    assert link.command(22, *([math.nan] * 6 + [2.0 if flavour == "ardupilot" else math.nan])).result == 0
    link.run(4.0)

    def stream(lk):
        lk.setpoint_velocity(4.0, 0.0, 0.0)

    link.setpoint_velocity(4.0, 0.0, 0.0)
    if flavour == "px4":
        link.run(1.2, each=stream)
        assert link.command(176, 129, 6, 0).result == 0  # OFFBOARD
    health = []
    for _ in range(25):
        link.run(0.1, each=stream if link.v.mode.behaviour in ("offboard", "guided") else None)
        health.append((link.v.pos_ned_m[0] > 3.2, _sys_status_fence_bits(link)[2]))
    assert link.v.counters.geofence_breaches == 1
    assert (True, False) in health and (True, True) not in health, health  # outside: health bit clear
    # DO_REPOSITION back to home (Hold's own target is on the boundary): healthy again once inside
    cfg = link.v.config
    assert (
        link.command(
            192, -1, 0, 0, math.nan, cfg.home_lat_deg * 1e7, cfg.home_lon_deg * 1e7, cfg.home_alt_m + 2.5
        ).result
        == 0
    )
    link.run(4.0)
    assert link.v.pos_ned_m[0] < 1.0 and _sys_status_fence_bits(link) == (True, True, True)
    # GF_ACTION 0: no fence, reported absent (and healthy)
    off = Link(Vehicle(0, VehicleConfig(flavour=flavour, geofence_action=0)))
    off.run(0.3)
    assert _sys_status_fence_bits(off) == (False, False, True)
