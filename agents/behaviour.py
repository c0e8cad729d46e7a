"""What a UAV records of its choice: the behaviour's probability of the action it took.

A UAV's policy decodes one action (the actor's argmax or type-first decoding, or a rule), or,
with ``swarm.behaviour = sample`` (the default while the learner learns from the traffic), an
actor UAV draws it from the actor's softmax ``p``. With ``swarm.epsilon`` the UAV takes, with
that probability, a uniformly random legal action instead, so a recording covers more than the
policy's own choices. The behaviour policy is then ``(1 - epsilon) [a = decoded] + epsilon /
#legal`` (or ``(1 - epsilon) p(a) + epsilon / #legal``), and its log-probability of the action
taken travels in the ``act`` message (``bus.messages.Act.logp``) for off-policy learning.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class Choice(NamedTuple):
    """The action taken, the behaviour's log-probability of it, and whether it was drawn."""

    action: int
    logp: float
    explore: bool


class EpsilonGreedy:
    """``epsilon``-uniform exploration over a decoded action (``epsilon = 0``: the decoded
    action itself, log-probability 0)."""

    def __init__(self, epsilon: float, seed: int | list[int]) -> None:
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon={epsilon} is not allowed: expected 0 .. 1")
        self.epsilon = float(epsilon)
        self.rng = np.random.default_rng(seed)

    def choose(self, decoded: int, mask: np.ndarray) -> Choice:
        """The action to take given the policy's ``decoded`` one and the legal ``mask [N+1]``."""
        eps = self.epsilon
        if eps == 0.0:
            return Choice(decoded, 0.0, False)
        legal = np.flatnonzero(mask)
        explore = bool(self.rng.random() < eps)
        action = int(legal[self.rng.integers(legal.size)]) if explore else decoded
        return Choice(action, behaviour_logp(action, decoded, legal.size, eps), explore)

    def sample(self, logits: np.ndarray, mask: np.ndarray) -> Choice:
        """An action drawn from ``softmax(logits)`` (``[N+1]``, illegal ones at a large negative
        logit), or with ``epsilon`` uniformly among the legal ``mask``, and its log-probability."""
        z = np.asarray(logits, np.float64)
        p = np.exp(z - z.max())
        p /= p.sum()
        legal = np.flatnonzero(mask)
        eps = self.epsilon
        explore = eps > 0.0 and bool(self.rng.random() < eps)
        if explore:
            action = int(legal[self.rng.integers(legal.size)])
        else:
            action = min(int(np.searchsorted(np.cumsum(p), self.rng.random(), "right")), p.size - 1)
        prob = (1.0 - eps) * p[action] + (eps / legal.size if mask[action] else 0.0)
        return Choice(action, math.log(prob) if prob > 0 else -math.inf, explore)


def behaviour_logp(action: int, decoded: int, n_legal: int, epsilon: float) -> float:
    """``log P(action)`` under ``epsilon``-uniform exploration over ``decoded``."""
    p = epsilon / n_legal + (1.0 - epsilon) * (action == decoded)
    return math.log(p) if p > 0 else -math.inf
