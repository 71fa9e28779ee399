"""Which tests are slow, in one place, so that ``python -m pytest -q -m "not slow"`` is the inner loop.

The full run (``python -m pytest -q``, what .ci/run runs) still runs everything but the ``fuzz``
marker. A test is slow here when it trains, sweeps or flies in real time for more than a few seconds
(the measured ones: a tiny training of about 2 minutes shared by test_train.py, sweeps on Ray, the
first-hour training runs, the MAVSDK flights). Tests may also carry ``@pytest.mark.slow`` themselves;
a ``fuzz`` test is always slow too, so ``-m "not slow"`` (which replaces the default ``-m 'not fuzz'``)
never starts the full fuzz run.
"""

from __future__ import annotations

from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent

SLOW = (
    "policy/test_train.py",  # a module fixture trains for ~2 minutes
    "policy/test_train_first_hour.py",  # `uavlink train` / `bench train` runs
    "policy/test_sweep.py",  # grids of train + eval trials, one on a local Ray
    "autopilot_sim/test_mavsdk.py::test_mavsdk_full_flight",  # real-time flights
    "autopilot_sim/test_mavsdk_ardupilot.py::test_mavsdk_ardupilot_flight",
)


def _rel_nodeid(item: pytest.Item) -> str:
    path = Path(item.path).resolve()
    rel = path.relative_to(TESTS).as_posix() if TESTS in path.parents else path.as_posix()
    return rel + item.nodeid[len(item.nodeid.split("::", 1)[0]) :]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    matched: set[str] = set()
    for item in items:
        node = _rel_nodeid(item)
        for entry in SLOW:
            if node == entry or node.startswith(entry + "::") or node.startswith(entry + "["):
                item.add_marker(pytest.mark.slow)
                matched.add(entry)
        if item.get_closest_marker("fuzz") is not None:
            item.add_marker(pytest.mark.slow)
    # A whole-suite collection must find every entry, so that a moved or renamed test cannot drop out
    # of the list unnoticed (a run of one folder finds only its own).
    whole_suite = not config.args or all(Path(a).resolve() == TESTS for a in config.args)
    stale = sorted(set(SLOW) - matched)
    if whole_suite and stale:
        raise pytest.UsageError(f"tests/conftest.py SLOW names tests that do not exist: {', '.join(stale)}")
