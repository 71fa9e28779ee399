"""A non-editable install ships what the default launch needs: the wheel holds the bundled
missions and the committed actor inside the uavlink package, no top-level ``missions`` package, and
the mission's relative checkpoint path resolves inside the installed package."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path, PurePosixPath

import pytest
import tomllib

REPO = Path(__file__).resolve().parents[1]
ACTOR = "ours_5x10_rc_po_actor.pt"


def test_every_package_folder_is_listed_in_pyproject():
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        ".".join(p.parent.relative_to(REPO).parts)
        for top in ("uavlink", "policy", "autopilot_sim")
        for p in (REPO / top).rglob("__init__.py")
    }
    assert found <= listed, f"not in pyproject's packages: {sorted(found - listed)}"
    assert "missions" not in listed and {"uavlink.missions", "uavlink.results"} <= listed


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    pytest.importorskip("setuptools")
    src = tmp_path_factory.mktemp("src")
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in ("uavlink", "policy", "autopilot_sim", "missions"):
        shutil.copytree(REPO / name, src / name, ignore=skip)
    (src / "results").mkdir()
    shutil.copy(REPO / "results" / ACTOR, src / "results" / ACTOR)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(out), str(src)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    (whl,) = out.glob("uavlink-*.whl")
    return whl


def test_wheel_ships_the_missions_and_the_committed_actor(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    missions = {PurePosixPath(n).name for n in names if n.startswith("uavlink/missions/") and n.endswith(".toml")}
    assert missions == {p.name for p in (REPO / "missions").glob("*.toml")}
    assert f"uavlink/results/{ACTOR}" in names
    assert not [n for n in names if n.startswith("missions/")]  # no top-level missions package
    assert not [n for n in names if n.startswith("results/") or n.endswith((".csv", ".json"))]


def test_installed_missions_find_the_installed_actor(wheel, tmp_path):
    zipfile.ZipFile(wheel).extractall(tmp_path / "site")
    code = (
        "from uavlink.flight.mission.model import DEFAULT_MISSION, load_mission; "
        "p = load_mission(DEFAULT_MISSION).checkpoint_path(); print(DEFAULT_MISSION); print(p); "
        "assert p.is_file(), p"
    )
    r = subprocess.run(
        [sys.executable, "-I", "-c", f"import sys; sys.path.insert(0, {str(tmp_path / 'site')!r}); " + code],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    mission, actor = r.stdout.split()
    assert mission == str(tmp_path / "site" / "uavlink" / "missions" / "relay_5x10.toml")
    assert actor == str(tmp_path / "site" / "uavlink" / "results" / ACTOR)
