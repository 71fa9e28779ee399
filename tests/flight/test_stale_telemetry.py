"""The agent's guard on old telemetry and its prediction of a late sample (pure functions, no socket)."""

import pytest

from uavlink.flight.agent.link import Sample
from uavlink.flight.agent.period import STALE_TELEMETRY_S, predict_sample, telemetry_stale


def test_missing_or_old_telemetry_is_stale():
    s = Sample(5000, (1.0, 2.0, -20.0), (1.0, 0.0, 0.0))
    assert telemetry_stale(5000, None)
    assert not telemetry_stale(5000, s) and not telemetry_stale(5000 + int(STALE_TELEMETRY_S * 1000), s)
    assert telemetry_stale(5001 + int(STALE_TELEMETRY_S * 1000), s)


def test_a_late_sample_is_moved_to_the_boundary_at_its_own_velocity():
    s = Sample(9880, (10.0, -4.0, -20.0), (2.0, -1.0, 0.5))
    p = predict_sample(s, 10000)  # 120 ms old, no setpoint yet, no lead
    assert p.time_ms == 10000
    assert p.pos_ned_m == pytest.approx((10.24, -4.12, -19.94))
    assert p.vel_ned_m_s == s.vel_ned_m_s


def test_the_lead_flies_the_last_setpoint_which_becomes_the_velocity():
    s = Sample(9900, (0.0, 0.0, -20.0), (1.0, 0.0, 0.0))
    p = predict_sample(s, 10000, last_sp_ned=(3.0, 1.0, 0.0), lead_ms=100)
    # 0.1 s at the sample's 1 m/s, then 0.1 s at the setpoint's (3, 1) m/s
    assert p.pos_ned_m == pytest.approx((0.4, 0.1, -20.0))
    assert p.vel_ned_m_s == (3.0, 1.0, 0.0) and p.time_ms == 10100


def test_a_fresh_sample_without_lead_is_used_as_it_is():
    s = Sample(10000, (1.0, 1.0, -20.0), (0.5, 0.5, 0.0))
    assert predict_sample(s, 10000) is s
