"""The sweep files under results/sweeps/ are the commands behind the committed tables: each must
still parse, and every eval JSON committed beside one must be one of its trials, trained with the
values the file sets. A sweep file edited after its results were committed fails here."""

import json
from pathlib import Path

import pytest

from policy.config import upgrade_stored
from policy.sweep import load_spec

SWEEPS = Path(__file__).resolve().parents[2] / "results" / "sweeps"
FILES = sorted(SWEEPS.glob("*.toml"))


def test_there_are_committed_sweep_files():
    assert len(FILES) >= 10


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_a_committed_sweep_file_parses_and_matches_its_evals(path):
    spec = load_spec(path)
    assert spec.name == path.stem, "a sweep file's name is its results folder's name"
    trials = {t.name: t for t in spec.trials()}
    evals = sorted((SWEEPS / spec.name / "evals").glob("*_eval.json"))
    for ev in evals:
        name = ev.name.removesuffix("_eval.json")
        assert name in trials, f"{ev} is not a trial of {path.name}"
        trial = trials[name]
        data = json.loads(ev.read_text())
        cfg = upgrade_stored(data["trained"]["config"])  # older runs stored uav_entities, not obs_profile
        assert (data["preset"], cfg["seed"]) == (trial.preset, trial.seed)
        # The env steps trained, not the budget asked: ours_screen asked for 1e6, which the trainer
        # floored to the same 312 updates (998,400 steps) that the file now asks for exactly.
        assert data["trained"]["global_step"] == trial.overrides["total_steps"]
        for key, want in trial.overrides.items():
            if key == "total_steps":
                continue
            assert cfg[key] == pytest.approx(want) if isinstance(want, float) else cfg[key] == want, (
                f"{ev.name}: trained with {key}={cfg[key]!r}, the sweep file says {want!r}"
            )
        assert data["episodes"] == spec.episodes
