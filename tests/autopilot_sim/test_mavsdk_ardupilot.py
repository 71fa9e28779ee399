"""MAVSDK-Python 4.x flying the ArduCopter flavour (real time, speed-up 1).

MAVSDK drives ArduPilot differently from PX4 (see tests/autopilot_sim/captures/README.md):
takeoff() sets GUIDED and sends NAV_TAKEOFF with p7 = 2.0 m, offboard.start() sets GUIDED
again, offboard.stop() sets BRAKE (17). The commands the vehicle saw are compared with
the recorded MAVSDK 4.1 session against ArduCopter.
"""

import asyncio
import math
import os
import re
from pathlib import Path

import pytest
from pymavlink import mavutil

from autopilot_sim import AutopilotSim, SimConfig, VehicleConfig

mavsdk = pytest.importorskip("mavsdk")
# noqa E402 below: these imports must follow importorskip, so that the module skips where mavsdk is missing.
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

VEL_TOL_M_S = 0.3
CAPTURE = str(Path(__file__).parent / "captures" / "mavsdk-4.1-ardupilot-flight.commands.txt")
# commands that ask for data, which MAVSDK sends (and resends) on its own schedule
QUERY_COMMANDS = {
    "MAV_CMD_REQUEST_MESSAGE",
    "MAV_CMD_SET_MESSAGE_INTERVAL",
    "MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES",
    "MAV_CMD_GET_MESSAGE_INTERVAL",
}


async def _wait_for(pred, timeout_s, what):
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        if await pred():
            return
        await asyncio.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _norm(x):
    return "nan" if isinstance(x, float) and math.isnan(x) else float(x)


def _capture_commands(queries=False):
    """[(command name, params)] of the action commands in the capture, in order (or of the queries)."""
    out = []
    with open(CAPTURE) as f:
        for line in f:
            m = re.search(r"COMMAND_LONG (\w+) params=\[([^\]]*)\]", line)
            if m and (m.group(1) in QUERY_COMMANDS) == queries:
                params = [_norm(float(x.strip().strip("'"))) for x in m.group(2).split(",")]
                out.append((m.group(1), params))
    return out


def _commands_seen(tlog_path, queries=False):
    """[(command name, params)] of the client's action COMMAND_LONGs (or queries) in the sim's tlog,
    resends collapsed."""
    out = []
    mlog = mavutil.mavlink_connection(tlog_path)
    while True:
        m = mlog.recv_match(type="COMMAND_LONG")
        if m is None:
            break
        if m.get_srcSystem() != 245:
            continue
        name = mavutil.mavlink.enums["MAV_CMD"][m.command].name
        if (name in QUERY_COMMANDS) != queries:
            continue
        item = (name, [_norm(getattr(m, f"param{i}")) for i in range(1, 8)])
        if m.confirmation > 0 and out and out[-1] == item:
            continue  # a MAVSDK resend (confirmation counts up)
        out.append(item)
    mlog.close()
    return out


@pytest.mark.timeout(120)
def test_mavsdk_ardupilot_flight(port_base, tmp_path):
    listen, remote = port_base
    sim = AutopilotSim(
        SimConfig(
            count=1,
            vehicle=VehicleConfig(flavour="ardupilot"),
            listen_base_port=listen,
            remote_base_port=remote,
            tlog_dir=str(tmp_path),
        )
    )
    with sim:
        modes = asyncio.run(_flight(sim, remote))
        assert sim.wait_sim_time(sim.sim_time_s + 0.2)
    c = sim.counters(0)
    assert c["auto_disarms"] == 1
    assert c["commands_denied"] == 0 and c["commands_unsupported"] == 0 and c["commands_failed"] == 0, c
    assert c["bad_setpoints"] == 0 and c["setpoints_accepted"] > 20
    # MAVSDK's flight-mode telemetry decoded the ArduCopter custom_mode: STABILIZE, GUIDED, BRAKE, LAND
    assert modes == ["STABILIZED", "OFFBOARD", "HOLD", "LAND"], modes

    if not os.path.exists(CAPTURE):
        pytest.skip("flight passed; capture not available for the command comparison")
    tlog = str(tmp_path / "vehicle-0.tlog")
    seen = _commands_seen(tlog)
    assert seen == _capture_commands(), seen
    # the recorded client's queries (AUTOPILOT_VERSION, HOME_POSITION, the 245 interval) all came too
    queries = {(n, tuple(p)) for n, p in _commands_seen(tlog, queries=True)}
    assert {(n, tuple(p)) for n, p in _capture_commands(queries=True)} <= queries, queries


async def _flight(sim, remote):
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    modes = []
    async with Mavsdk(cfg) as drone:
        await drone.add_any_connection(f"udpin://0.0.0.0:{remote}")
        system = await drone.first_autopilot(10.0)
        assert system is not None, "MAVSDK found no autopilot"
        assert await system.get_system_id() == 1
        tel = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)

        async def note_mode():
            m = (await tel.flight_mode()).name
            if not modes or modes[-1] != m:
                modes.append(m)

        async def healthy():
            h = await tel.health()
            return (
                h.is_gyrometer_calibration_ok
                and h.is_accelerometer_calibration_ok
                and h.is_magnetometer_calibration_ok
                and h.is_local_position_ok
                and h.is_global_position_ok
                and h.is_home_position_ok
                and h.is_armable
            )

        await _wait_for(healthy, 10, "health all ok")
        await note_mode()
        assert sim.truth(0).mode == "STABILIZE"
        await action.arm()

        async def armed():
            return await tel.armed()

        await _wait_for(armed, 3, "armed")
        await action.takeoff()  # GUIDED, then NAV_TAKEOFF p7 = 2.0

        async def at_takeoff_alt():
            await note_mode()
            p = await tel.position()
            return p.relative_altitude_m > 1.8

        await _wait_for(at_takeoff_alt, 8, "takeoff altitude (MAVSDK's ArduPilot default 2.0 m)")
        assert sim.truth(0).mode == "GUIDED"
        await asyncio.sleep(0.5)
        assert abs(sim.truth(0).pos_ned_m[2] + 2.0) < 0.2, sim.truth(0)

        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.start()  # ArduCopter: DO_SET_MODE GUIDED
        await note_mode()
        assert sim.truth(0).mode == "GUIDED"
        await offboard.set_velocity_ned(VelocityNedYaw(1.5, -1.0, 0.0, 45.0))
        await asyncio.sleep(2.5)  # > 5 tau plus the accel-limited ramp
        await note_mode()
        v = await tel.velocity_ned()
        assert abs(v.north_m_s - 1.5) < VEL_TOL_M_S, v
        assert abs(v.east_m_s + 1.0) < VEL_TOL_M_S, v
        assert abs(v.down_m_s) < VEL_TOL_M_S, v
        truth = sim.truth(0)
        assert truth.pos_ned_m[0] > 1.5 and truth.pos_ned_m[1] < -1.0, truth
        assert abs(truth.yaw_rad - math.radians(45.0)) < 0.1, truth
        await offboard.stop()  # ArduCopter: DO_SET_MODE BRAKE (17)

        async def braked():
            await note_mode()
            t = sim.truth(0)
            return t.mode == "BRAKE" and math.hypot(t.vel_ned_m_s[0], t.vel_ned_m_s[1]) < 0.2

        await _wait_for(braked, 4, "BRAKE and stopped after offboard.stop()")
        await action.land()

        async def disarmed():
            await note_mode()
            return not await tel.armed()

        await _wait_for(disarmed, 12, "auto-disarm after landing")
        t = sim.truth(0)
        assert t.landed_state == "ON_GROUND" and t.pos_ned_m[2] == 0.0 and t.mode == "LAND", t
    return modes
