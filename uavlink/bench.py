"""``uavlink bench env``: DroneConnect throughput, with VMAS alongside (design.md#targets).

Measures agent-steps/s (envs x UAVs x steps per second) of one world step
plus the observation encoding, for M=5 N=10 RC+PO and random actions:

* ``numpy`` B=1: the single-env path (numpy arrays, as the gymnasium env
  and the flight stack use it);
* ``torch`` B=1, 64, 1024, 4096: the batched core on ``--device``;
* ``gym`` B=1: ``uavlink.env.gym_env.DroneConnectEnv`` (when importable),
  the full adapter with its checks and dict observation;
* ``vmas`` at the same batch sizes: VMAS ``dispersion`` with 4 agents
  (when ``vmas`` is importable, the ``bench`` extra), and the ratio
  ours/VMAS per batch size.

Actions come from a local ``torch.Generator`` / ``numpy.random.Generator``.
Each case is warmed up first; then ``--repeats`` rounds of ``--steps``
steps are timed and the best round is reported (the machine is shared).
With ``--json`` stdout is exactly one JSON object; progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from uavlink.world import WorldParams, initial_state, observe, step
from uavlink.world.params import OBS_PROFILES

DEFAULT_BATCHES = (1, 64, 1024, 4096)
NUM_UAVS, NUM_NODES = 5, 10
VMAS_AGENTS = 4
TARGET_BATCHED = 6.0e6  # agent-steps/s at 4096 envs (design.md#targets)
TARGET_SINGLE = 2.0e4  # agent-steps/s for one env


def plain_help(doc: str | None) -> str:
    """A module docstring as `--help` text: without the reST/markdown markup (``code``, **bold**)."""
    return re.sub(r"`+([^`]+)`+", r"\1", (doc or "").replace("**", ""))


def bench_subparsers(sub: Any) -> Any:
    """The sub-commands of ``uavlink bench`` (made on first use), so other modules add theirs."""
    bench = sub.choices.get("bench")
    if bench is None:
        bench = sub.add_parser(
            "bench",
            help="benchmarks (design.md#targets): env, train, flight",
            description="Benchmarks (design.md#targets), never timed tests: bench env (env "
            "throughput), bench train (training env-steps/s by torch threads), "
            "bench flight (vehicles + agents in real time). Each prints a table, "
            "or one JSON object with --json.",
        )
        bench.set_defaults(func=lambda args: (bench.print_help(sys.stderr), 2)[1])
    for act in bench._actions:  # argparse keeps no public handle on a parser's subparsers
        if isinstance(act, argparse._SubParsersAction):
            return act
    return bench.add_subparsers(dest="bench_command", metavar="BENCH")


def register(subparsers: Any) -> None:
    sub = bench_subparsers(subparsers)
    env = sub.add_parser(
        "env",
        help="env throughput table (agent-steps/s), with VMAS dispersion when installed",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    env.add_argument("--json", action="store_true", help="print one JSON object on stdout and nothing else")
    env.add_argument("--device", default="cpu", help="torch device of the batched rows (default: cpu)")
    env.add_argument(
        "--steps",
        type=int,
        default=None,
        help="timed steps per round (default: about 0.3 s of work per round, at least 10)",
    )
    env.add_argument("--repeats", type=int, default=3, help="timed rounds per case; the best is reported (default 3)")
    env.add_argument(
        "--batch-sizes",
        default=",".join(map(str, DEFAULT_BATCHES)),
        help="comma-separated batch sizes of the torch and VMAS rows (default 1,64,1024,4096)",
    )
    env.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's choice)")
    env.add_argument("--no-vmas", action="store_true", help="skip VMAS even when installed")
    env.add_argument(
        "--obs-profile",
        choices=OBS_PROFILES,
        default=WorldParams().obs_profile,
        help="the worlds' WorldParams.obs_profile (default: the WorldParams default)",
    )
    env.set_defaults(func=_run_env)


# ---------------------------------------------------------------------------
# Timing


def _time_loop(
    step_fn: Callable[[int], None],
    steps: int | None,
    repeats: int,
    sync: Callable[[], None] = lambda: None,
    warmup: int = 3,
    budget_s: float = 0.3,
) -> tuple[float, int]:
    """Best seconds per step over ``repeats`` rounds, and the steps per round."""
    for i in range(warmup):
        step_fn(i)
    sync()
    if steps is None:  # size a round to about budget_s from one more timed step
        t0 = time.perf_counter()
        step_fn(warmup)
        sync()
        dt = max(time.perf_counter() - t0, 1e-6)
        steps = int(min(max(budget_s / dt, 10), 2000))
    best = float("inf")
    k = warmup + 1
    for _ in range(max(repeats, 1)):
        t0 = time.perf_counter()
        for _ in range(steps):
            step_fn(k)
            k += 1
        sync()
        best = min(best, (time.perf_counter() - t0) / steps)
    return best, steps


def _sync_fn(device: str) -> Callable[[], None]:
    import torch

    dev = torch.device(device)
    if dev.type == "cuda":
        return lambda: torch.cuda.synchronize(dev)
    return lambda: None


def _ours_numpy(p: WorldParams, steps: int | None, repeats: int) -> tuple[float, int]:
    rng = np.random.default_rng(0)
    key = np.asarray([12345], dtype=np.int64)
    box = p.max_force_n
    actions = rng.uniform(-box, box, size=(64, 1, p.num_uavs, 2)).astype(np.float32)
    state = [initial_state(key, p)]

    def one(i: int) -> None:
        s, _, geo = step(state[0], actions[i % 64], p)
        observe(s, p, geo)
        state[0] = s

    return _time_loop(one, steps, repeats)


def _ours_torch(p: WorldParams, batch: int, device: str, steps: int | None, repeats: int) -> tuple[float, int]:
    import torch

    g = torch.Generator(device=device).manual_seed(0)
    key = torch.arange(batch, dtype=torch.int64, device=device) * 7919 + 12345
    box = p.max_force_n
    actions = [(torch.rand((batch, p.num_uavs, 2), generator=g, device=device) * 2 - 1) * box for _ in range(16)]
    state = [initial_state(key, p)]

    def one(i: int) -> None:
        s, _, geo = step(state[0], actions[i % 16], p)
        observe(s, p, geo)
        state[0] = s

    return _time_loop(one, steps, repeats, _sync_fn(device))


def _gym_single(p: WorldParams, steps: int | None, repeats: int) -> tuple[float, int] | None:
    try:
        from uavlink.env.gym_env import DroneConnectEnv
    except ImportError:
        return None
    env = DroneConnectEnv(params=p)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high
    actions = rng.uniform(low, high, size=(64,) + low.shape).astype(np.float32)

    def one(i: int) -> None:
        _, _, terminated, truncated, _ = env.step(actions[i % 64])
        if terminated or truncated:
            env.reset()

    try:
        return _time_loop(one, steps, repeats)
    finally:
        env.close()


def _vmas_available() -> bool:
    try:
        import vmas  # noqa: F401 - imported only to learn whether VMAS is installed
    except ImportError:
        return False
    return True


def _vmas(batch: int, device: str, steps: int | None, repeats: int) -> tuple[float, int]:
    import torch
    import vmas

    env = vmas.make_env(
        scenario="dispersion", num_envs=batch, device=device, continuous_actions=True, n_agents=VMAS_AGENTS, seed=0
    )
    env.reset()
    g = torch.Generator(device=device).manual_seed(0)
    actions = [
        [(torch.rand((batch, 2), generator=g, device=device) * 2 - 1) * float(a.u_range) for a in env.agents]
        for _ in range(16)
    ]

    def one(i: int) -> None:
        env.step(actions[i % 16])

    return _time_loop(one, steps, repeats, _sync_fn(device))


# ---------------------------------------------------------------------------
# The command


def _row(impl: str, batch: int, agents: int, sec: float, steps: int) -> dict[str, Any]:
    return {
        "impl": impl,
        "batch": batch,
        "agents": agents,
        "steps_timed": steps,
        "ms_per_step": sec * 1e3,
        "agent_steps_per_s": batch * agents / sec,
    }


def _run_env(args: argparse.Namespace) -> int:
    import torch

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    try:
        batches = [int(b) for b in args.batch_sizes.split(",") if b.strip()]
    except ValueError:
        print(f"--batch-sizes must be comma-separated integers, got {args.batch_sizes!r}", file=sys.stderr)
        return 2
    if not batches or min(batches) < 1:
        print("--batch-sizes must be integers >= 1", file=sys.stderr)
        return 2
    if args.steps is not None and args.steps < 1:
        print("--steps must be >= 1", file=sys.stderr)
        return 2
    p = WorldParams(num_uavs=NUM_UAVS, num_nodes=NUM_NODES, comm="rc", obs="po", obs_profile=args.obs_profile)
    rows: list[dict[str, Any]] = []

    def note(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    t_start = time.perf_counter()
    note("bench env: numpy B=1")
    rows.append(_row("uavlink-numpy", 1, NUM_UAVS, *_ours_numpy(p, args.steps, args.repeats)))
    gym = _gym_single(p, args.steps, args.repeats)
    if gym is not None:
        note("bench env: gym DroneConnectEnv B=1")
        rows.append(_row("uavlink-gym", 1, NUM_UAVS, *gym))
    for b in batches:
        note(f"bench env: torch B={b} on {args.device}")
        rows.append(_row("uavlink-torch", b, NUM_UAVS, *_ours_torch(p, b, args.device, args.steps, args.repeats)))
    vmas_rows: list[dict[str, Any]] = []
    vmas_version = None
    if not args.no_vmas and _vmas_available():
        import vmas

        vmas_version = getattr(vmas, "__version__", None)
        for b in batches:
            note(f"bench env: vmas dispersion B={b} on {args.device}")
            vmas_rows.append(_row("vmas-dispersion", b, VMAS_AGENTS, *_vmas(b, args.device, args.steps, args.repeats)))
    ratio = {}
    for r in vmas_rows:
        ours = next(x for x in rows if x["impl"] == "uavlink-torch" and x["batch"] == r["batch"])
        ratio[str(r["batch"])] = ours["agent_steps_per_s"] / r["agent_steps_per_s"]
    result = {
        "bench": "env",
        "config": {
            "num_uavs": NUM_UAVS,
            "num_nodes": NUM_NODES,
            "comm": "rc",
            "obs": "po",
            "obs_profile": p.obs_profile,
            "device": args.device,
            "steps": args.steps,
            "repeats": args.repeats,
            "batch_sizes": batches,
            "torch_threads": torch.get_num_threads(),
            "vmas_scenario": "dispersion",
            "vmas_agents": VMAS_AGENTS,
        },
        "results": rows + vmas_rows,
        "vmas_available": vmas_version is not None or bool(vmas_rows),
        "ratio_vs_vmas": ratio,
        "targets": {"batched_4096_agent_steps_per_s": TARGET_BATCHED, "single_agent_steps_per_s": TARGET_SINGLE},
        "environment": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "numpy": np.__version__,
            "vmas": vmas_version,
            "machine": platform.machine(),
        },
        "wall_s": time.perf_counter() - t_start,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(_table(result))
    return 0


def _table(result: dict[str, Any]) -> str:
    cfg = result["config"]
    lines = [
        f"DroneConnect env throughput: M={cfg['num_uavs']} N={cfg['num_nodes']} RC+PO "
        f"(obs_profile {cfg.get('obs_profile', 'paper')}), step + observe, "
        f"random actions, device {cfg['device']}, torch threads {cfg['torch_threads']}",
        f"{'impl':18s} {'B':>6s} {'agents':>6s} {'ms/step':>10s} {'agent-steps/s':>15s} {'ours/VMAS':>10s}",
    ]
    for r in result["results"]:
        ratio = ""
        if r["impl"] == "uavlink-torch" and str(r["batch"]) in result["ratio_vs_vmas"]:
            ratio = f"{result['ratio_vs_vmas'][str(r['batch'])]:.2f}x"
        lines.append(
            f"{r['impl']:18s} {r['batch']:6d} {r['agents']:6d} {r['ms_per_step']:10.3f} "
            f"{r['agent_steps_per_s']:15,.0f} {ratio:>10s}"
        )
    if not result["vmas_available"]:
        lines.append("(vmas not installed: pip install 'uavlink[bench]' for the VMAS rows)")
    t = result["targets"]
    lines.append(
        f"targets (design.md#targets): >= {t['batched_4096_agent_steps_per_s']:,.0f} agent-steps/s at 4096 envs, "
        f">= {t['single_agent_steps_per_s']:,.0f} for one env"
    )
    return "\n".join(lines)
