"""The Vehicle state machine, with no socket: bytes and a manual sim clock."""

import math

import pytest
from apsim_helpers import NAN, Link, px4_mode
from pymavlink.dialects.v20 import common as M

from autopilot_sim import Vehicle, VehicleConfig

ARM, TAKEOFF, LAND, RTL, SET_MODE = 400, 22, 21, 20, 176
LOITER = px4_mode(4, 3)
OFFBOARD = px4_mode(6)


def flying_px4(**cfg):
    link = Link(Vehicle(0, VehicleConfig(**cfg)))
    assert link.command(ARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert link.command(TAKEOFF, *([NAN] * 7)).result == M.MAV_RESULT_ACCEPTED
    link.run(4.0)
    assert link.v.mode_name == "AUTO.LOITER"
    assert abs(link.v.pos_ned_m[2] + 2.5) < 0.15
    return link


def test_heartbeat_encodes_px4_and_ardupilot_modes():
    px4 = Link(Vehicle(0))
    hb = px4.last("HEARTBEAT")
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.base_mode & 1 and not hb.base_mode & 128
    assert hb.custom_mode == LOITER
    ap = Link(Vehicle(2, VehicleConfig(flavour="ardupilot")))
    hb = ap.last("HEARTBEAT")
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 0
    assert hb.get_srcSystem() == 3 and hb.get_srcComponent() == 1
    assert ap.command(SET_MODE, 129, 4).result == M.MAV_RESULT_ACCEPTED
    ap.run(1.01)
    assert ap.last("HEARTBEAT").custom_mode == 4


def test_prearm_failure_is_denied_with_reason():
    link = Link(Vehicle(0))
    link.v.inject_fault("gps")
    link.run(0.3)
    assert not link.last("SYS_STATUS").onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    ack = link.command(ARM, 1)
    assert ack.result == M.MAV_RESULT_DENIED and ack.target_system == 245 and ack.target_component == 190
    assert any("Preflight Fail" in t for t in link.texts())
    assert not link.v.armed


def test_command_resend_is_idempotent():
    link = Link(Vehicle(0))
    link.command(ARM, 1)
    first = link.command(TAKEOFF, *([NAN] * 7))
    link.run(0.3)  # now in the air: a fresh takeoff would be denied
    assert link.v.landed_state_name == "TAKEOFF"
    again = link.command(TAKEOFF, *([NAN] * 7), confirmation=1)
    assert first.result == again.result == M.MAV_RESULT_ACCEPTED
    assert link.v.counters.command_resends == 1
    link.run(2.0)
    fresh = link.command(TAKEOFF, *([NAN] * 7))
    assert fresh.result == M.MAV_RESULT_DENIED


def test_offboard_entry_needs_a_setpoint_stream():
    link = flying_px4()
    assert link.command(SET_MODE, 129, 6, 0).result == M.MAV_RESULT_DENIED
    assert any("Offboard denied" in t for t in link.texts())

    def stream(lk):
        if round(lk.t * 100) % 5 == 0:  # 20 Hz
            lk.setpoint_velocity(1.0, 0.0, 0.0)

    link.setpoint_velocity(1.0, 0.0, 0.0)
    assert link.command(SET_MODE, 129, 6, 0).result == M.MAV_RESULT_ACCEPTED
    link.run(0.9, each=stream)
    assert link.v.mode_name == "AUTO.LOITER"  # stream has not run for 1 s yet
    link.run(0.3, each=stream)
    assert link.v.mode_name == "OFFBOARD"
    link.run(2.0, each=stream)
    assert link.last("HEARTBEAT").custom_mode == OFFBOARD
    assert abs(link.v.vel_ned_m_s[0] - 1.0) < 0.05


def test_offboard_loss_hold_then_land_then_disarm():
    link = flying_px4()

    def stream(lk):
        lk.setpoint_velocity(0.5, 0.0, 0.0)

    link.setpoint_velocity(0.5, 0.0, 0.0)
    link.command(SET_MODE, 129, 6, 0)
    link.run(1.5, each=stream)
    assert link.v.mode_name == "OFFBOARD"
    t_stop = link.t
    link.run(1.05)  # COM_OF_LOSS_T = 1.0
    assert link.v.mode_name == "AUTO.LOITER"
    assert link.v.counters.offboard_losses == 1
    assert any("offboard control lost" in t for t in link.texts())
    link.run(t_stop + 1.0 + 5.0 + 0.05 - link.t)  # COM_FAIL_ACT_T = 5
    assert link.v.mode_name == "AUTO.LAND"
    link.run(8.0)
    assert not link.v.armed and link.v.landed_state_name == "ON_GROUND"
    assert link.v.counters.auto_disarms == 1


def test_preflight_auto_disarm():
    link = Link(Vehicle(0))
    link.command(ARM, 1)
    link.run(9.9)
    assert link.v.armed
    link.run(0.2)
    assert not link.v.armed


def test_ardupilot_guided_velocity_timeout_zeroes_velocity_and_stays_guided():
    link = Link(Vehicle(0, VehicleConfig(flavour="ardupilot")))
    link.command(SET_MODE, 129, 4)
    link.command(ARM, 1)
    assert link.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0).result == M.MAV_RESULT_ACCEPTED
    link.run(3.0)
    assert abs(link.v.pos_ned_m[2] + 2.0) < 0.15
    link.setpoint_velocity(1.0, 0.0, 0.0)
    link.run(2.9)
    assert abs(link.v.vel_ned_m_s[0] - 1.0) < 0.05
    link.run(2.0)
    assert link.v.counters.guided_timeouts == 1
    assert abs(link.v.vel_ned_m_s[0]) < 0.05 and link.v.mode_name == "GUIDED"


def test_geofence_breach_holds_with_statustext():
    link = flying_px4()

    def stream(lk):
        lk.setpoint_velocity(10.0, 0.0, 0.0)

    link.setpoint_velocity(10.0, 0.0, 0.0)
    link.command(SET_MODE, 129, 6, 0)
    link.run(10.0, each=stream)
    assert link.v.counters.geofence_breaches == 1
    assert link.v.mode_name == "AUTO.LOITER"
    assert any("Geofence" in t for t in link.texts())
    link.run(10.0)
    assert link.v.pos_ned_m[0] <= 60.5


def test_battery_drains_reports_and_warns():
    link = flying_px4(battery_capacity_mah=30.0)
    b0 = link.last("BATTERY_STATUS").battery_remaining
    link.run(5.0)
    assert link.last("BATTERY_STATUS").battery_remaining < b0
    assert link.last("SYS_STATUS").voltage_battery < 16800
    assert any("Low battery" in t for t in link.texts())


@pytest.mark.parametrize("vals", [(NAN, 0, 0), (math.inf, 0, 0), (0, -math.inf, 0), (500.0, 0, 0), (0, 0, 1e9)])
def test_bad_velocity_setpoints_are_rejected_and_never_move(vals):
    link = flying_px4()
    link.setpoint_velocity(0.0, 0.0, 0.0)
    link.command(SET_MODE, 129, 6, 0)

    def stream(lk):
        lk.setpoint_velocity(0.0, 0.0, 0.0)

    link.run(1.5, each=stream)
    assert link.v.mode_name == "OFFBOARD"
    p0 = link.v.pos_ned_m

    def bad(lk):
        lk.setpoint_velocity(*vals)

    link.run(0.5, each=bad)
    assert link.v.counters.bad_setpoints == 50
    assert max(abs(a - b) for a, b in zip(p0, link.v.pos_ned_m)) < 0.01
    assert any("Setpoint rejected" in t for t in link.texts())


def test_out_of_range_commands_and_unknown_commands():
    link = Link(Vehicle(0))
    assert link.command(ARM, 2).result == M.MAV_RESULT_DENIED
    assert link.command(ARM, NAN).result == M.MAV_RESULT_DENIED
    assert link.command(SET_MODE, 129, 99, 0).result == M.MAV_RESULT_DENIED
    assert link.command(SET_MODE, 129, 1, 0).result == M.MAV_RESULT_DENIED  # manual needs RC
    assert link.command(511, 30, NAN).result == M.MAV_RESULT_DENIED
    assert link.command(511, 99999, 1000).result == M.MAV_RESULT_UNSUPPORTED
    assert link.command(31000).result == M.MAV_RESULT_UNSUPPORTED
    assert link.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0).result == M.MAV_RESULT_DENIED  # not armed
    c = link.v.counters
    assert c.commands_denied == 6 and c.commands_unsupported == 2
    assert not link.v.armed


def test_messages_for_another_system_are_ignored():
    link = Link(Vehicle(0))
    link.clear()
    assert link.command(ARM, 1, target=7) is None
    assert link.v.counters.foreign_target == 1 and not link.v.armed


def test_command_flood_is_rejected():
    link = Link(Vehicle(0))
    results = [link.command(512, 148 + 0 * i, i).result for i in range(80)]
    assert results.count(M.MAV_RESULT_TEMPORARILY_REJECTED) == 30
    assert link.v.counters.commands_flood_rejected == 30
    link.run(1.1)
    assert link.command(512, 148).result == M.MAV_RESULT_ACCEPTED


def test_rtl_returns_home_and_lands():
    link = flying_px4()
    link.v.state.n_m = 20.0  # displace it (test-only poke of the truth)
    link.v._hold = (20.0, 0.0, -2.5)
    assert link.command(RTL).result == M.MAV_RESULT_ACCEPTED
    link.run(60.0)
    assert not link.v.armed
    assert abs(link.v.pos_ned_m[0]) < 0.6 and link.v.pos_ned_m[2] == 0.0


def test_same_inputs_give_identical_state():
    def run():
        link = flying_px4()
        link.setpoint_velocity(1.0, 0.5, -0.2)
        link.command(SET_MODE, 129, 6, 0)
        link.run(5.0, each=lambda lk: lk.setpoint_velocity(1.0, 0.5, -0.2))
        return link.v.truth()

    assert run() == run()
