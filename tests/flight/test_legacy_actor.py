"""An actor file of an earlier version (TorchScript: the first version's actor, kept as tests/fixtures/torchscript_v1_actor.pt) still flies: the
launcher says once, in one line, that loading it runs code from the file, the flight completes and its
replay is exact."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[2]
V1_ACTOR = REPO / "tests" / "fixtures" / "torchscript_v1_actor.pt"
_BASE = 33000 + (os.getpid() % 40) * 100


def test_a_torchscript_actor_flies_with_one_warning_naming_the_trust_issue(tmp_path):
    assert V1_ACTOR.is_file(), f"the first-version actor {V1_ACTOR} is missing"
    out = tmp_path / "v1"
    cmd = [
        sys.executable,
        "-m",
        "uavlink",
        "launch",
        "--lockstep",
        "--duration",
        "3",
        "--out",
        str(out),
        "--checkpoint",
        str(V1_ACTOR),
        "--port-base",
        str(_BASE),
        "--agents-per-process",
        "5",
        "--quiet",
    ]
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    warned = [ln for ln in r.stderr.splitlines() if "TorchScriptActorWarning" in ln]
    assert len(warned) == 1, r.stderr[-3000:]
    assert warned[0].startswith(f"{V1_ACTOR}:") and "runs code" in warned[0] and "trusted" in warned[0]
    assert "DeprecationWarning" not in r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == 30 and s["interrupted"] is False and s["setpoints_policy"] == 5 * 30
    assert json.loads((out / "run.json").read_text())["checkpoint"] == str(V1_ACTOR)
    rep = subprocess.run(
        [sys.executable, "-m", "uavlink", "replay", str(out)], check=False, capture_output=True, text=True, timeout=240
    )
    assert rep.returncode == 0 and "reproduced exactly" in rep.stdout + rep.stderr, rep.stderr[-3000:]
    assert sum("TorchScriptActorWarning" in ln for ln in rep.stderr.splitlines()) == 1
