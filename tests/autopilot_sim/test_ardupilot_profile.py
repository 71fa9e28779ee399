"""The ardupilot profile: its jerk-limited shaper against the closed form (the acceleration ramps at
the jerk limit up to the acceleration limit), the target velocity reached, a constant feedforward
passed through, and the shaped command flown by the velocity PID within ANGLE_MAX."""

import math

import pytest
from test_profiles import DT, fly_loop

from autopilot_sim.profiles import PROFILES, VelocityLoop
from autopilot_sim.velocity_loop import LoopState, loop_accel, shape_vel_accel, sqrt_controller

AP = PROFILES["ardupilot"].loop
ACC, JERK = 2.5, 5.0


def shape(v_target, a_target_of, seconds, v0=(0.0, 0.0)):
    """(t, v_n, a_n) of the shaper per tick from rest; ``a_target_of(v)`` the feedforward."""
    v, a, out = v0, (0.0, 0.0), []
    for k in range(int(round(seconds / DT))):
        v, a = shape_vel_accel(v, a, v_target(v), a_target_of(v), ACC, JERK, DT)
        out.append(((k + 1) * DT, v[0], a[0]))
    return out


def test_ardupilot_defaults():
    assert (AP.pos_p_xy, AP.p_xy, AP.i_xy, AP.d_xy) == (1.0, 2.0, 1.0, 0.5)
    assert AP.shape_accel_xy_m_s2 == ACC and AP.shape_jerk_xy_m_s3 == JERK
    assert AP.accel_xy_max_m_s2 == pytest.approx(9.80665 * math.tan(math.radians(30.0)))
    assert VelocityLoop().shape_accel_xy_m_s2 is None  # px4 flies its offboard command unshaped


def test_step_ramps_at_the_jerk_limit_then_holds_the_accel_limit():
    out = shape(lambda v: (5.0, 0.0), lambda v: (0.0, 0.0), 1.5)
    for t, v, a in out:
        if t <= ACC / JERK + 1e-9:  # 0.5 s of jerk-limited ramp: a = J t, v = sum of J k dt^2
            n = round(t / DT)
            assert a == pytest.approx(JERK * t, abs=1e-9)
            assert v == pytest.approx(JERK * DT * DT * n * (n + 1) / 2, abs=1e-9)
        else:
            assert a == pytest.approx(ACC, abs=1e-9)
    for (_, _, a0), (_, _, a1) in zip(out, out[1:]):
        assert abs(a1 - a0) <= JERK * DT + 1e-12


def test_step_reaches_the_target_within_the_limits_without_overshoot():
    out = shape(lambda v: (5.0, 0.0), lambda v: (0.0, 0.0), 6.0)
    prev = 0.0
    for _, v, a in out:
        assert abs(a) <= ACC + 1e-12 and abs(a - prev) <= JERK * DT + 1e-12
        assert v <= 5.0 + 0.01
        prev = a
    assert out[-1][1] == pytest.approx(5.0, abs=1e-3) and abs(out[-1][2]) < 1e-2


def test_constant_feedforward_comes_out_once_shaped():
    a_ff = 1.5
    # the target velocity moves with the shaped one (no velocity error): only the feedforward acts
    out = shape(lambda v: v, lambda v: (a_ff, 0.0), 1.0)
    for t, _, a in out:
        assert a == pytest.approx(min(JERK * t, a_ff), abs=1e-9)
    assert out[-1][2] == pytest.approx(a_ff, abs=1e-12)


def test_sqrt_controller_is_linear_then_square_root():
    assert sqrt_controller(0.1, 2.0, 5.0) == pytest.approx(0.2)
    assert sqrt_controller(-4.0, 2.0, 5.0) == pytest.approx(-math.sqrt(2 * 5.0 * (4.0 - 0.625)))


def test_loop_flies_the_shaped_command():
    out = fly_loop(AP, lambda t: (5.0, 0.0, 0.0), lambda t: (0.0, 0.0, 0.0), 8.0)
    assert max(abs(a) for _, _, a in out) <= AP.accel_xy_max_m_s2 + 1e-9
    assert out[0][2] < 0.1  # the first tick: the shaped command has barely moved (no step kick)
    assert out[-1][1] == pytest.approx(5.0, abs=0.05)
    st = LoopState()
    loop_accel(st, (0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (0.0, 0.0, 0.0), AP, DT)
    assert st.shaped_a[0] == pytest.approx(JERK * DT) and st.shaped_v[0] == pytest.approx(JERK * DT * DT)
