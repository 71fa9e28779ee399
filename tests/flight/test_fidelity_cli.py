"""``uavlink fidelity`` end to end: a short lockstep flight of the bundled px4 mission with the reference
rule, and only the profiles and rules asked for."""

import json
import os
import subprocess
import sys

_BASE = 41000 + (os.getpid() % 20) * 100


def fidelity(*args):
    cmd = [sys.executable, "-m", "uavlink", "fidelity", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=240)


def test_fidelity_flies_only_the_picked_profile_and_rule_and_tracks_the_env():
    r = fidelity(
        "relay_5x10_px4",
        "--duration",
        "3",
        "--profiles",
        "px4",
        "--rules",
        "reference",
        "--port-base",
        str(_BASE),
        "--json",
    )
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert [(row["profile"], row["rule"], row["seed"]) for row in out["rows"]] == [("px4", "reference", 0)]
    assert list(out["step"]) == ["px4"]
    (row,) = out["rows"]
    assert row["failsafes"] == 0
    # 30 steps of a px4 vehicle on the reference rule: the flight keeps to the env within the target
    assert abs(row["gap"]) <= 0.02 and row["position_rms_m"] < 1.0
    # the lag of a real velocity loop shows in the 1-s prediction, but the reference rule keeps it small
    assert 0.01 < row["prediction_rms_m"] < 0.5
    (mean,) = out["mean"]
    assert mean["coverage"] == row["coverage"] and mean["abs_gap_max"] == abs(row["gap"])


def test_fidelity_refuses_an_unknown_profile():
    r = fidelity("--profiles", "px5")
    assert r.returncode == 2 and "invalid choice: 'px5'" in r.stderr
