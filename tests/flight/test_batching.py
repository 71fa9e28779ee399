"""Batched actor calls: the decision an agent gets from a shared call is, bit for bit, the one
it makes alone, whoever else shares the call; and the async batcher hands each agent its own row."""

import asyncio

import numpy as np
import pytest

from uavlink.flight.agent.batching import ActorBatcher
from uavlink.flight.agent.decision import (
    ROWS_MIN,
    Actor,
    AgentDecision,
    StepInputs,
    decide_all,
    neighbour_slots,
    observation,
)
from uavlink.flight.mission.model import MISSIONS_DIR, load_mission


@pytest.fixture(scope="module")
def committed():
    m = load_mission(MISSIONS_DIR / "relay_5x10.toml")
    return Actor(m.checkpoint_path()), m.world


def _inputs(rng, p, i, sensed="random"):
    """One agent's inputs; ``sensed`` random, none or all (nodes and other UAVs)."""
    n = {"none": 0, "all": p.num_nodes}.get(sensed, int(rng.integers(0, p.num_nodes + 1)))
    others = [j for j in range(p.num_uavs) if j != i]
    u = {"none": 0, "all": len(others)}.get(sensed, int(rng.integers(0, len(others) + 1)))
    f = lambda *s: rng.normal(size=s).astype(np.float32)
    return StepInputs(
        7,
        rng.uniform(0, p.area_m, 2).astype(np.float32),
        f(2),
        p.altitude_m,
        np.sort(rng.choice(p.num_nodes, n, replace=False)).astype(np.int64),
        rng.uniform(0, p.area_m, (n, 2)).astype(np.float32),
        f(n, 2),
        np.sort(rng.choice(others, u, replace=False)).astype(np.int64) if u else np.zeros(0, np.int64),
        rng.uniform(0, p.area_m, (u, 2)).astype(np.float32),
        f(u, 2),
    )


def _same(a, b):
    return all(
        np.array_equal(x.force_n, y.force_n)
        and np.array_equal(x.v_sp_ned_m_s, y.v_sp_ned_m_s)
        and all(np.array_equal(u, v) for u, v in zip(x.h_sent, y.h_sent))
        for x, y in zip(a, b)
    )


@pytest.mark.parametrize("m,n", [(1, 2), (5, 10), (20, 40), (64, 128)])
def test_a_batched_step_equals_each_agent_alone(committed, m, n):
    actor, p0 = committed
    p = p0.replace(num_uavs=m, num_nodes=n)
    rng = np.random.default_rng(m)
    for trial in range(3):
        kinds = ["none", "all"] + ["random"] * (m - 2) if m >= 2 else ["random"]
        inputs = [_inputs(rng, p, i, kinds[i % len(kinds)]) for i in range(m)]
        adj = rng.random((m, m)) < 0.3
        alone, _ = decide_all(actor, p, inputs, adj)
        batched, _ = decide_all(actor, p, inputs, adj, batched=True)
        assert _same(alone, batched), (m, trial)


def test_a_row_does_not_depend_on_its_batch_mates(committed):
    """The same agent's inputs in batches of every size up to 2 * ROWS_MIN + 1 (where the padding stops
    and the plain gemm takes over), at every position: always the same bits as alone."""
    actor, p0 = committed
    p = p0.replace(num_uavs=40, num_nodes=80)
    rng = np.random.default_rng(3)
    mine = observation(_inputs(rng, p, 0), p)
    ref = actor.encode(*mine.rows())
    others = [observation(_inputs(rng, p, i % p.num_uavs), p) for i in range(2 * ROWS_MIN + 1)]
    for size in range(1, 2 * ROWS_MIN + 2):
        rows = others[: size - 1]
        pos = int(rng.integers(0, size))
        batch = rows[:pos] + [mine] + rows[pos:]
        out = actor.encode(*(np.concatenate(col) for col in zip(*(o.rows() for o in batch))))
        assert np.array_equal(out[pos : pos + 1], ref), size


def test_the_stand_in_actor_of_the_first_interface_batches_too(standin_actor, committed):
    _, p0 = committed
    actor = Actor(standin_actor)
    p = p0.replace(num_uavs=12, num_nodes=20)
    rng = np.random.default_rng(5)
    inputs = [_inputs(rng, p, i) for i in range(12)]
    adj = rng.random((12, 12)) < 0.5
    assert _same(decide_all(actor, p, inputs, adj)[0], decide_all(actor, p, inputs, adj, batched=True)[0])


def test_the_batcher_hands_each_agent_its_own_row_from_one_call(committed):
    actor, p0 = committed
    p = p0.replace(num_uavs=9, num_nodes=18)
    rng = np.random.default_rng(11)
    inputs = [_inputs(rng, p, i) for i in range(9)]
    batcher = ActorBatcher(actor, window_s=5.0)
    for i in range(9):
        batcher.join(i)

    async def one(i):
        await asyncio.sleep(0.001 * (i % 3))  # not all in one turn of the loop: the batch waits for all
        o = observation(inputs[i], p)
        d = AgentDecision(actor, p, i, inputs[i], obs=o, h0=await batcher.encode(*o.rows()))
        for _ in range(actor.num_rounds):
            d.message()
            slots = neighbour_slots({}, i, p.num_uavs, actor)
            d.receive(*slots, h=await batcher.aggregate(*d.aggregate_args(*slots)))
        return d.finish(force=await batcher.head(d.h0, d.h))

    async def main():
        return await asyncio.gather(*(one(i) for i in range(9)))

    got = asyncio.run(main())
    alone, _ = decide_all(actor, p, inputs, np.zeros((9, 9), bool))
    assert _same(alone, got)
    st = batcher.stats()
    assert st["rows"] == 9 * (2 + actor.num_rounds)
    assert st["calls"] == 2 + actor.num_rounds, st  # encode, each round, head: one call each
    assert st["rows_per_call"] == {"9": 2 + actor.num_rounds}
    assert st["flushed_full"] == st["calls"] and st["flushed_window"] == 0


def test_a_member_that_does_not_ask_delays_the_others_by_the_window_only(committed):
    actor, p = committed
    batcher = ActorBatcher(actor, window_s=0.01)
    for i in range(3):
        batcher.join(i)  # agent 2 never asks (say its tick was lost)
    o = observation(_inputs(np.random.default_rng(1), p, 0), p)

    async def main():
        return await asyncio.gather(batcher.encode(*o.rows()), batcher.encode(*o.rows()))

    a, b = asyncio.run(main())
    assert np.array_equal(a, b) and np.array_equal(a, actor.encode(*o.rows()))
    assert batcher.stats()["flushed_window"] == 1 and batcher.stats()["rows_per_call"] == {"2": 1}


def test_leaving_releases_a_batch_that_waited_for_the_leaver(committed):
    actor, p = committed
    batcher = ActorBatcher(actor, window_s=60.0)
    batcher.join(0)
    batcher.join(1)
    o = observation(_inputs(np.random.default_rng(2), p, 0), p)

    async def main():
        fut = batcher.encode(*o.rows())
        await asyncio.sleep(0.01)
        assert not fut.done()  # waiting for agent 1
        batcher.leave(1)  # agent 1 lands: no more waiting for it
        return await asyncio.wait_for(fut, 5.0)

    assert np.array_equal(asyncio.run(main()), actor.encode(*o.rows()))
    assert batcher.stats()["flushed_full"] == 1


def test_a_failed_call_reaches_every_waiter_and_a_cancelled_one_is_skipped(committed):
    actor, _ = committed
    batcher = ActorBatcher(actor, window_s=5.0)
    batcher.join(0)
    batcher.join(1)

    async def main():
        good = batcher.head(np.zeros((1, actor.message_dim), np.float32), np.zeros((1, actor.message_dim), np.float32))
        gone = batcher.head(np.zeros((1, actor.message_dim), np.float32), np.zeros((1, actor.message_dim), np.float32))
        gone.cancel()
        bad = [
            batcher.encode(
                np.zeros((1, 3), np.float32),
                np.zeros((1, 2, 5), np.float32),
                np.zeros((1, 2), bool),
                np.zeros((1, 1, 5), np.float32),
                np.zeros((1, 1), bool),
            )
            for _ in range(2)
        ]
        out = await asyncio.gather(good, *bad, return_exceptions=True)
        return out

    out = asyncio.run(main())
    assert out[0].shape == (1, 2)
    assert all(isinstance(e, Exception) for e in out[1:]), out
    # one head call with the good row only (the cancelled one was not computed), one failed encode of two
    assert batcher.stats()["rows_per_call"] == {"1": 1, "2": 1}


def test_unbatched_mode_calls_at_once(committed):
    actor, p = committed
    batcher = ActorBatcher(actor, enabled=False)
    o = observation(_inputs(np.random.default_rng(0), p, 0), p)

    async def main():
        return await batcher.encode(*o.rows())

    assert np.array_equal(asyncio.run(main()), actor.encode(*o.rows()))
    assert batcher.stats()["calls"] == 1 and not batcher.stats()["enabled"]
