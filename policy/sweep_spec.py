"""A sweep file (``uavlink sweep SWEEP.toml``, format in ``policy.sweep``): its parsing and validation,
and the trials it names."""

from __future__ import annotations

import itertools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

_TOP_KEYS = {"name", "presets", "steps", "seeds", "episodes", "out", "world", "fixed", "grid", "points"}
_WORLD_KEYS = ("num_uavs", "num_nodes", "comm", "obs")
#: TrainConfig fields the sweep owns; a grid or [fixed] entry may not set them.
_OWNED = {"preset", "seed", "total_steps", "out_dir", "run_name", "progress", "torch_threads", *_WORLD_KEYS}


class SweepError(ValueError):
    """A sweep file is malformed, or the sweep cannot run as asked."""


@dataclass(frozen=True)
class Trial:
    name: str
    preset: str
    seed: int
    overrides: dict[str, Any]
    """TrainConfig values beyond the preset's: the world, the budget, [fixed] and this grid point."""
    grid_point: dict[str, Any]


@dataclass(frozen=True)
class SweepSpec:
    name: str
    presets: tuple[str, ...]
    steps: int
    seeds: tuple[int, ...]
    world: dict[str, Any]
    grid: dict[str, tuple[Any, ...]]
    fixed: dict[str, Any] = field(default_factory=dict)
    episodes: int = 50
    points: tuple[dict[str, Any], ...] = ()
    """Explicit grid points ([[points]]); when given, they replace the product of ``grid``."""
    out: str = "runs/sweeps"

    @property
    def root(self) -> Path:
        return Path(self.out) / self.name

    def grid_points(self) -> list[dict[str, Any]]:
        if self.points:
            return [dict(p) for p in self.points]
        keys = list(self.grid)
        return [dict(zip(keys, values)) for values in itertools.product(*(self.grid[k] for k in keys))]

    def trials(self) -> list[Trial]:
        out = []
        for preset in self.presets:
            for point in self.grid_points():
                tag = "_".join(f"{k}{_fmt(v)}" for k, v in point.items())
                for seed in self.seeds:
                    name = "_".join(x for x in (preset, tag, f"s{seed}") if x)
                    overrides = {**self.world, "total_steps": self.steps, **self.fixed, **point}
                    out.append(Trial(name, preset, seed, overrides, point))
        return out


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def load_spec(path: str | os.PathLike) -> SweepSpec:
    """Read and validate a sweep file: every trial's TrainConfig is built here, so a bad value is
    reported (with the trial) before anything runs."""
    from .config import PRESETS

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise SweepError(f"{path}: cannot read the sweep file ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise SweepError(f"{path}: unknown key(s) {unknown}; a sweep file has {sorted(_TOP_KEYS)}")

    def need(key: str, kind: type | tuple[type, ...], default: Any = None) -> Any:
        if key not in data:
            if default is None:
                raise SweepError(f"{path}: missing '{key}'")
            return default
        if not isinstance(data[key], kind) or isinstance(data[key], bool) and kind is not bool:
            raise SweepError(f"{path}: '{key}' has the wrong type ({type(data[key]).__name__})")
        return data[key]

    name = need("name", str)
    if not name or "/" in name or name.startswith("."):
        raise SweepError(f"{path}: 'name' must be a plain folder name, got {name!r}")
    presets = need("presets", list)
    bad = [x for x in presets if x not in PRESETS]
    if not presets or bad:
        raise SweepError(f"{path}: 'presets' must list some of {PRESETS}, got {presets!r}")
    steps = need("steps", int)
    seeds = need("seeds", list)
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise SweepError(f"{path}: 'seeds' must be a list of integers >= 0, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise SweepError(f"{path}: 'seeds' has duplicates: {seeds!r}")
    episodes = need("episodes", int, 50)
    if episodes < 1:
        raise SweepError(f"{path}: 'episodes' must be >= 1, got {episodes}")
    world = dict(need("world", dict, {}))
    extra = sorted(set(world) - set(_WORLD_KEYS))
    if extra:
        raise SweepError(f"{path}: [world] takes {list(_WORLD_KEYS)}, not {extra}")
    fixed = dict(need("fixed", dict, {}))
    grid = need("grid", dict, {})
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise SweepError(f"{path}: [grid] {k} must be a non-empty list of values, got {v!r}")
    points = need("points", list, [])
    _check_grid(path, fixed, grid, points)
    spec = SweepSpec(
        name=name,
        presets=tuple(presets),
        steps=steps,
        seeds=tuple(seeds),
        world=world,
        grid={k: tuple(v) for k, v in grid.items()},
        fixed=fixed,
        episodes=episodes,
        points=tuple(dict(p) for p in points),
        out=need("out", str, "runs/sweeps"),
    )
    _check_trials(path, spec)
    return spec


def _check_grid(path: Path, fixed: dict[str, Any], grid: dict[str, Any], points: list) -> None:
    """[[points]] are well formed, given instead of [grid], and no field is owned by the sweep or set twice."""
    if points and grid:
        raise SweepError(f"{path}: give [grid] or [[points]], not both")
    if any(not isinstance(p, dict) or not p for p in points):
        raise SweepError(f"{path}: each [[points]] entry must be a table of TrainConfig values, got {points!r}")
    point_keys = set().union(*(set(p) for p in points)) if points else set()
    if len({json.dumps(p, sort_keys=True) for p in points}) != len(points):
        raise SweepError(f"{path}: [[points]] has duplicates")
    grid_keys = set(grid) | point_keys
    owned = sorted((set(fixed) | grid_keys) & _OWNED)
    if owned:
        raise SweepError(
            f"{path}: {owned} are set by the sweep itself (presets, seeds, steps, [world], out), "
            f"not by [fixed] or [grid]"
        )
    both = sorted(set(fixed) & grid_keys)
    if both:
        raise SweepError(f"{path}: {both} appear in both [fixed] and [grid] / [[points]]")


def _check_trials(path: Path, spec: SweepSpec) -> None:
    """Build every trial's TrainConfig, so that a bad value is reported (with the trial) before anything runs."""
    from .config import ConfigError
    from .presets import make_config

    for t in spec.trials():
        try:
            cfg = make_config(t.preset, seed=t.seed, **t.overrides)
        except (ConfigError, TypeError) as exc:
            raise SweepError(f"{path}: trial {t.name}: {exc}") from None
        # PPO runs whole updates; a budget that is not one would silently differ between trials
        if cfg.total_steps % cfg.batch_size:
            lo = cfg.total_steps // cfg.batch_size * cfg.batch_size
            raise SweepError(
                f"{path}: trial {t.name}: steps {cfg.total_steps} is not a whole number of updates "
                f"of {cfg.batch_size} env steps; use {lo} or {lo + cfg.batch_size}"
            )
