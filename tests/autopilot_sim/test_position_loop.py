"""PX4's position loop above the velocity loop: a SET_POSITION_TARGET_LOCAL_NED with a position, a
velocity and an acceleration (a trajectory point) under the px4 profile, against its closed form."""

import math

import pytest
from apsim_helpers import Link
from pymavlink.dialects.v20 import common as M
from test_vehicle import SET_MODE, flying_px4

from autopilot_sim.profiles import PROFILES
from autopilot_sim.velocity_loop import constrain_xy, position_loop_velocity

POS_VEL_ACC_MASK = 0x800  # position + velocity + acceleration + yaw
G = PROFILES["px4"].loop


def test_position_loop_is_p_times_the_error_plus_the_feedforward():
    assert G.pos_p_xy == 0.95 and G.pos_p_z == 1.0  # PX4's MPC_XY_P, MPC_Z_P defaults
    v = position_loop_velocity((1.0, 2.0, -20.0), (3.0, 1.0, -19.5), (1.0, 0.5, 0.0), G, 10.0, 3.0, 1.5)
    assert v == pytest.approx((0.95 * 2.0 + 1.0, 0.95 * -1.0 + 0.5, 1.0 * 0.5))
    # the vertical part within the climb / descent limits
    assert position_loop_velocity((0, 0, 0), (0, 0, -10.0), (0, 0, 0), G, 10.0, 3.0, 1.5)[2] == -3.0
    assert position_loop_velocity((0, 0, -20), (0, 0, -10.0), (0, 0, 0), G, 10.0, 3.0, 1.5)[2] == 1.5


def test_the_position_part_has_priority_within_the_speed_limit():
    assert constrain_xy((3.0, 0.0), (1.0, 1.0), 10.0) == (4.0, 1.0)  # within the limit: the sum
    assert constrain_xy((12.0, 0.0), (0.0, 5.0), 10.0) == pytest.approx((10.0, 0.0))  # beyond: v0 alone
    vn, ve = constrain_xy((6.0, 0.0), (0.0, 10.0), 10.0)  # as much feedforward as the limit leaves
    assert (vn, ve) == pytest.approx((6.0, 8.0))


def offboard_trajectory(link: Link, point_of_t, seconds: float) -> None:
    """Stream the trajectory point (n, e, d, vn, ve, vd, an, ae, ad) of the vehicle time at 20 Hz."""

    def stream(lk):
        if round(lk.t * 100) % 5 == 0:
            lk.send(
                lk.enc.set_position_target_local_ned_encode(
                    int(lk.t * 1000), 1, 1, 1, POS_VEL_ACC_MASK, *point_of_t(lk.t), 0, 0
                )
            )

    stream(link)
    if link.v.mode_name != "OFFBOARD":
        assert link.command(SET_MODE, 129, 6, 0).result == M.MAV_RESULT_ACCEPTED
    link.run(seconds, each=stream)


def test_px4_velocity_command_of_a_trajectory_point_is_the_closed_form():
    link = flying_px4(vehicle_profile="px4")
    n0, e0, d0 = link.v.pos_ned_m
    offboard_trajectory(link, lambda t: (n0 + 2.0, e0 - 1.0, d0, 0.5, 0.25, 0.0, 0.0, 0.0, 0.0), 1.5)
    c = link.v.commander
    assert (
        link.v.mode_name == "OFFBOARD"
        and c._sp.kind == "position"
        and c._sp.vn == 0.5
        and link.v.counters.bad_setpoints == 0
    )
    est, sp = c.estimate, c._sp  # the setpoint as received (MAVLink floats)
    assert sp.n == pytest.approx(n0 + 2.0, abs=1e-5)
    vn, ve, vd, _ = c._velocity_command(link.t, 0.01)
    assert vn == pytest.approx(0.95 * (sp.n - est.n_m) + 0.5, abs=1e-12)  # on the estimate, not the truth
    assert ve == pytest.approx(0.95 * (sp.e - est.e_m) + 0.25, abs=1e-12)
    assert vd == pytest.approx(1.0 * (sp.d - est.d_m), abs=1e-12)
    assert (est.n_m, est.e_m) != (link.v.pos_ned_m[0], link.v.pos_ned_m[1])


@pytest.mark.parametrize("profile", ["ideal", "px4"])
def test_a_moving_trajectory_is_tracked_without_drift(profile):
    """A trajectory at 2 m/s north started 1.5 m ahead of the vehicle: the position loop closes the gap
    (the velocity loop alone would keep it) and the vehicle then stays on the moving point."""
    link = flying_px4(vehicle_profile=profile)
    n0, e0, d0 = link.v.pos_ned_m
    t0 = link.t
    point = lambda t: (n0 + 1.5 + 2.0 * (t - t0), e0, d0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    offboard_trajectory(link, point, 8.0)
    assert link.v.mode_name == "OFFBOARD"
    n_sp = point(link.t)[0]
    assert abs(link.v.pos_ned_m[0] - n_sp) < 0.3, (profile, link.v.pos_ned_m[0] - n_sp)
    assert link.v.vel_ned_m_s[0] == pytest.approx(2.0, abs=0.15)
    assert math.hypot(link.v.pos_ned_m[1] - e0, link.v.pos_ned_m[2] - d0) < 0.3
