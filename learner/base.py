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

    def _update(self) -> dict[str, float]:
        """One gradient update from the replay buffer (off-policy learners); loss statistics."""
        raise NotImplementedError(f"{type(self).__name__} has no replay-buffer update")

    def run_updates(self, n_updates: int) -> dict[str, float]:
        """Do ``n_updates`` calls of the algorithm's ``_update()``; return the mean of each loss
        statistic plus ``updates``, and count them in ``total_updates``."""
        sums: dict[str, float] = {}
        for _ in range(n_updates):
            for key, value in self._update().items():
                sums[key] = sums.get(key, 0.0) + value
        self.total_updates += n_updates
        return {"updates": float(n_updates), **{k: v / max(n_updates, 1) for k, v in sums.items()}}

    # ------------------------------------------------------------------ shared checkpoint state
    #: attributes with ``state_dict()``/``load_state_dict()`` (networks, optimisers, buffers)
    stateful: tuple[str, ...] = ()
    rng: np.random.Generator
    generator: Any  # torch.Generator
    iteration: int = 0
    total_env_steps: int = 0
    total_updates: int = 0

    def common_state(self) -> dict[str, Any]:
        """``state_dict`` of every ``stateful`` attribute, RNG states and counters, by name."""
        from learner.policy_ops import numpy_rng_state

        return {
            "algo": self.name,
            **{name: getattr(self, name).state_dict() for name in self.stateful},
            "rng": numpy_rng_state(self.rng),
            "generator": self.generator.get_state(),
            "counters": {
                "iteration": self.iteration,
                "env_steps": self.total_env_steps,
                "updates": self.total_updates,
            },
        }

    def load_common_state(self, state: dict[str, Any]) -> None:
        """Restore what ``common_state`` returned (after checking it is this algorithm's)."""
        if state.get("algo") != self.name:
            raise ValueError(
                f"checkpoint algo={state.get('algo')!r} cannot load into {self.name!r}"
            )
        for name in self.stateful:
            getattr(self, name).load_state_dict(state[name])
        self.rng.bit_generator.state = state["rng"]
        self.generator.set_state(state["generator"])
        counters = state["counters"]
        self.iteration = int(counters["iteration"])
        self.total_env_steps = int(counters["env_steps"])
        self.total_updates = int(counters["updates"])

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume exactly (default: ``common_state``)."""
        return self.common_state()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned (default: ``load_common_state``)."""
        self.load_common_state(state)

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        """A learnt algorithm is a policy like the reference ones: deterministic actions."""
        return self.act(env, obs, deterministic=True)
