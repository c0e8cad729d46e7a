"""MAAC's networks (``learner.maac``): the shared discrete policy and the attention critic."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from learner.flat_values import FlatValues
from learner.policy_ops import mlp


class DiscretePolicy(nn.Module):
    """Shared actor: own flat observation -> logits over the N + 1 actions (mask applied later);
    ``values``: the value slopes it also reads (``train.value_features``), kept in the module so
    that the target and averaged copies carry their own."""

    def __init__(
        self, obs_dim: int, n_actions: int, hidden: int, values: FlatValues | None = None
    ) -> None:
        super().__init__()
        self.net = mlp([obs_dim, hidden, hidden, n_actions])
        self.values = values

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class AttentionCritic(nn.Module):
    """Shared attention critic: Q of every action of every agent, ``[S, N, A]``."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int, heads: int) -> None:
        super().__init__()
        if hidden % heads:
            raise ValueError(
                f"train.hidden={hidden} must be divisible by maac.attend_heads={heads}"
            )
        self.heads, self.head_dim, self.n_actions = heads, hidden // heads, n_actions
        self.sa_encoder = nn.Sequential(nn.Linear(obs_dim + n_actions, hidden), nn.LeakyReLU())
        self.s_encoder = nn.Sequential(nn.Linear(obs_dim, hidden), nn.LeakyReLU())
        self.key = nn.Linear(hidden, hidden, bias=False)  # the heads' key extractors, stacked
        self.selector = nn.Linear(hidden, hidden, bias=False)
        self.value = nn.Sequential(nn.Linear(hidden, hidden), nn.LeakyReLU())
        self.head_out = mlp([2 * hidden, hidden, n_actions])

    def forward(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``obs`` [S, N, D], ``actions`` [S, N] -> (Q of every action [S, N, A], logits)."""
        S, N, _ = obs.shape
        h, dh = self.heads, self.head_dim
        onehot = F.one_hot(actions, self.n_actions).to(obs.dtype)
        sa = self.sa_encoder(torch.cat([obs, onehot], dim=-1))  # [S, N, H]
        s = self.s_encoder(obs)
        keys = self.key(sa).view(S, N, h, dh).transpose(1, 2)  # [S, h, N, dh]
        values = self.value(sa).view(S, N, h, dh).transpose(1, 2)
        queries = self.selector(s).view(S, N, h, dh).transpose(1, 2)
        logits = queries @ keys.transpose(-1, -2)  # [S, h, N(i), N(j)]
        others = ~torch.eye(N, dtype=torch.bool)
        weights = torch.softmax((logits / math.sqrt(dh)).masked_fill(~others, -1e10), dim=-1)
        attended = (weights @ values).transpose(1, 2).reshape(S, N, h * dh)  # [S, N, H]
        q_all = self.head_out(torch.cat([s, attended], dim=-1))
        return q_all, logits.masked_fill(~others, 0.0)
