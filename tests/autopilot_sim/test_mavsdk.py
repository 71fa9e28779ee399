"""MAVSDK-Python 4.x as the client (real time, speed-up 1)."""

import asyncio

import pytest

from autopilot_sim import AutopilotSim, SimConfig, VehicleConfig

mavsdk = pytest.importorskip("mavsdk")
# noqa E402 below: these imports must follow importorskip, so that the module skips where mavsdk is missing.
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

VEL_TOL_M_S = 0.3  # telemetry velocity must be within this of the command after settling
SETTLE_S = {"ideal": 2.5, "px4": 4.5, "ardupilot": 5.5}
"""ideal: > 5 tau plus the accel-limited ramp; px4: PX4's velocity PID (90 % in 1.1 s, then its integral's
overshoot decays); ardupilot: the jerk-limited shaper first (90 % of a 5 m/s step in 2.4 s)."""


async def _wait_for(pred, timeout_s, what):
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        if await pred():
            return
        await asyncio.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.mark.timeout(120)
@pytest.mark.parametrize("profile", ["ideal", "px4", "ardupilot"])
def test_mavsdk_full_flight(port_base, profile):
    listen, remote = port_base
    vehicle = VehicleConfig(vehicle_profile=profile)
    sim = AutopilotSim(SimConfig(count=1, listen_base_port=listen, remote_base_port=remote, vehicle=vehicle))
    with sim:
        asyncio.run(_flight(sim, remote, SETTLE_S[profile]))
        assert sim.wait_sim_time(sim.sim_time_s + 0.2)
    c = sim.counters(0)
    assert c["auto_disarms"] == 1
    assert c["commands_denied"] == 0 and c["commands_unsupported"] == 0


async def _flight(sim, remote, settle_s):
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as drone:
        await drone.add_any_connection(f"udpin://0.0.0.0:{remote}")
        system = await drone.first_autopilot(10.0)
        assert system is not None, "MAVSDK found no autopilot"
        assert await system.get_system_id() == 1
        tel = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)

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
        await action.arm()

        async def armed():
            return await tel.armed()

        await _wait_for(armed, 3, "armed")
        await action.takeoff()

        async def at_takeoff_alt():
            p = await tel.position()
            return p.relative_altitude_m > 2.3

        await _wait_for(at_takeoff_alt, 8, "takeoff altitude (MIS_TAKEOFF_ALT 2.5 m)")
        assert abs(sim.truth(0).pos_ned_m[2] + 2.5) < 0.3

        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.start()

        async def in_offboard():
            return sim.truth(0).mode == "OFFBOARD"

        await _wait_for(in_offboard, 3, "OFFBOARD in the heartbeat")
        await offboard.set_velocity_ned(VelocityNedYaw(2.0, 1.0, 0.0, 90.0))
        await asyncio.sleep(settle_s)
        v = await tel.velocity_ned()
        assert abs(v.north_m_s - 2.0) < VEL_TOL_M_S, v
        assert abs(v.east_m_s - 1.0) < VEL_TOL_M_S, v
        assert abs(v.down_m_s) < VEL_TOL_M_S, v
        truth = sim.truth(0)
        assert truth.pos_ned_m[0] > 2.0 and truth.pos_ned_m[1] > 1.0
        await offboard.stop()

        async def hold():
            return sim.truth(0).mode == "AUTO.LOITER"

        await _wait_for(hold, 3, "Hold after offboard.stop()")
        await action.land()

        async def disarmed():
            return not await tel.armed()

        await _wait_for(disarmed, 12, "auto-disarm after landing")
        assert sim.truth(0).landed_state == "ON_GROUND"
        assert sim.truth(0).pos_ned_m[2] == 0.0


@pytest.mark.timeout(90)
def test_five_vehicles_each_client_sees_only_its_own_system(port_base):
    listen, remote = port_base
    with AutopilotSim(SimConfig(count=5, listen_base_port=listen, remote_base_port=remote)) as sim:
        seen = asyncio.run(_five(remote))
        assert sim.sim_time_s > 1.0
    assert seen == [[1], [2], [3], [4], [5]]


async def _five(remote):
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    drones = [Mavsdk(cfg) for _ in range(5)]
    try:
        for i, d in enumerate(drones):
            await d.add_any_connection(f"udpin://0.0.0.0:{remote + i}")
        systems = await asyncio.gather(*(d.first_autopilot(10.0) for d in drones))
        assert all(s is not None for s in systems)
        await asyncio.sleep(2.0)  # time for any stray system to show up
        out = []
        for d in drones:
            ids = sorted([await s.get_system_id() for s in await d.get_systems()])
            out.append(ids)
        return out
    finally:
        for d in drones:
            d.destroy()
