"""The decision of one agent at one step, written once for the live agent,
``uavlink replay`` and the env reference rollout.

Pure: no sockets, no clock. The K message rounds are explicit method calls
so that the caller does the I/O in between (live: the mesh; replay: the
recorded embeddings; env reference: the other agents' h in memory).

The exported TorchScript actor is used exactly as::

    h0 = m.encode(self_feat[1,4], node_feat[1,N,5], node_mask[1,N], uav_feat[1,M,5], uav_mask[1,M])
    h = h0
    for k in range(m.num_rounds):
        h = m.aggregate(k, h, neigh_h[1,J,d], neigh_mask[1,J], pos[1,2], neigh_pos[1,J,2])   # neighbours' h_{k}
    force = m.head(h0, h)

A message's payload is float32: the sender's h (d values) followed, for an actor with ``message_pos``,
by the sender's own position (x, y in env metres, from its own telemetry; design.md#observation-and-messages). Actor files of the
first version (no ``actor_api`` attribute) take the node-only encode and the position-free aggregate.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.world.dynamics import (
    clip_force,
    clip_norm,
    reference_trajectory,
    reference_velocity,
    velocity_setpoint,
)
from uavlink.world.frames import env_to_ned, env_vel_to_ned
from uavlink.world.observation import encode_nodes, encode_self, encode_uav_pairs
from uavlink.world.params import OBS_PROFILES, WorldParams

ALT_GAIN_1_S = 1.0
"""Vertical velocity per metre of altitude error (the env is 2-D; the agent holds altitude)."""
ALT_VZ_MAX_M_S = 1.0
ROWS_MIN = 16
"""Every actor call runs on at least this many rows (see ``Actor._pad_count``)."""


class ActorLoadError(RuntimeError):
    pass


def actor_obs_profile(m: Any) -> str:
    """The observation profile of a loaded actor module: its ``obs_profile``, or for an actor file written
    before that attribute existed its ``uav_entities`` boolean (True: 'sensed'); 'paper' when it has neither
    (the node-only first version)."""
    profile = getattr(m, "obs_profile", None)
    if profile is None:
        return "sensed" if bool(getattr(m, "uav_entities", False)) else "paper"
    if profile not in OBS_PROFILES:
        raise ActorLoadError(f"the actor's obs_profile must be one of {OBS_PROFILES}, got {profile!r}")
    return str(profile)


class Actor:
    """numpy front-end of the exported TorchScript actor (single thread, no grad: deterministic)."""

    def __init__(self, path: str | Path) -> None:
        import torch

        torch.set_num_threads(1)
        self._torch = torch
        path = Path(path)
        if not path.is_file():
            raise ActorLoadError(f"checkpoint not found: {path}")
        extra = {"config.json": ""}
        from policy.actor_file import ActorFileError, load_actor_file  # weights-only; TorchScript with a warning

        try:
            self.m = load_actor_file(path, extra)
        except ActorFileError as exc:
            raise ActorLoadError(str(exc)) from None
        except Exception as exc:  # noqa: BLE001 - any load failure is a bad checkpoint
            raise ActorLoadError(f"cannot load actor {path}: {exc}") from exc
        self.m.eval()
        for name in ("encode", "aggregate", "head"):
            if not hasattr(self.m, name):
                raise ActorLoadError(f"{path}: the actor has no method {name!r}")
        self.num_rounds = int(self.m.num_rounds)
        self.message_dim = int(self.m.message_dim)
        self.api = int(getattr(self.m, "actor_api", 1))
        self.obs_profile = actor_obs_profile(self.m)
        """'paper' or 'sensed' (``uavlink.world.OBS_PROFILES``): whether encode reads the UAV entities."""
        self.message_pos = bool(getattr(self.m, "message_pos", False))
        self.payload_dim = self.message_dim + (2 if self.message_pos else 0)
        """float32 values in one message: h, then the position when the actor uses it."""
        self.path = path
        self.config: dict[str, Any] = {}
        raw = extra.get("config.json") or getattr(self.m, "config_json", "")
        if raw:
            try:
                self.config = json.loads(raw)
            except (TypeError, ValueError):
                self.config = {}
        self.digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]

    def warmup(self, p: WorldParams, calls: int = 3, batch_sizes: Sequence[int] = (1,)) -> None:
        """Run a few decisions on zeros with the mission's shapes (alone, and batched ``batch_sizes`` at a
        time): TorchScript profiles and optimises a method on its first calls (about 0.2 s here), which
        must not land in the first control period."""
        inp = StepInputs(
            0,
            np.full(2, p.area_m / 2, np.float32),
            np.zeros(2, np.float32),
            p.altitude_m,
            np.zeros(0, np.int64),
            np.zeros((0, 2), np.float32),
            np.zeros((0, 2), np.float32),
        )
        for a in sorted(set(batch_sizes)):
            for _ in range(calls):
                decide_all(self, p, [inp] * a, np.zeros((a, a), bool), batched=a > 1)

    def _t(self, x: np.ndarray) -> Any:
        return self._torch.from_numpy(np.ascontiguousarray(x))

    # Every call goes through _pad: at least ROWS_MIN agent rows, and enough dummy agents that sense every
    # slot that each entity encoder sees ROWS_MIN rows too. MKL's sgemm gives a row the same bits for any
    # row count from 16 up (fewer rows take gemv / small-M kernels that round differently), so an agent's
    # outputs never depend on how many others share the call: a batched decision is the lone one, bit
    # for bit (tests/flight/test_batching.py checks it on the machine it runs on).
    def _pad_count(self, a: int, n: int, k: int) -> tuple[int, int]:
        full = -(-ROWS_MIN // max(n, 1))
        if self.obs_profile == "sensed" and self.api >= 2 and k:
            full = max(full, -(-ROWS_MIN // k))
        return full, max(ROWS_MIN - a - full, 0)

    def encode(
        self,
        self_feat: np.ndarray,
        node_feat: np.ndarray,
        node_mask: np.ndarray,
        uav_feat: np.ndarray,
        uav_mask: np.ndarray,
    ) -> np.ndarray:
        """h0 [A, d] of A agents' observations ([A, ...] each, as :class:`AgentObservation` rows)."""
        a, n, k = self_feat.shape[0], node_feat.shape[1], uav_feat.shape[1]
        full, empty = self._pad_count(a, n, k)
        pad = full + empty

        def rows(x: np.ndarray, fill_full: bool = False) -> np.ndarray:
            extra = np.zeros((pad,) + x.shape[1:], x.dtype)
            if fill_full:
                extra[:full] = True
            return np.concatenate([x, extra])

        t = self._t
        with self._torch.no_grad():
            sf, nf, nm = t(rows(self_feat)), t(rows(node_feat)), t(rows(node_mask, True))
            if self.api == 1:
                out = self.m.encode(sf, nf, nm)
            else:
                out = self.m.encode(sf, nf, nm, t(rows(uav_feat)), t(rows(uav_mask, True)))
        return out.numpy()[:a].astype(np.float32)

    def aggregate(
        self, k: int, h: np.ndarray, neigh_h: np.ndarray, neigh_mask: np.ndarray, pos: np.ndarray, neigh_pos: np.ndarray
    ) -> np.ndarray:
        """h_k [A, d] of A agents from their h_{k-1} [A, d] and received slots ([A, J, ...])."""
        a = h.shape[0]
        pad = max(ROWS_MIN - a, 0)
        rows = lambda x: np.concatenate([x, np.zeros((pad,) + x.shape[1:], x.dtype)])
        t = self._t
        with self._torch.no_grad():
            if self.api == 1:
                out = self.m.aggregate(k, t(rows(h)), t(rows(neigh_h)), t(rows(neigh_mask)))
            else:
                out = self.m.aggregate(
                    k, t(rows(h)), t(rows(neigh_h)), t(rows(neigh_mask)), t(rows(pos)), t(rows(neigh_pos))
                )
        return out.numpy()[:a].astype(np.float32)

    def head(self, h0: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Mean force [A, 2] in newtons."""
        a = h0.shape[0]
        pad = max(ROWS_MIN - a, 0)
        rows = lambda x: np.concatenate([x, np.zeros((pad,) + x.shape[1:], x.dtype)])
        with self._torch.no_grad():
            return self.m.head(self._t(rows(h0)), self._t(rows(h))).numpy()[:a].astype(np.float32)


@dataclass(frozen=True)
class StepInputs:
    """Everything one decision depends on, besides the neighbours' messages (all env frame, float32)."""

    step: int
    pos_xy_m: np.ndarray  # [2] measured own position (x east, y north)
    vel_xy_m_s: np.ndarray  # [2] measured own velocity
    alt_m: float  # measured altitude above home
    node_idx: np.ndarray  # [n] int, sensed nodes
    node_pos_m: np.ndarray  # [n, 2]
    node_vel_m_s: np.ndarray  # [n, 2]
    uav_idx: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # [u] int, sensed other UAVs
    uav_pos_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))  # [u, 2]
    uav_vel_m_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))  # [u, 2]
    vref_xy_m_s: np.ndarray | None = None
    """[2] the velocity reference carried from the last step (setpoint rule 'reference'); None: the
    'rebase' rule, the setpoint built on the measured velocity."""
    pref_xy_m: np.ndarray | None = None
    """[2] the position reference carried from the last step (setpoint rule 'trajectory', with
    ``vref_xy_m_s``); None: no position in the setpoint."""

    def to_json(self) -> dict[str, Any]:
        pairs = lambda a: [[float(x), float(y)] for x, y in a]
        return {
            "step": self.step,
            "pos_xy_m": [float(v) for v in self.pos_xy_m],
            "vel_xy_m_s": [float(v) for v in self.vel_xy_m_s],
            "alt_m": float(self.alt_m),
            "node_idx": [int(i) for i in self.node_idx],
            "node_pos_m": pairs(self.node_pos_m),
            "node_vel_m_s": pairs(self.node_vel_m_s),
            "uav_idx": [int(i) for i in self.uav_idx],
            "uav_pos_m": pairs(self.uav_pos_m),
            "uav_vel_m_s": pairs(self.uav_vel_m_s),
        } | (
            ({} if self.vref_xy_m_s is None else {"vref_xy_m_s": [float(v) for v in self.vref_xy_m_s]})
            | ({} if self.pref_xy_m is None else {"pref_xy_m": [float(v) for v in self.pref_xy_m]})
        )

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> StepInputs:
        n, u = len(d["node_idx"]), len(d.get("uav_idx", []))
        return cls(
            int(d["step"]),
            np.asarray(d["pos_xy_m"], np.float32),
            np.asarray(d["vel_xy_m_s"], np.float32),
            float(d["alt_m"]),
            np.asarray(d["node_idx"], np.int64),
            np.asarray(d["node_pos_m"], np.float32).reshape(n, 2),
            np.asarray(d["node_vel_m_s"], np.float32).reshape(n, 2),
            np.asarray(d.get("uav_idx", []), np.int64),
            np.asarray(d.get("uav_pos_m", []), np.float32).reshape(u, 2),
            np.asarray(d.get("uav_vel_m_s", []), np.float32).reshape(u, 2),
            np.asarray(d["vref_xy_m_s"], np.float32) if "vref_xy_m_s" in d else None,
            np.asarray(d["pref_xy_m"], np.float32) if "pref_xy_m" in d else None,
        )


@functools.lru_cache(maxsize=16)
def _fo(p: WorldParams) -> WorldParams:
    return p.replace(obs="fo")


@dataclass(frozen=True)
class AgentObservation:
    """One agent's encoded observation, shaped as one row of the env's (A = 1)."""

    self_feat: np.ndarray  # [1, 4]
    node_feat: np.ndarray  # [1, N, 5]
    node_mask: np.ndarray  # [1, N] bool
    uav_feat: np.ndarray  # [1, M, 5]
    uav_mask: np.ndarray  # [1, M] bool

    def rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The arguments of ``Actor.encode``, in order."""
        return self.self_feat, self.node_feat, self.node_mask, self.uav_feat, self.uav_mask


def _slots(
    k: int, idx: np.ndarray, pos_m: np.ndarray, vel_m_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sensed entities (indices, positions, velocities) in their slots of K: ([1,K,2], [1,K,2], [1,1,K])."""
    pos = np.zeros((1, k, 2), np.float32)
    vel = np.zeros((1, k, 2), np.float32)
    mask = np.zeros((1, 1, k), bool)
    if len(idx):
        pos[0, idx] = pos_m
        vel[0, idx] = vel_m_s
        mask[0, 0, idx] = True
    return pos, vel, mask


def observation(inp: StepInputs, p: WorldParams) -> AgentObservation:
    """The agent's observation through the shared encoding. The sensed sets are the world's (FO: all, PO: r_s);
    unsensed slots are zero and masked, as in the env. The features are relative to the agent's own
    measured state (its telemetry), the entities' states are the world feed's."""
    pos = inp.pos_xy_m.reshape(1, 1, 2).astype(np.float32)
    vel = inp.vel_xy_m_s.reshape(1, 1, 2).astype(np.float32)
    node_pos, node_vel, mask = _slots(p.num_nodes, inp.node_idx, inp.node_pos_m, inp.node_vel_m_s)
    self_feat = encode_self(pos, vel, p)  # [1,1,4]
    feat, _ = encode_nodes(pos, node_pos, node_vel, _fo(p))  # raw features, the world's mask below
    feat = feat * mask[..., None].astype(np.float32)
    uav_pos, uav_vel, umask = _slots(p.num_uavs, inp.uav_idx, inp.uav_pos_m, inp.uav_vel_m_s)
    ufeat, _ = encode_uav_pairs(pos, vel, uav_pos, uav_vel, p)  # [1,1,M,5]
    ufeat = ufeat * umask[..., None].astype(np.float32)
    return AgentObservation(self_feat[:, 0], feat[:, 0], mask[:, 0], ufeat[:, 0], umask[:, 0])


def obs_digest(o: AgentObservation) -> str:
    h = hashlib.sha256()
    for a in (o.self_feat, o.node_feat, o.node_mask.astype(np.float32), o.uav_feat, o.uav_mask.astype(np.float32)):
        h.update(np.ascontiguousarray(a, dtype="<f4").tobytes())
    return h.hexdigest()[:32]


def emb_digest(h: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(h, dtype="<f4").tobytes()).hexdigest()[:16]


def b64_f32(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype="<f4").tobytes()).decode()


def f32_b64(s: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(s), dtype="<f4").astype(np.float32)


def wall_guard(pos_xy_m: np.ndarray, v_xy_m_s: np.ndarray, p: WorldParams) -> np.ndarray:
    """The env clamps positions to the area and zeroes the velocity into a wall; a vehicle cannot be
    clamped, so the setpoint is cut to stop at the wall within this step."""
    v = v_xy_m_s.copy()
    nxt = pos_xy_m + v * np.float32(p.dt_s)
    for a in range(2):
        if nxt[a] > p.area_m:
            v[a] = np.float32((p.area_m - pos_xy_m[a]) / p.dt_s)
        elif nxt[a] < 0.0:
            v[a] = np.float32((0.0 - pos_xy_m[a]) / p.dt_s)
    return v


def altitude_hold_vd(alt_m: float, target_alt_m: float) -> float:
    """NED down velocity that holds the mission altitude."""
    vd = ALT_GAIN_1_S * (alt_m - target_alt_m)
    return float(np.float32(max(-ALT_VZ_MAX_M_S, min(ALT_VZ_MAX_M_S, vd))))


@dataclass
class Decision:
    force_n: np.ndarray  # [2] clipped
    v_sp_xy_m_s: np.ndarray  # [2] env frame
    v_sp_ned_m_s: np.ndarray  # [3] float32, what is sent
    h_sent: list  # per round, the embedding this agent sent (h_0 .. h_{K-1})
    accel_ned_m_s2: np.ndarray | None = None  # [3] float32 feedforward sent with it (rule 'reference')
    pos_sp_xy_m: np.ndarray | None = None  # [2] env frame position reference (rule 'trajectory')
    pos_sp_ned_m: np.ndarray | None = None  # [3] float32 position setpoint sent with it (rule 'trajectory')
    vref_next_xy_m_s: np.ndarray | None = None  # [2] the velocity reference after the walls (rule 'trajectory')


class AgentDecision:
    """One step of one agent, driven by the caller round by round.

    Each actor call can be made by the caller instead (``h0=``, ``h=``, ``force=``): the agent process
    batches the calls of its agents (:mod:`uavlink.flight.agent.batching`) and hands each its own row."""

    def __init__(
        self,
        actor: Actor,
        p: WorldParams,
        index: int,
        inp: StepInputs,
        obs: AgentObservation | None = None,
        h0: np.ndarray | None = None,
    ) -> None:
        self.actor, self.p, self.index, self.inp = actor, p, index, inp
        self.obs = o = observation(inp, p) if obs is None else obs
        self.digest = obs_digest(o)
        self.h0 = actor.encode(*o.rows()) if h0 is None else h0
        self.h = self.h0
        self.pos = inp.pos_xy_m.reshape(1, 2).astype(np.float32)
        self.round = 0
        self.sent: list[np.ndarray] = []

    def message(self) -> np.ndarray:
        """The payload to broadcast in the current round: h_{round}, then the own position if the actor uses it."""
        payload = self.h[0].copy()
        if self.actor.message_pos:
            payload = np.concatenate([payload, self.pos[0]]).astype(np.float32)
        self.sent.append(payload)
        return payload

    def aggregate_args(self, neigh_h: np.ndarray, neigh_mask: np.ndarray, neigh_pos: np.ndarray) -> tuple:
        """The arguments of this round's ``Actor.aggregate`` call."""
        return self.round, self.h, neigh_h, neigh_mask, self.pos, neigh_pos

    def receive(
        self, neigh_h: np.ndarray, neigh_mask: np.ndarray, neigh_pos: np.ndarray, h: np.ndarray | None = None
    ) -> None:
        self.h = self.actor.aggregate(*self.aggregate_args(neigh_h, neigh_mask, neigh_pos)) if h is None else h
        self.round += 1

    def finish(self, force: np.ndarray | None = None) -> Decision:
        assert self.round == self.actor.num_rounds, "finish() before all rounds"
        raw = self.actor.head(self.h0, self.h) if force is None else force
        f = clip_force(raw.reshape(1, 2).astype(np.float32), self.p)
        vel = self.inp.vel_xy_m_s.reshape(1, 2).astype(np.float32)
        pos_xy = pos_ned = vref_next = None
        if self.inp.vref_xy_m_s is None:
            v = velocity_setpoint(vel, f, self.p)[0]
            accel = None
        elif self.inp.pref_xy_m is None:
            ref, ff = reference_velocity(self.inp.vref_xy_m_s.reshape(1, 2).astype(np.float32), vel, f, self.p)
            v, accel = ref[0], ff[0]
        else:
            pos_xy, vref_next, v, accel = self._trajectory(vel, f)
        guarded = wall_guard(self.inp.pos_xy_m.astype(np.float32), v.astype(np.float32), self.p)
        if pos_xy is None:
            vd = altitude_hold_vd(self.inp.alt_m, self.p.altitude_m)
        else:  # the vehicle's vertical position loop holds the mission altitude of the position setpoint
            vd = 0.0
            pos_ned = env_to_ned(pos_xy.reshape(1, 2), np.float32(self.p.altitude_m), self.p.area_m)[0]
            pos_ned = pos_ned.astype(np.float32)
        ned = env_vel_to_ned(guarded.reshape(1, 2), np.float32(vd))[0].astype(np.float32)
        acc_ned = None
        if accel is not None:
            # the wall guard's cut is part of the reference's change; the sum stays within the response's limit
            accel = accel + (guarded - v) * np.float32(1.0 / self.p.dt_s)
            accel = clip_norm(accel.reshape(1, 2).astype(np.float32), self.p.response_accel_max_m_s2)[0]
            acc_ned = env_vel_to_ned(accel.reshape(1, 2), np.float32(0.0))[0].astype(np.float32)
        return Decision(f[0], guarded, ned, self.sent, acc_ned, pos_xy, pos_ned, vref_next)

    def _trajectory(self, vel: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, ...]:
        """Rule 'trajectory': the next position and velocity references, the velocity setpoint and its
        feedforward
        (:func:`uavlink.world.dynamics.reference_trajectory`, the env's point mass beside the vehicle)."""
        row = lambda a: a.reshape(1, 2).astype(np.float32)
        assert self.inp.vref_xy_m_s is not None and self.inp.pref_xy_m is not None
        pos, vref, ref, ff = reference_trajectory(
            row(self.inp.pref_xy_m), row(self.inp.vref_xy_m_s), row(self.inp.pos_xy_m), vel, f, self.p
        )
        return pos[0].astype(np.float32), vref[0].astype(np.float32), ref[0], ff[0]


def neighbour_slots(
    received: dict[int, np.ndarray], index: int, num_uavs: int, actor: Actor
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """{sender: payload} -> (h [1, J, d], mask [1, J], positions [1, J, 2]) with J = max(M - 1, 1), slots by
    sender index skipping ``index``. Positions stay 0 for an actor without ``message_pos``."""
    j = max(num_uavs - 1, 1)
    d = actor.message_dim
    h = np.zeros((1, j, d), np.float32)
    mask = np.zeros((1, j), bool)
    pos = np.zeros((1, j, 2), np.float32)
    for s, e in received.items():
        if s == index or not 0 <= s < num_uavs:
            continue
        slot = s if s < index else s - 1
        h[0, slot] = e[:d]
        if actor.message_pos:
            pos[0, slot] = e[d : d + 2]
        mask[0, slot] = True
    return h, mask, pos


def decide_all(
    actor: Actor, p: WorldParams, inputs: Sequence[StepInputs], adjacency: np.ndarray, batched: bool = False
) -> tuple[list[Decision], list[AgentDecision]]:
    """All agents' decisions with in-memory messages along ``adjacency`` [M, M] (receiver j hears i iff adj[i, j]).

    The env reference rollout uses this; it calls the same per-agent code as a live agent. ``batched``
    makes one actor call per stage for all of them, as an agent process does for its agents."""
    m = len(inputs)
    if not batched:
        ds = [AgentDecision(actor, p, i, inputs[i]) for i in range(m)]
    else:
        obs = [observation(inp, p) for inp in inputs]
        h0 = actor.encode(*(np.concatenate(col) for col in zip(*(o.rows() for o in obs))))
        ds = [AgentDecision(actor, p, i, inputs[i], obs=obs[i], h0=h0[i : i + 1]) for i in range(m)]
    for _ in range(actor.num_rounds):
        msgs = [d.message().copy() for d in ds]
        slots = [
            neighbour_slots({i: msgs[i] for i in range(m) if i != j and adjacency[i, j]}, j, m, actor) for j in range(m)
        ]
        if not batched:
            for d, sl in zip(ds, slots):
                d.receive(*sl)
            continue
        args = [d.aggregate_args(*sl) for d, sl in zip(ds, slots)]
        h = actor.aggregate(args[0][0], *(np.concatenate(col) for col in zip(*(a[1:] for a in args))))
        for j, (d, sl) in enumerate(zip(ds, slots)):
            d.receive(*sl, h=h[j : j + 1])
    if not batched:
        return [d.finish() for d in ds], ds
    force = actor.head(np.concatenate([d.h0 for d in ds]), np.concatenate([d.h for d in ds]))
    return [d.finish(force=force[j : j + 1]) for j, d in enumerate(ds)], ds
