"""The import direction (world <- env <- policy <- apps) holds, and its contracts catch a violation."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")

pytestmark = pytest.mark.skipif(
    LINT_IMPORTS is None, reason="import-linter is not installed (pip install -e '.[test]')"
)


def importlinter_config() -> str:
    """The [tool.importlinter] sections of pyproject.toml, as a config file of their own."""
    lines = (ROOT / "pyproject.toml").read_text().splitlines()
    out, inside = [], False
    for line in lines:
        if line.startswith("["):
            inside = line.lstrip("[").startswith("tool.importlinter")
        if inside:
            out.append(line)
    assert out, "pyproject.toml has no [tool.importlinter] section"
    return "\n".join(out) + "\n"


def lint(cwd: Path, config: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(cwd))
    argv = [str(LINT_IMPORTS)] + (["--config", str(config)] if config else [])
    return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=240, check=False)


def test_the_import_contracts_hold() -> None:
    proc = lint(ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "broken" in proc.stdout and " 0 broken" in proc.stdout


# A tree with the project's package names and one import per floor, all pointing down.
FAKE_TREE = {
    "uavlink/__init__.py": "",
    "uavlink/world/__init__.py": "",
    "uavlink/world/core.py": "import numpy\n",
    "uavlink/env/__init__.py": "",
    "uavlink/env/gym_env.py": "import uavlink.world.core\n",
    "policy/__init__.py": "",
    "policy/evaluate.py": "import uavlink.env.gym_env\n",
    "policy/actor_file.py": "import uavlink.env.gym_env\n",
    "uavlink/flight/__init__.py": "",
    "uavlink/flight/mission/__init__.py": "",
    "uavlink/flight/protocol/__init__.py": "import uavlink.flight.mission\n",
    "uavlink/flight/host/__init__.py": "import uavlink.flight.protocol\nimport autopilot_sim.vehicle\n",
    "uavlink/flight/agent/__init__.py": "",
    "uavlink/flight/agent/decision.py": "import policy.actor_file\nimport uavlink.flight.protocol\n",
    "uavlink/flight/runs/__init__.py": "import uavlink.flight.agent.decision\n",
    "uavlink/flight/launch/__init__.py": "import uavlink.flight.runs\n",
    "uavlink/flight/tools/__init__.py": "import uavlink.flight.launch\nimport uavlink.flight.host\n",
    "uavlink/animate.py": "import policy.evaluate\nimport uavlink.flight.runs\n",
    "uavlink/cli.py": "",
    "uavlink/clibench.py": "",
    "autopilot_sim/__init__.py": "",
    "autopilot_sim/vehicle.py": "",
}


def _write_tree(root: Path, extra: dict[str, str]) -> Path:
    for rel, text in {**FAKE_TREE, **extra}.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    config = root / "importlinter.toml"
    config.write_text(importlinter_config())
    return config


def test_the_contracts_keep_a_tree_that_imports_downwards(tmp_path: Path) -> None:
    proc = lint(tmp_path, _write_tree(tmp_path, {}))
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.parametrize(
    ("rel", "text", "contract"),
    [
        # the old `uavlink/env/animate.py`: the env floor reaching up to the policy code and the flight stack
        ("uavlink/env/animate.py", "import policy.evaluate\n", "floors"),
        ("uavlink/env/animate.py", "import uavlink.flight.agent\n", "floors"),
        # indirect: world -> a helper outside the floors -> policy
        ("uavlink/world/core.py", "import uavlink.helper\n", "floors"),
        ("policy/ppo.py", "import uavlink.cli\n", "floors"),
        ("policy/ppo.py", "import autopilot_sim.vehicle\n", "the world, the envs and the policy code"),
        ("uavlink/world/params.py", "import gymnasium\n", "the world core is pure maths"),
        # inside the flight stack: the host and the agents are siblings; the protocol sits below both
        ("uavlink/flight/host/radio.py", "import uavlink.flight.agent.decision\n", "flight floors"),
        ("uavlink/flight/protocol/ports.py", "import uavlink.flight.launch\n", "flight floors"),
        # the flight stack rebuilds the exported actor and uses nothing else of the policy code
        ("uavlink/flight/tools/bench.py", "import policy.evaluate\n", "flight takes of policy only"),
    ],
)
def test_the_contracts_break_on_an_upward_import(tmp_path: Path, rel: str, text: str, contract: str) -> None:
    extra = {rel: text, "uavlink/helper.py": "import policy.evaluate\n"}
    proc = lint(tmp_path, _write_tree(tmp_path, extra))
    assert proc.returncode != 0, proc.stdout
    broken = [line for line in proc.stdout.splitlines() if line.rstrip().endswith("BROKEN") or " BROKEN (" in line]
    assert any(line.startswith(contract) for line in broken), proc.stdout
