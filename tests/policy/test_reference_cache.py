"""The re-planner's rollout is cached on disk: the second evaluation of the same world and episodes
reads it (the same report to the digit) and flies nothing; another world or episode set flies again."""

import json

import numpy as np
import pytest

import policy.evaluate as ev
from policy.reference_cache import cached_arrays
from uavlink.world import WorldParams

P = WorldParams(num_uavs=2, num_nodes=3, episode_steps=12)


def test_the_second_replanner_evaluation_reads_the_cache(tmp_path, monkeypatch):
    first = ev.evaluate_reference("replanner", P, episodes=2, milp=False, snapshot_every=4, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("replanner_*.npz"))) == 1

    def no_flight(*_a, **_k):
        raise AssertionError("the re-planner flew again")

    monkeypatch.setattr(ev, "_fly_planner", no_flight)
    again = ev.evaluate_reference("replanner", P, episodes=2, milp=False, snapshot_every=4, cache_dir=tmp_path)
    drop = ("wall_s", "eval_s", "rollout_s")
    strip = lambda r: {k: v for k, v in r.items() if k not in drop}  # noqa: E731
    assert json.dumps(strip(again), sort_keys=True, default=str) == json.dumps(
        strip(first), sort_keys=True, default=str
    )
    with pytest.raises(AssertionError, match="flew again"):  # other episodes: not the cached rollout
        ev.evaluate_reference(
            "replanner", P, episodes=2, seed_base=777, milp=False, snapshot_every=4, cache_dir=tmp_path
        )
    with pytest.raises(AssertionError, match="flew again"):  # another world
        ev.evaluate_reference(
            "replanner", P.replace(num_nodes=4), episodes=2, milp=False, snapshot_every=4, cache_dir=tmp_path
        )


def test_a_broken_entry_is_recomputed_and_no_cache_dir_writes_nothing(tmp_path):
    calls = []

    def compute():
        calls.append(1)
        return {"a": np.arange(3.0)}

    got, hit = cached_arrays("k", {"x": 1}, compute, tmp_path)
    assert not hit and got["a"].tolist() == [0.0, 1.0, 2.0]
    got, hit = cached_arrays("k", {"x": 1}, compute, tmp_path)
    assert hit and len(calls) == 1
    (entry,) = tmp_path.glob("k_*.npz")
    entry.write_bytes(b"not an npz")
    got, hit = cached_arrays("k", {"x": 1}, compute, tmp_path)
    assert not hit and len(calls) == 2 and got["a"].tolist() == [0.0, 1.0, 2.0]
    _, hit = cached_arrays("k", {"x": 1}, compute, None)
    assert not hit and len(calls) == 3 and len(list(tmp_path.glob("*.npz"))) == 1
