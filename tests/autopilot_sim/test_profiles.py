"""The vehicle profiles: the px4 profile's velocity loop against its closed form, the acceleration
feedforward of a SET_POSITION_TARGET_LOCAL_NED under every profile, the seeded estimate, and the one
response function the env and the sim share."""

import dataclasses
import math

import numpy as np
import pytest
from apsim_helpers import Link
from pymavlink.dialects.v20 import common as M
from test_vehicle import SET_MODE, flying_px4

from autopilot_sim import Vehicle, VehicleConfig
from autopilot_sim.model import ModelLimits, PointMassState, step_accel
from autopilot_sim.profiles import PROFILES, VelocityLoop
from autopilot_sim.velocity_loop import LoopState, loop_accel
from uavlink.world import core, dynamics
from uavlink.world.params import WorldParams

DT = 0.01
LIM = ModelLimits(0.3, 5.0, 30.0, 3.0, 1.5, math.radians(120.0))
VEL_ACC_MASK = 0x807  # velocity + acceleration + yaw


def fly_loop(g: VelocityLoop, cmd_of_t, ff_of_t, seconds: float) -> list[tuple[float, float, float]]:
    """Step the px4 velocity loop on a flying point mass with true-state feedback: (t, vn, an) per tick."""
    s, st = PointMassState(), LoopState()
    s.d_m, s.on_ground = -20.0, False
    out = []
    for k in range(int(round(seconds / DT))):
        t = k * DT
        an, ae, ad = loop_accel(st, s.vel_ned_m_s, cmd_of_t(t), ff_of_t(t), g, DT)
        step_accel(s, an, ae, ad, math.nan, LIM, DT)
        out.append((t + DT, s.vn_m_s, an))
    return out


def test_px4_step_response_is_the_first_order_closed_form():
    g = dataclasses.replace(VelocityLoop(), i_xy=0.0, d_xy=0.0)  # the proportional loop alone
    step = 5.0  # 1.8 * 5 = 9 m/s^2 < the 9.81 tilt limit: no saturation
    for t, v, _ in fly_loop(g, lambda t: (step, 0.0, 0.0), lambda t: (0.0, 0.0, 0.0), 3.0):
        n = round(t / DT)
        assert v == pytest.approx(step * (1.0 - (1.0 - g.p_xy * DT) ** n), abs=1e-9)
        assert v == pytest.approx(step * (1.0 - math.exp(-g.p_xy * t)), abs=0.05)  # tau = 1/1.8 = 0.56 s


def test_px4_step_response_saturates_at_the_tilt_limit():
    g = PROFILES["px4"].loop
    assert g.accel_xy_max_m_s2 == pytest.approx(9.80665 * math.tan(math.radians(45.0)))
    out = fly_loop(g, lambda t: (20.0, 0.0, 0.0), lambda t: (0.0, 0.0, 0.0), 0.5)
    for t, v, a in out[:20]:  # 1.8 * (20 - v) > 9.81 for the first 0.5 s
        assert a == pytest.approx(g.accel_xy_max_m_s2, rel=1e-9)
        assert v == pytest.approx(g.accel_xy_max_m_s2 * t, rel=1e-9)


def test_px4_pure_feedforward_gives_that_acceleration():
    a_ff = 2.0
    cmd = lambda t: (a_ff * t, 0.0, 0.0)  # the reference integrates the feedforward
    ff = lambda t: (a_ff, 0.0, 0.0)
    no_d = dataclasses.replace(VelocityLoop(), d_xy=0.0)
    for _, _, a in fly_loop(no_d, cmd, ff, 2.0):
        assert a == pytest.approx(a_ff, abs=1e-9)  # no tracking error ever builds up
    # PX4's D term acts on the measured acceleration, so it holds part of the feedforward back at first;
    # the integrator then restores it
    out = fly_loop(PROFILES["px4"].loop, cmd, ff, 8.0)
    assert out[0][2] == pytest.approx(a_ff, abs=1e-9)
    assert out[-1][2] == pytest.approx(a_ff, rel=0.01)
    assert out[-1][1] == pytest.approx(a_ff * 8.0, abs=0.3)


def test_vertical_limits_are_pxs_thrust_limits():
    g = PROFILES["px4"].loop
    out_up = loop_accel(LoopState(), (0.0, 0.0, 0.0), (0.0, 0.0, -30.0), (0.0, 0.0, 0.0), g, DT)
    out_dn = loop_accel(LoopState(), (0.0, 0.0, 0.0), (0.0, 0.0, 30.0), (0.0, 0.0, 0.0), g, DT)
    assert out_up[2] == pytest.approx(-9.80665) and out_dn[2] == pytest.approx(9.80665 * (1 - 0.12 / 0.5))


@pytest.mark.parametrize("profile", ["ideal", "px4", "ardupilot"])
def test_acceleration_feedforward_setpoints_are_accepted_and_flown(profile):
    link = flying_px4(vehicle_profile=profile)
    ff = 1.5

    def stream(lk):
        if round(lk.t * 100) % 5 == 0:  # 20 Hz: the command ramps at ff, the feedforward is ff
            v = min(ff * max(lk.t - t0, 0.0), 3.0)
            a = ff if lk.t >= t0 and v < 3.0 else 0.0
            lk.send(
                lk.enc.set_position_target_local_ned_encode(
                    int(lk.t * 1000), 1, 1, 1, VEL_ACC_MASK, 0, 0, 0, v, 0, 0, a, 0, 0, 0, 0
                )
            )

    t0 = link.t + 1.5
    stream(link)
    assert link.command(SET_MODE, 129, 6, 0).result == M.MAV_RESULT_ACCEPTED
    link.run(1.5, each=stream)
    assert link.v.mode_name == "OFFBOARD"
    assert link.v.counters.bad_setpoints == 0
    link.run(1.0, each=stream)
    assert link.v.commander._sp.an == pytest.approx(ff)
    v_mid = link.v.vel_ned_m_s[0]
    assert v_mid == pytest.approx(ff * (link.t - t0), abs=0.3)  # it follows the ramp, not a lag behind it
    link.run(4.0, each=stream)
    assert link.v.vel_ned_m_s[0] == pytest.approx(3.0, abs=0.15)


def test_partial_acceleration_mask_is_rejected():
    link = flying_px4()
    link.setpoint_velocity(1.0, 0.0, 0.0, mask=0x807 | 0x40)  # afx ignored, afy/afz used
    assert link.v.counters.bad_setpoints == 1


def test_px4_estimate_is_noisy_delayed_and_seeded():
    def run(seed):
        link = Link(Vehicle(0, VehicleConfig(vehicle_profile="px4", estimate_seed=seed)))
        link.run(2.0)
        return link, [(m.x, m.y, m.vx) for _, m in link.inbox if m.get_type() == "LOCAL_POSITION_NED"]

    a, pa = run(3)
    _, pb = run(3)
    _, pc = run(4)
    assert pa == pb and pa != pc  # deterministic per seed
    err = np.asarray([p[0] for p in pa[10:]])
    assert 0 < np.abs(err).max() < 0.5  # the vehicle sits at the origin: this is the estimate's error
    ideal = Link(Vehicle(0))
    ideal.run(1.0)
    assert all(m.x == 0.0 and m.vx == 0.0 for _, m in ideal.inbox if m.get_type() == "LOCAL_POSITION_NED")


def test_env_and_sim_share_one_response_function(monkeypatch):
    calls = []
    real = dynamics.response_accel

    def counting(*a, **k):
        calls.append(a[0].shape)
        return real(*a, **k)

    monkeypatch.setattr(dynamics, "response_accel", counting)
    p = WorldParams(response_tau_s=0.5)
    st = core.initial_state(np.asarray([1, 2], np.int64), p)
    core.step(st, np.ones((2, p.num_uavs, 2), np.float32), p)
    assert calls == [(2, p.num_uavs, 2)]
    loop_accel(LoopState(), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), PROFILES["px4"].loop, DT)
    assert calls[1:] == [(2,)]
