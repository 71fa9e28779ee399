"""Fixtures of the flight-stack tests: a small TorchScript stand-in with the exported actor's
interface (encode / aggregate / head, num_rounds, message_dim). Tests only, never shipped.

The stand-in is an actor file of the first version (TorchScript, no ``actor_api``), so the tests that
fly it also fly the legacy load path; its TorchScriptActorWarning is expected there and filtered."""

import warnings
from pathlib import Path

import pytest
import torch


class StandInActor(torch.nn.Module):
    """A heuristic with the actor's methods: fly toward the sensed nodes' centroid, damp the
    velocity, and move away from the neighbourhood's mean position learned over the mesh."""

    num_rounds: int
    message_dim: int

    def __init__(self, num_rounds: int = 2, message_dim: int = 64) -> None:
        super().__init__()
        self.num_rounds = num_rounds
        self.message_dim = message_dim
        g = torch.Generator().manual_seed(7)
        self.w = torch.nn.Parameter(torch.randn(message_dim - 8, 8, generator=g) * 0.5, requires_grad=False)
        self.q = torch.nn.Parameter(torch.randn(message_dim, message_dim, generator=g) * 0.05, requires_grad=False)

    @torch.jit.export
    def encode(self, self_feat: torch.Tensor, node_feat: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        m = node_mask.to(node_feat.dtype).unsqueeze(-1)  # [1,N,1]
        cnt = m.sum(dim=1).clamp(min=1.0)  # [1,1]
        off = (node_feat[..., 0:2] * m).sum(dim=1) / cnt  # [1,2] in r_s units
        basic = torch.cat([off, self_feat[:, 2:4], self_feat[:, 0:2], cnt / 10.0, torch.ones_like(cnt)], dim=-1)
        return torch.cat([basic, torch.tanh(basic @ self.w.t())], dim=-1)

    @torch.jit.export
    def aggregate(self, k: int, h: torch.Tensor, neigh_h: torch.Tensor, neigh_mask: torch.Tensor) -> torch.Tensor:
        allh = torch.cat([h.unsqueeze(1), neigh_h], dim=1)  # [1,1+J,d]
        mask = torch.cat([torch.ones_like(neigh_mask[:, :1]), neigh_mask], dim=1)
        score = (allh @ self.q @ h.unsqueeze(-1)).squeeze(-1) / (1.0 + k)  # [1,1+J]
        score = score.masked_fill(~mask, -1e9)
        w = torch.softmax(score, dim=-1).unsqueeze(-1)
        m = (w * allh).sum(dim=1)
        return 0.5 * h + 0.5 * m

    @torch.jit.export
    def head(self, h0: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        off, vel, pos = h0[:, 0:2], h0[:, 2:4], h0[:, 4:6]
        nb_pos = h[:, 4:6]
        return 5.0 * torch.tanh(3.0 * off - 4.0 * vel + 1.5 * (pos - nb_pos))


def pytest_collection_modifyitems(items):
    """Run this folder's tests one after another on one pytest-xdist worker (``--dist loadgroup``): their
    port bases (30000 and up, from the process id) overlap from file to file, which is safe only serially."""
    here = Path(__file__).resolve().parent
    for item in items:
        if here in Path(item.path).resolve().parents:
            item.add_marker(pytest.mark.xdist_group("flight"))
            if "standin_actor" in getattr(item, "fixturenames", ()):
                item.add_marker(pytest.mark.filterwarnings("ignore::policy.actor_file.TorchScriptActorWarning"))


def make_standin(path: Path, num_rounds: int = 2, message_dim: int = 64) -> Path:
    with warnings.catch_warnings():  # torch deprecates torch.jit.script / save; this builds a legacy file on purpose
        warnings.filterwarnings("ignore", category=DeprecationWarning, message=r".*torch\.jit")
        m = torch.jit.script(StandInActor(num_rounds, message_dim))
        torch.jit.save(m, str(path), _extra_files={"config.json": '{"stand_in": true}'})
    return path


@pytest.fixture(scope="session")
def standin_actor(tmp_path_factory) -> Path:
    return make_standin(tmp_path_factory.mktemp("actor") / "actor.pt")
