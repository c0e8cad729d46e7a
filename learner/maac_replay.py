"""MAAC's replay: joint transitions of all N agents, and the n-step critic targets.

``n_step_targets`` turns one collected batch of episodes into the rows the buffer stores: per
step the discounted credit of the next n steps, the observation to bootstrap from and the
bootstrap factor ``gamma^m`` (0 when the episode ended inside the window). With n = 1 it gives
the reference's one-step rows unchanged (``maac.n_step``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

from learner.policy_ops import tensors_of

# one collected step: (obs, actions, credit [B, N], next obs, done [B], active [B]); the next obs
# a NextObs with the actions' values there where the learner reads them (train.value_features)
Step = tuple[Any, np.ndarray, np.ndarray, Any, np.ndarray, np.ndarray]


class NextObs(NamedTuple):
    """The observations to bootstrap from, gathered per env from different steps."""

    flat: np.ndarray  # [B, N, D]
    action_mask: np.ndarray  # [B, N, A]
    vfeat: np.ndarray | None = None  # [B, N, A] the actions' values (train.value_features)


class JointReplay:
    """Ring buffer of joint transitions (all N agents of one episode step), numpy storage;
    with ``values`` also the actions' values at both observations (``train.value_features``)."""

    FIELDS = ("obs", "mask", "action", "reward", "next_obs", "next_mask", "done", "discount")
    VALUE_FIELDS = ("vfeat", "next_vfeat")

    def __init__(
        self,
        capacity: int,
        n_agents: int,
        obs_dim: int,
        n_actions: int,
        gamma: float = 0.99,
        values: bool = False,
    ) -> None:
        self.capacity = capacity
        self.gamma = gamma
        self.fields = self.FIELDS + (self.VALUE_FIELDS if values else ())
        N, D, A = n_agents, obs_dim, n_actions
        self.data = {
            "obs": np.zeros((capacity, N, D), np.float32),
            "mask": np.zeros((capacity, N, A), bool),
            "action": np.zeros((capacity, N), np.int64),
            "reward": np.zeros((capacity, N), np.float32),  # each agent's credit (undivided)
            "next_obs": np.zeros((capacity, N, D), np.float32),
            "next_mask": np.zeros((capacity, N, A), bool),
            "done": np.zeros(capacity, np.float32),
            # the factor of the bootstrapped value in the target: gamma^k, 0 after the end
            "discount": np.zeros(capacity, np.float32),
        }
        for name in self.VALUE_FIELDS if values else ():
            self.data[name] = np.zeros((capacity, N, A), np.float32)
        self.cursor = 0
        self.size = 0

    def add(self, **batch: np.ndarray) -> None:
        """Append a batch of joint transitions (leading dim n), overwriting the oldest."""
        n = len(batch["reward"])
        rows = (self.cursor + np.arange(n)) % self.capacity
        for name in self.fields:
            self.data[name][rows] = batch[name]
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, n: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        rows = rng.integers(0, self.size, size=n)
        return {name: torch.from_numpy(self.data[name][rows]) for name in self.fields}

    def state_dict(self) -> dict[str, Any]:
        kept = {name: arr[: self.size] for name, arr in self.data.items()}
        return {"cursor": self.cursor, "size": self.size, "data": tensors_of(kept)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.cursor, self.size = int(state["cursor"]), int(state["size"])
        for name, tensor in state["data"].items():
            self.data[name][: self.size] = tensor.numpy()
        if "discount" not in state["data"]:  # a buffer saved before maac.n_step: one step
            self.data["discount"][: self.size] = self.gamma * (1.0 - self.data["done"][: self.size])


def n_step_targets(
    steps: list[Step], n: int, gamma: float
) -> list[tuple[np.ndarray, Any, np.ndarray, np.ndarray]]:
    """Per collected step t: the credit of steps t..t+n-1 discounted ``[B, N]``, the
    observation to bootstrap from (after step t+m-1, m <= n), whether the episode ended
    within the window ``[B]``, and the bootstrap factor ``gamma^m`` (0 if it ended)."""
    T = len(steps)
    out = []
    for t in range(T):
        ret = np.zeros_like(steps[t][2])
        factor = np.ones(ret.shape[0], np.float64)
        ended = np.zeros(ret.shape[0], bool)
        last = np.full(ret.shape[0], t)
        for s in range(t, min(t + n, T)):
            use = steps[s][5] & ~ended
            ret += (factor * use)[:, None].astype(np.float32) * steps[s][2]
            last = np.where(use, s, last)
            ended |= use & steps[s][4]
            factor = np.where(use, factor * gamma, factor)
        nxt = steps[t][3]  # n = 1: the next observation, discount gamma (1 - done)
        if (last != t).any():  # the bootstrap observation of each env: after step last
            flat = np.stack([steps[int(s)][3].flat[b] for b, s in enumerate(last)])
            mask = np.stack([steps[int(s)][3].action_mask[b] for b, s in enumerate(last)])
            vfeat = None
            if getattr(nxt, "vfeat", None) is not None:  # the values at the same observation
                vfeat = np.stack([steps[int(s)][3].vfeat[b] for b, s in enumerate(last)])
            nxt = NextObs(flat, mask, vfeat)
        out.append((ret, nxt, ended, np.where(ended, 0.0, factor)))
    return out
