"""Config section of training from recordings (``hamrl replay train``, ``learner.offline``)."""

from __future__ import annotations

import dataclasses

from configs.schema import doc, require

METHODS = ("bc", "awbc", "maddpg")


@dataclasses.dataclass(frozen=True, kw_only=True)
class OfflineConfig:
    """How a policy is learnt from recorded steps, selected and reported."""

    method: str = doc(
        "bc (clone every recorded action) | awbc (clone each action weighted by exp(A / beta),"
        " A its advantage under a critic fit on the recorded per-agent returns) | maddpg (the"
        " hybrids' off-policy actor-critic update on the logged joint actions).",
        "awbc",
    )
    epochs: int = doc("Passes over the recorded steps (bc, awbc).", 120)
    batch_steps: int = doc("Joint steps per gradient step (each holds all N agents).", 32)
    lr: float = doc("Adam learning rate of the actor.", 1e-3)
    beta: float = doc(
        "awbc: temperature of the weights exp(A / (beta * std A)), in standard deviations of"
        " the advantage (small: only the best actions; large: plain cloning).",
        0.1,
    )
    max_weight: float = doc("awbc: the weights' clip (AWAC, IQL: 20-100).", 20.0)
    critic_epochs: int = doc("awbc: passes of the critic's regression on the returns.", 30)
    select_every: int = doc(
        "Evaluate on the validation seeds (train.eval_seed ..) every this many epochs and keep"
        " the best actor (model selection).",
        20,
    )
    select_episodes: int = doc("Validation episodes per selection.", 16)
    test_episodes: int = doc("Held-out episodes of the final, paired evaluation.", 16)
    test_seed: int = doc(
        "First seed of the final evaluation (neither training nor validation).", 2_000_000
    )

    def __post_init__(self) -> None:
        require(self.method in METHODS, "offline.method", self.method, " | ".join(METHODS))
        require(self.epochs >= 1, "offline.epochs", self.epochs, ">= 1")
        require(self.batch_steps >= 1, "offline.batch_steps", self.batch_steps, ">= 1")
        require(self.lr > 0, "offline.lr", self.lr, "> 0")
        require(self.beta > 0, "offline.beta", self.beta, "> 0")
        require(self.max_weight >= 1, "offline.max_weight", self.max_weight, ">= 1")
        require(self.critic_epochs >= 1, "offline.critic_epochs", self.critic_epochs, ">= 1")
        require(self.select_every >= 1, "offline.select_every", self.select_every, ">= 1")
        require(self.select_episodes >= 1, "offline.select_episodes", self.select_episodes, ">= 1")
        require(self.test_episodes >= 1, "offline.test_episodes", self.test_episodes, ">= 1")
        require(self.test_seed >= 0, "offline.test_seed", self.test_seed, ">= 0")
