"""Small tensor operations the MAAC and MAPPO learners share: masking, sampling, targets, seeds."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch import nn

MASKED_LOGIT = -1e10  # what an illegal action's logit becomes; exp() of it is exactly 0

TRAIN_SEED_STRIDE = 10_000_000  # training episodes of seed s use seeds from (s + 1) * stride on,
# far from the held-out evaluation seeds (train.eval_seed, default 1e6, upwards)


def masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Logits with every action the boolean ``mask`` forbids set to ``MASKED_LOGIT``."""
    return logits.masked_fill(~mask, MASKED_LOGIT)


def gumbel_sample(logits: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """One categorical sample per row of (already masked) ``logits``, by the Gumbel-max trick."""
    u = torch.rand(logits.shape, generator=generator).clamp_(1e-20, 1.0 - 1e-7)
    return torch.argmax(logits - torch.log(-torch.log(u)), dim=-1)


def legal_argmax(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Greedy action among the legal ones (standby, index 0, is always legal)."""
    return torch.argmax(masked_logits(logits, mask), dim=-1)


def mlp(sizes: list[int], out_gain: float | None = None) -> nn.Sequential:
    """Linear layers with LeakyReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for k in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2:
            layers.append(nn.LeakyReLU())
    if out_gain is not None:
        last = layers[-1]
        assert isinstance(last, nn.Linear)
        nn.init.orthogonal_(last.weight, gain=out_gain)
        nn.init.zeros_(last.bias)
    return nn.Sequential(*layers)


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging ``target <- (1 - tau) target + tau source``."""
    for t_param, s_param in zip(target.parameters(), source.parameters(), strict=True):
        t_param.lerp_(s_param, tau)


def train_seeds(seed: int, iteration: int, n_envs: int) -> np.ndarray:
    """Episode seeds of one training iteration: fresh every time, never evaluation seeds."""
    start = (seed + 1) * TRAIN_SEED_STRIDE + iteration * n_envs
    return np.arange(start, start + n_envs, dtype=np.int64)


def set_threads(threads: int) -> None:
    """Apply ``train.threads`` (0 leaves torch's default)."""
    if threads > 0:
        torch.set_num_threads(threads)


def tensors_of(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """numpy arrays as (copied) tensors, so a state dict holds nothing but tensors and numbers."""
    return {name: torch.from_numpy(np.array(value, copy=True)) for name, value in arrays.items()}


def numpy_rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """A numpy generator's state as plain Python values."""
    return dict(rng.bit_generator.state)


def iter_minibatches(
    n_items: int, n_batches: int, rng: np.random.Generator
) -> Iterator[np.ndarray]:
    """A random permutation of ``range(n_items)`` cut into ``n_batches`` nearly equal parts."""
    order = rng.permutation(n_items)
    yield from np.array_split(order, min(n_batches, n_items))


def group_mean_matrix(group_of: np.ndarray) -> torch.Tensor:
    """``[N, N]`` float32: row i averages the agents of i's group (``r @ G.T`` = group means)."""
    onehot = np.eye(int(group_of.max()) + 1)[group_of]
    mean = onehot @ onehot.T / onehot.sum(0)[group_of][:, None]
    return torch.as_tensor(mean, dtype=torch.float32)


def agent_rewards(info: dict[str, Any], tc: Any) -> np.ndarray:
    """``[B, N]`` float32 per-agent rewards the credit is mixed from: each agent's own part of
    Eq. 11 plus ``credit_handoff`` of the handoff transfer (``info["handoff"]``, zero-sum over
    agents, so they still sum to the team reward)."""
    r = info["reward_agent"] + tc.credit_handoff * info["handoff"]
    return np.asarray(r, dtype=np.float32)


def credit_mix(reward_agent: torch.Tensor, group_mean: torch.Tensor, tc: Any) -> torch.Tensor:
    """The learning signal ``[..., N]`` of each agent: ``credit_own * r_i + credit_group *
    mean_{j in g(i)} r_j + credit_team * mean_j r_j`` from the per-agent rewards ``r``
    (``info["reward_agent"]``, whose sum over agents is the team reward of Eq. 11)."""
    r = reward_agent.to(group_mean.dtype)
    group = r @ group_mean.T
    team = r.mean(-1, keepdim=True)
    return tc.credit_own * r + tc.credit_group * group + tc.credit_team * team
