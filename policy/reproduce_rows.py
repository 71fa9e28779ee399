"""The rows of `uavlink reproduce`: the committed sweep files behind them, the observation profiles, the
paper's values, and the toy budget of ``--quick``.

A learned row is one sweep file in ``results/paper/sweeps/`` (the format of ``policy.sweep``; its
``name`` is the row's name, its one preset the method). Its ``[fixed]`` table may name the observation
profile, ``obs_profile = "paper" | "sensed"`` (a TrainConfig field; a row that names none takes its
preset's).

The reference rows follow from the learned ones: for every world (M, N, comm, obs) a selected row
trains on, the greedy heuristic and the full-information re-planner are scored on the same episodes,
and for every (M, N) the static MILP bound.
"""

from __future__ import annotations

import dataclasses
import fnmatch
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .config import upgrade_stored
from .sweep_spec import SweepError, SweepSpec, load_spec

#: The committed sweep files, one per learned row (in the checkout this module is part of).
SWEEPS_DIR = Path(__file__).resolve().parents[1] / "results" / "paper" / "sweeps"
PROFILES = ("paper", "sensed")
METHODS = ("ours", "nocomm", "meanpool", "mappo", "central", "milp", "greedy", "replanner")


class ReproduceError(ValueError):
    """`uavlink reproduce` cannot run as asked (a bad row name, a malformed row file, a missing input)."""


def profile_of(config: Mapping[str, Any]) -> str:
    """The profile a stored TrainConfig (``to_dict()``, older field names included) ran under."""
    profile = upgrade_stored(config)["obs_profile"]
    if profile not in PROFILES:
        raise ReproduceError(f"a config with an unknown observation profile {profile!r}")
    return profile


#: The paper's Table "relay_result" (mean, std over 3 seeds); comm None: the paper prints "--".
PAPER_TABLE: tuple[tuple[str, int, int, str | None, str | None, float, float | None], ...] = (
    ("ours", 3, 6, "uc", "fo", 0.76, 0.01),
    ("ours", 3, 6, "rc", "fo", 0.74, 0.02),
    ("ours", 3, 6, "uc", "po", 0.72, 0.02),
    ("ours", 3, 6, "rc", "po", 0.71, 0.02),
    ("ours", 5, 10, "uc", "fo", 0.79, 0.02),
    ("ours", 5, 10, "rc", "fo", 0.77, 0.02),
    ("ours", 5, 10, "uc", "po", 0.78, 0.02),
    ("ours", 5, 10, "rc", "po", 0.76, 0.02),
    ("nocomm", 5, 10, "rc", "po", 0.65, 0.03),
    ("meanpool", 5, 10, "rc", "po", 0.63, 0.03),
    ("milp", 3, 6, None, None, 0.81, None),
    ("milp", 5, 10, None, None, 0.84, None),
    ("central", 3, 6, None, "fo", 0.75, 0.02),
    ("central", 5, 10, None, "fo", 0.79, 0.02),
    ("mappo", 5, 10, "rc", "fo", 0.77, 0.03),
    ("mappo", 5, 10, "rc", "po", 0.68, 0.02),
)


def paper_value(method: str, m: int, n: int, comm: str | None, obs: str | None) -> dict[str, Any] | None:
    """The paper's cell for this method and setting ({"mean", "std"}), or None when it has none."""
    for pm, pm_m, pm_n, pc, po, mean, std in PAPER_TABLE:
        if (pm, pm_m, pm_n) == (method, m, n) and pc in (None, comm) and po in (None, obs):
            return {"mean": mean, "std": std}
    return None


@dataclass(frozen=True)
class RowSpec:
    """A learned row: its sweep (one preset, one world, its seeds and budget)."""

    name: str
    spec: SweepSpec
    profile_asked: str | None
    """The ``obs_profile`` its file names (None: the preset's own, e.g. central's full information)."""

    @property
    def method(self) -> str:
        return self.spec.presets[0]

    @property
    def world(self) -> dict[str, Any]:
        return dict(self.spec.world)

    def world_key(self) -> tuple[int, int, str, str]:
        w = self.spec.world
        return (int(w["num_uavs"]), int(w["num_nodes"]), str(w["comm"]), str(w["obs"]))

    def variant(self, profile: str) -> str | None:
        """What sets the row apart from the paper's method: the other profile, the paper's team reward."""
        notes = []
        if profile != "paper" and self.method != "central":
            notes.append(profile)
        if self.spec.fixed.get("reward_mode") == "team":
            notes.append("team reward")
        return ", ".join(notes) or None


def world_name(m: int, n: int, comm: str | None = None, obs: str | None = None) -> str:
    return f"{m}x{n}" + (f"_{comm}_{obs}" if comm else "")


def load_row(path: Path) -> RowSpec:
    import tomllib

    try:
        fixed = tomllib.loads(path.read_text()).get("fixed", {})
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ReproduceError(f"{path}: cannot read the row file ({exc})") from None
    try:
        spec = load_spec(path)
    except (SweepError, ReproduceError) as exc:
        raise ReproduceError(str(exc)) from None
    if len(spec.presets) != 1 or spec.grid or spec.points:
        raise ReproduceError(f"{path}: a row file names one preset and no [grid] or [[points]]")
    missing = [k for k in ("num_uavs", "num_nodes", "comm", "obs") if k not in spec.world]
    if missing:
        raise ReproduceError(f"{path}: [world] must give {missing} (a row's world is written out)")
    if spec.name != path.stem:
        raise ReproduceError(f"{path}: 'name' must be the file's stem {path.stem!r}, got {spec.name!r}")
    return RowSpec(spec.name, spec, fixed.get("obs_profile") if isinstance(fixed, dict) else None)


def load_rows(sweeps_dir: Path = SWEEPS_DIR) -> list[RowSpec]:
    """Every row file, in the order of the paper's table (then the extension rows)."""
    files = sorted(Path(sweeps_dir).glob("*.toml"))
    if not files:
        raise ReproduceError(f"{sweeps_dir}: no row files (*.toml); the rows are in a checkout of the repository")
    rows = [load_row(f) for f in files]
    return sorted(rows, key=_paper_order)


def _paper_order(r: RowSpec) -> tuple:
    m, n, comm, obs = r.world_key()
    extension = r.profile_asked not in (None, "paper") or r.spec.fixed.get("reward_mode") == "team"
    order = ("ours", "nocomm", "meanpool", "central", "mappo")
    return (extension, order.index(r.method) if r.method in order else 9, m, n, comm == "rc", obs == "po", r.name)


def select(rows: Sequence[RowSpec], patterns: Sequence[str] | None) -> list[RowSpec]:
    """The rows whose names match any of ``patterns`` (shell globs; None or empty: every row)."""
    if not patterns:
        return list(rows)
    names = [r.name for r in rows]
    for p in patterns:
        if not fnmatch.filter(names, p):
            raise ReproduceError(f"--rows {p!r} matches no row; the rows are: {', '.join(names)}")
    return [r for r in rows if any(fnmatch.fnmatchcase(r.name, p) for p in patterns)]


@dataclass(frozen=True)
class Budget:
    """How much ``uavlink reproduce`` trains and evaluates."""

    quick: bool
    episodes: int
    """Evaluation episodes of every row (the paper: 50)."""
    zero_shot_sizes: tuple[int, ...]
    """The team sizes M of the zero-shot study."""
    figure_episodes: int
    """Episodes averaged in the coverage-per-step figure."""
    train: dict[str, Any] = dataclasses.field(default_factory=dict)
    """TrainConfig values that replace the row files' (--quick: a toy rollout)."""
    steps: int | None = None
    """Env steps per training run instead of the row files' (--quick)."""
    seeds: tuple[int, ...] | None = None
    """Training seeds instead of the row files' (--quick: one)."""


FULL = Budget(quick=False, episodes=50, zero_shot_sizes=tuple(range(2, 11)), figure_episodes=50)
#: One seed, two PPO updates of 4 envs x 10 steps, two evaluation episodes, zero-shot at M = 2: every
#: stage runs, nothing learns.
QUICK = Budget(
    quick=True,
    episodes=2,
    zero_shot_sizes=(2,),
    figure_episodes=2,
    # no staggering: it steps every env through an episode first, which at this budget is most of the time
    train={"num_envs": 4, "num_steps": 10, "num_minibatches": 1, "checkpoint_every": 1, "stagger_episodes": False},
    steps=80,
    seeds=(1,),
)


def budgeted(row: RowSpec, budget: Budget, work: Path) -> SweepSpec:
    """The row's sweep with its trials under ``work``, at the budget's episodes and (--quick) steps."""
    spec = dataclasses.replace(row.spec, out=str(work), episodes=budget.episodes)
    if budget.steps is not None:
        spec = dataclasses.replace(spec, steps=budget.steps, fixed={**spec.fixed, **budget.train})
    if budget.seeds is not None:
        spec = dataclasses.replace(spec, seeds=budget.seeds)
    return spec
