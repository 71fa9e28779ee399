"""`autopilot-sim bench --processes K`: a count split over K concurrent processes, each with its slice of
the swarm's vehicle indices, reported as one swarm. Checks the split and the sums, never the speed."""

import json
import os
import subprocess
import sys

from autopilot_sim.bench import bench_realtime

_BASE = 52000 + (os.getpid() % 20) * 40


def test_a_slice_of_the_swarm_takes_off_on_its_own_ports():
    r = bench_realtime(3, seconds=0.3, port_base=_BASE, flying=True, first_index=4)
    assert r["vehicles"] == 3 and r["flying"] == 3 and r["ticks"] > 0


def test_bench_splits_a_count_over_processes_and_sums_them():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "autopilot_sim.bench",
            "--counts",
            "5",
            "--seconds",
            "0.5",
            "--processes",
            "2",
            "--lockstep-sim-seconds",
            "1",
            "--port-base",
            str(_BASE + 10),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    assert res["processes"] == 2
    (rt,) = res["realtime"]
    assert rt["vehicles"] == 5 and rt["processes"] == 2 and rt["flying"] == 5
    assert [p["vehicles"] for p in rt["per_process"]] == [3, 2]
    assert rt["ticks"] == sum(p["ticks"] for p in rt["per_process"])
    assert rt["overruns"] == sum(p["overruns"] for p in rt["per_process"])


def test_bench_refuses_a_bad_process_count():
    r = subprocess.run(
        [sys.executable, "-m", "autopilot_sim.bench", "--processes", "0"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2 and "--processes must be in 1..64" in r.stderr
