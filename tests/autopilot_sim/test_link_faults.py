"""The link fault model (autopilot_sim.link_faults) on synthetic MAVLink datagrams: no socket, no clock."""

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot_sim.link_faults import FaultyPipe, LinkFaults, fate_key, frame_msgids

MAV = mavlink


def _encoder(sysid=1):
    class Sink:
        def write(self, b):
            pass

    return MAV.MAVLink(Sink(), srcSystem=sysid, srcComponent=1)


def telemetry(n, start_ms=0, step_ms=10):
    """n LOCAL_POSITION_NED datagrams, one per step_ms, stamped with their time_boot_ms."""
    mav = _encoder()
    out = []
    for k in range(n):
        t = start_ms + k * step_ms
        out.append((t, bytes(mav.local_position_ned_encode(t, k * 0.1, 0.0, -20.0, 1.0, 0.0, 0.0).pack(mav))))
    return out


def run_pipe(pipe, data, end_s=None):
    """Push every (t_ms, datagram) at its time, popping what is due every ms; returns (t_ms_sent, t_out_s)."""
    out = []
    sent = {d: t for t, d in data}
    pending = list(data)
    t_end = (data[-1][0] / 1000.0 if data else 0.0) + 2.0 if end_s is None else end_s
    k = 0
    for ms in range(int(t_end * 1000) + 1):
        now = ms / 1000.0
        while k < len(pending) and pending[k][0] <= ms:
            pipe.push(pending[k][1], now)
            k += 1
        for d, _tag in pipe.pop_due(now):
            out.append((sent[d], now))
    return out


def binomial_bounds(n, p, z=4.5):
    sd = math.sqrt(n * p * (1 - p))
    return n * p - z * sd, n * p + z * sd


@pytest.mark.parametrize("seed", [0, 1, 7])
@pytest.mark.parametrize("loss", [0.05, 0.2, 0.5])
def test_loss_fraction_is_within_binomial_bounds(seed, loss):
    n = 4000
    pipe = LinkFaults(loss_down=loss, seed=seed).pipe(0, "down")
    data = telemetry(n)
    out = run_pipe(pipe, data)
    lo, hi = binomial_bounds(n, loss)
    assert lo <= pipe.counters.dropped <= hi, (pipe.counters.dropped, lo, hi)
    assert len(out) == n - pipe.counters.dropped == pipe.counters.delivered


def test_directions_and_vehicles_draw_independently():
    data = telemetry(2000)
    link = LinkFaults(loss_up=0.3, loss_down=0.3, seed=3)
    fates = []
    for i, d in ((0, "up"), (0, "down"), (1, "up")):
        pipe = link.pipe(i, d)
        fates.append({t for t, _ in run_pipe(pipe, data)})
    assert fates[0] != fates[1] and fates[0] != fates[2]
    # about 0.7 * 0.7 of the datagrams survive both of two independent pipes
    both = len(fates[0] & fates[1])
    lo, hi = binomial_bounds(2000, 0.49)
    assert lo <= both <= hi


def test_same_seed_same_fates_other_seed_others():
    data = telemetry(1000)

    def fates(seed):
        link = LinkFaults(loss_up=0.2, latency_ms=100, jitter_ms=30, duplicate=0.05, reorder=0.05, seed=seed)
        return run_pipe(link.pipe(2, "up"), data)

    assert fates(5) == fates(5)
    assert fates(5) != fates(6)


def test_fates_do_not_depend_on_sequence_numbers_or_earlier_traffic():
    """A client's wall-paced hello heartbeats shift its sequence numbers: the later datagrams keep their fate."""
    link = LinkFaults(loss_up=0.5, seed=1)

    def setpoint_fates(hellos):
        mav = _encoder(255)
        pipe = link.pipe(0, "up")
        for _ in range(hellos):
            pipe.push(bytes(mav.heartbeat_encode(18, 8, 0, 0, 4).pack(mav)), 0.0)
        kept = []
        for k in range(200):
            d = bytes(mav.set_position_target_local_ned_encode(k * 100, 1, 1, 1, 0x9C7, *[0.0] * 11).pack(mav))
            pipe.push(d, k * 0.1)
            kept.extend(k for d, _ in pipe.pop_due(k * 0.1) if frame_msgids(d) == [84])
        return kept

    assert setpoint_fates(3) == setpoint_fates(17)
    assert 60 < len(setpoint_fates(3)) < 140


def test_latency_is_within_jitter_and_fifo():
    n = 3000
    link = LinkFaults(latency_ms=100, jitter_ms=30, seed=2)
    pipe = link.pipe(0, "down")
    data = telemetry(n, step_ms=20)
    out = run_pipe(pipe, data)
    assert len(out) == n and pipe.counters.dropped == 0 and pipe.counters.reordered == 0
    delays_ms = [1000 * t_out - t_sent for t_sent, t_out in out]
    # the pipe is released every ms here: delivered at most 1 ms after due
    assert min(delays_ms) >= 70 - 1e-6 and max(delays_ms) <= 131 + 1e-6
    # datagrams 20 ms apart, delays in 100 +- 30: FIFO holds some back behind earlier ones, never reorders
    sent_order = [t for t, _ in out]
    assert sent_order == sorted(sent_order)
    mean = sum(delays_ms) / n
    assert 97 < mean < 110  # uniform in [70, 130], plus the FIFO hold-backs
    assert pipe.counters.delayed == n
    assert 70 <= pipe.counters.as_dict()["delay_ms_mean"] <= 130
    # the delays spread over the whole jitter range, not one value
    assert sum(d < 85 for d in delays_ms) > n / 10 and sum(d > 115 for d in delays_ms) > n / 10


def test_duplicates_come_in_pairs_and_are_counted():
    n = 4000
    pipe = LinkFaults(duplicate=0.1, seed=4).pipe(0, "up")
    data = telemetry(n)
    out = run_pipe(pipe, data)
    lo, hi = binomial_bounds(n, 0.1)
    assert lo <= pipe.counters.duplicated <= hi
    assert len(out) == n + pipe.counters.duplicated
    sent = [t for t, _ in out]
    doubled = {t for t in sent if sent.count(t) == 2}
    assert len(doubled) == pipe.counters.duplicated
    assert max(sent.count(t) for t in sent) == 2
    assert pipe.counters.reordered == 0


def test_reordered_datagrams_are_overtaken_and_counted():
    n = 4000
    pipe = LinkFaults(reorder=0.1, reorder_ms=50, seed=5).pipe(0, "down")
    data = telemetry(n, step_ms=10)
    out = run_pipe(pipe, data)
    assert len(out) == n
    sent = [t for t, _ in out]
    # count the datagrams that arrive after one sent later: what the counter says
    late = sum(1 for k, t in enumerate(sent) if t < max(sent[:k], default=-1))
    assert late == pipe.counters.reordered
    lo, hi = binomial_bounds(n, 0.1)
    assert lo <= pipe.counters.reordered <= hi  # 50 ms hold-back at 10 ms spacing: each one is overtaken


def test_a_perfect_pipe_hands_datagrams_straight_back():
    pipe = FaultyPipe()
    for t, d in telemetry(50):
        assert pipe.take(d, t / 1000.0, tag=t) == [(d, t)]
    assert pipe.counters.delivered == 50 and pipe.counters.delayed == 0 and pipe.queued == 0
    assert not LinkFaults().active and LinkFaults(jitter_ms=1).active


def test_frame_parsing_of_packed_datagrams():
    mav = _encoder()
    a = bytes(mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav))
    b = bytes(mav.local_position_ned_encode(10, 0, 0, 0, 0, 0, 0).pack(mav))
    assert frame_msgids(a + b) == [0, 32]
    assert frame_msgids(b"garbage") == []
    assert frame_msgids(a + b"\x00\x01") == [0]
    # the fate does not hang on sequence numbers or payloads (wall-clock fields such as SYSTEM_TIME's),
    # only on the send time, the senders and the message ids
    mav2 = _encoder()
    mav2.seq = 77
    a2 = bytes(mav2.heartbeat_encode(2, 12, 1, 0, 4).pack(mav2))
    assert a2 != a and fate_key(a2, 0.5) == fate_key(a, 0.5)
    assert fate_key(a, 0.5) != fate_key(a, 0.51) and fate_key(a, 0.5) != fate_key(b, 0.5)


@pytest.mark.parametrize(
    "kw, msg",
    [
        ({"loss_up": 1.5}, "loss_up"),
        ({"loss_down": -0.1}, "loss_down"),
        ({"latency_ms": -1}, "latency_ms"),
        ({"jitter_ms": float("nan")}, "jitter_ms"),
        ({"duplicate": True}, "duplicate"),
        ({"seed": -2}, "seed"),
    ],
)
def test_bad_settings_are_one_line_errors(kw, msg):
    with pytest.raises(ValueError, match=msg):
        LinkFaults(**kw)
