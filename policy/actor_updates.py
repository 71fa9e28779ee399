"""The update functions f_upd(h_{k-1}, m_k) of the neighbour rounds (``TrainConfig.update_fn``).

One small module each: a GRU cell (the paper's suggestion), an MLP, and two residual forms that start
as the no-message function of their weights. ``policy.actor`` builds them through ``make_update`` and
re-exports them, so checkpoints and tests find them there.
"""

import torch
from torch import Tensor, nn

from .actor_layers import MLP1, init_linear


class GRUUpdate(nn.Module):
    """f_upd(h, m) = GRUCell(input=m, hidden=h)."""

    def __init__(self, d: int, generator: torch.Generator | None) -> None:
        super().__init__()
        self.cell = nn.GRUCell(d, d)
        for w in (self.cell.weight_ih, self.cell.weight_hh):
            for chunk in w.data.chunk(3, 0):
                nn.init.orthogonal_(chunk, generator=generator)
        nn.init.zeros_(self.cell.bias_ih)
        nn.init.zeros_(self.cell.bias_hh)

    def forward(self, h: Tensor, m: Tensor) -> Tensor:
        return self.cell(m, h)


class MLPUpdate(nn.Module):
    """f_upd(h, m) = MLP([h; m]) (one hidden ReLU layer)."""

    def __init__(self, d: int, generator: torch.Generator | None) -> None:
        super().__init__()
        self.mlp = MLP1(2 * d, d, d, generator)

    def forward(self, h: Tensor, m: Tensor) -> Tensor:
        return self.mlp(torch.cat([h, m], dim=-1))


class ResidualUpdate(nn.Module):
    """f_upd(h, m) = h + MLP([h; m]) with the MLP's output layer at zero: at initialisation h_k = h_{k-1},
    so an actor with messages starts as the one without (nocomm) and the round adds only what it learns."""

    def __init__(self, d: int, generator: torch.Generator | None) -> None:
        super().__init__()
        self.mlp = MLP1(2 * d, d, d, generator, out_gain=0.0)

    def forward(self, h: Tensor, m: Tensor) -> Tensor:
        return h + self.mlp(torch.cat([h, m], dim=-1))


class ResidualLNUpdate(nn.Module):
    """f_upd(h, m) = h + W2 tanh(W1 LayerNorm([h; m])), W2 at zero: ``ResidualUpdate`` with units that
    cannot die. The ReLU units of 'residual' went inactive on every input during training
    (results/README.md, "Do the messages help?"); the LayerNorm keeps their inputs at unit scale and
    tanh passes a gradient on both sides of zero."""

    def __init__(self, d: int, generator: torch.Generator | None) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(2 * d)
        self.fc1 = init_linear(nn.Linear(2 * d, d), 1.0, generator)
        self.fc2 = init_linear(nn.Linear(d, d), 0.0, generator)

    def forward(self, h: Tensor, m: Tensor) -> Tensor:
        return h + self.fc2(torch.tanh(self.fc1(self.norm(torch.cat([h, m], dim=-1)))))


def make_update(update_fn: str, d: int, generator: torch.Generator | None) -> nn.Module:
    if update_fn == "gru":
        return GRUUpdate(d, generator)
    if update_fn == "residual":
        return ResidualUpdate(d, generator)
    if update_fn == "residual_ln":
        return ResidualLNUpdate(d, generator)
    return MLPUpdate(d, generator)
