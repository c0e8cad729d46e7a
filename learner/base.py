"""The contract every learning algorithm implements: one training loop, CLI and evaluator for all.

An algorithm owns its networks, its optimiser state and its own training ``BatchEnv``
(``train.n_envs`` episodes). The shared loop in ``learner/train.py`` calls ``iterate()`` until the
environment-step budget is spent, evaluates ``act(..., deterministic=True)`` on held-out seeds every
``train.eval_every`` environment steps, writes the metrics CSV and checkpoints through
``state_dict``/``load_state_dict``.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np

from sim.env import BatchEnv
from sim.obs import Observation


class Algorithm(abc.ABC):
    """One learner: ``iterate`` advances training, ``act`` is the policy it has learnt so far."""

    name: str = "base"

    @abc.abstractmethod
    def iterate(self) -> dict[str, float]:
        """Collect environment steps and do the updates of one iteration.

        Returns statistics of the iteration; it must contain ``env_steps`` (environment steps taken
        in this iteration, summed over the parallel episodes) and ``updates`` (gradient updates in
        this iteration); losses and entropies as further keys.
        """

    @abc.abstractmethod
    def act(self, env: BatchEnv, obs: Observation, deterministic: bool = True) -> np.ndarray:
        """Actions ``[B, N]`` for ``obs``; never an action the mask forbids."""

    @abc.abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume exactly: networks, optimisers, RNG states, buffers."""

    @abc.abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        """A learnt algorithm is a policy like the reference ones: deterministic actions."""
        return self.act(env, obs, deterministic=True)
