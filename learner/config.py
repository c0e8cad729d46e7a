"""Config section of the learners: algorithm, networks and training schedule."""

from __future__ import annotations

import dataclasses

from sim.config import doc, require

ALGOS = ("hamrl", "maac", "hama", "mappo", "hamrl_nomsg", "hamrl_notemporal", "hamrl_noleader")


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Training of one algorithm on the batch simulator (paper defaults)."""

    algo: str = doc(
        "hamrl | maac | hama | mappo | hamrl_nomsg | hamrl_notemporal | hamrl_noleader.", "hamrl"
    )
    seed: int = doc("Seed of networks, exploration and training episodes.", 0)
    lr: float = doc("Learning rate of actor and critic (paper: 1e-3).", 1e-3)
    hidden: int = doc("Hidden width of every network (paper: 128).", 128)
    gamma: float = doc("Discount factor (paper: 0.99).", 0.99)
    tau: float = doc("Soft target update rate.", 0.01)
    buffer_size: int = doc("Replay buffer capacity in agent transitions (paper: 1e6).", 1_000_000)
    batch_size: int = doc(
        "Minibatch size in agent transitions, rounded up to whole joint steps (paper: 1024).", 1024
    )
    n_envs: int = doc("Parallel episodes (paper: 20).", 20)
    env_steps: int = doc("Total environment steps (batched steps x n_envs) to train for.", 200_000)
    updates_per_step: int = doc(
        "Gradient updates per batched environment step (MAAC; the swarm's online learner).", 1
    )
    hybrid_updates_per_step: int = doc(
        "HAMRL/HAMA/ablations: gradient updates per batched environment step in training (2: at 1"
        " the critic lags and some seeds collapse on configs/ci.toml).",
        2,
    )
    warmup_steps: int = doc("Environment steps collected before the first update.", 2_000)
    eval_every: int = doc("Evaluate every this many environment steps.", 20_000)
    eval_episodes: int = doc("Episodes per evaluation (fixed held-out seeds).", 16)
    eval_seed: int = doc("First held-out evaluation seed.", 1_000_000)
    checkpoint_every: int = doc("Checkpoint every this many environment steps.", 50_000)
    threads: int = doc("torch intra-op threads (0 = leave torch's default).", 1)
    reward_scale: float = doc(
        "HAMRL/HAMA learn on reward_scale * team reward / N (one Q scale at any swarm size).", 1.0
    )
    entropy_coef: float = doc(
        "HAMRL/HAMA: weight of the policy-entropy bonus in the actor loss (keeps exploring).", 0.05
    )
    buffer_gb: float = doc("Most memory the replay buffer may take, GB (caps buffer_size).", 4.0)

    def __post_init__(self) -> None:
        require(self.algo in ALGOS, "train.algo", self.algo, " | ".join(ALGOS))
        require(self.lr > 0, "train.lr", self.lr, "> 0")
        require(self.hidden >= 4, "train.hidden", self.hidden, ">= 4")
        require(0 <= self.gamma <= 1, "train.gamma", self.gamma, "0..1")
        require(0 < self.tau <= 1, "train.tau", self.tau, "0 < tau <= 1")
        require(self.buffer_size >= 1, "train.buffer_size", self.buffer_size, ">= 1")
        require(self.batch_size >= 1, "train.batch_size", self.batch_size, ">= 1")
        require(self.n_envs >= 1, "train.n_envs", self.n_envs, ">= 1")
        require(self.env_steps >= 1, "train.env_steps", self.env_steps, ">= 1")
        require(self.updates_per_step >= 0, "train.updates_per_step", self.updates_per_step, ">= 0")
        require(
            self.hybrid_updates_per_step >= 0,
            "train.hybrid_updates_per_step",
            self.hybrid_updates_per_step,
            ">= 0",
        )
        require(self.eval_every >= 1, "train.eval_every", self.eval_every, ">= 1")
        require(self.eval_episodes >= 1, "train.eval_episodes", self.eval_episodes, ">= 1")
        require(self.threads >= 0, "train.threads", self.threads, ">= 0")
        require(self.reward_scale > 0, "train.reward_scale", self.reward_scale, "> 0")
        require(self.entropy_coef >= 0, "train.entropy_coef", self.entropy_coef, ">= 0")
        require(self.buffer_gb > 0, "train.buffer_gb", self.buffer_gb, "> 0")
