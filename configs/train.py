"""Config sections of the learners: algorithm, networks, PPO and the training schedule
(``TrainConfig``), and what MAAC and MAPPO add to it (``MaacConfig``, ``MappoConfig``)."""

from __future__ import annotations

import dataclasses

from configs.schema import doc, require

LEARNERS = ("hamrl", "maac", "hama", "mappo")
"""The paper's four learners (its Fig. 2)."""
ABLATIONS = ("hamrl_nomsg", "hamrl_notemporal", "hamrl_noleader")
"""HAMRL without the leaders' messages, without temporal attention, without the leader."""
ALGOS = (*LEARNERS, *ABLATIONS)
"""Every ``train.algo`` (``learner.train.ALGORITHMS`` builds each; a test keeps the two equal)."""
FLAT_ALGOS = ("maac", "mappo")
"""The learners with a flat actor (no hybrid-attention network, no messages)."""
HYBRID_ALGOS = tuple(a for a in ALGOS if a not in FLAT_ALGOS)
"""The hybrid-attention learners: HAMRL, HAMA and the ablations."""
VALUE_SOURCES = ("rule", "local", "local_neutral", "reports")  # train.value_source
SOFT_TEACHERS = ("dp_sends", "dp_sends_all")  # the rules with soft targets (train.bc_soft)
OWN_PPO: dict[str, dict[str, float]] = {
    "ppo_epochs": {"mappo": 10, "hybrid": 4},
    "value_coef": {"mappo": 1.0, "hybrid": 0.5},
}
"""Each PPO learner's own ``train.ppo_epochs`` and ``train.value_coef`` (where they are 0)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Training of one algorithm on the batch simulator (paper defaults)."""

    algo: str = doc(" | ".join(ALGOS) + ".", "hamrl")
    seed: int = doc("Seed of networks, exploration and training episodes.", 0)
    lr: float = doc("Learning rate of actor and critic (paper: 1e-3).", 1e-3)
    hidden: int = doc("Hidden width of every network (paper: 128).", 128)
    gamma: float = doc("Discount factor (paper: 0.99).", 0.99)
    tau: float = doc("Soft target update rate (MAAC, the MADDPG-style trainer).", 0.01)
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
        "Gradient updates per batched environment step of the MADDPG-style hybrid trainer"
        " (train.update = maddpg; at 1 its critic lags behind the actor).",
        2,
    )
    warmup_steps: int = doc("Environment steps collected before the first update.", 2_000)
    eval_every: int = doc("Evaluate every this many environment steps.", 20_000)
    eval_episodes: int = doc("Episodes per evaluation (fixed held-out seeds).", 16)
    eval_seed: int = doc("First held-out evaluation seed.", 1_000_000)
    checkpoint_every: int = doc("Checkpoint every this many environment steps.", 50_000)
    threads: int = doc("torch intra-op threads (0 = leave torch's default).", 1)
    entropy_coef: float = doc(
        "Weight of the policy-entropy bonus in the actor loss of the MADDPG-style hybrid trainer.",
        0.05,
    )
    buffer_gb: float = doc("Most memory the replay buffer may take, GB (caps buffer_size).", 4.0)
    max_wall_s: float = doc(
        "Stop training after this many seconds of wall time (0 = only env_steps stops it); for"
        " comparisons at one equal wall budget.",
        0.0,
    )
    update: str = doc(
        "Trainer of HAMRL, HAMA and the ablations: ppo (on-policy clipped actor-critic, GAE,"
        " per-agent credit) | maddpg (the off-policy Gumbel straight-through trainer of"
        " Eqs. 19-20).",
        "ppo",
    )
    credit_own: float = doc(
        "Weight of the agent's own reward (eta w_i - E_i - T_i) in its learning signal.", 0.5
    )
    credit_group: float = doc(
        "Weight of the mean own reward of the agent's group in its learning signal (credits"
        " intra-group migrations to the sender).",
        0.5,
    )
    credit_team: float = doc(
        "Weight of the team reward / N in each agent's learning signal (credits inter-group"
        " migrations).",
        0.0,
    )
    credit_handoff: float = doc(
        "Share phi of the net gain (eta w - E) of executing a migrated task that moves from the"
        " executor to the UAV that sent it (info['handoff']; zero-sum, so the team reward is"
        " unchanged); pays a migration, intra- or inter-group, for the work it enables.",
        0.5,
    )
    slot_message: bool = doc(
        "HAMRL/HAMA, an extension: the member-aware group message. A linear code of the"
        " leader's mate rows is added to its message, and a target in another group is scored"
        " from slot keys decoded from that group's message.",
        False,
    )
    report_message: bool = doc(
        "HAMRL/HAMA, an extension: the leader's message ends with its members' reports (speed,"
        " load, queue length per slot, 3 x the largest group of the budget.d_msg values), and a"
        " target in another group is scored from its report the way a group mate is scored from"
        " its row.",
        False,
    )
    value_features: bool = doc(
        "An extension: the actor reads the value of every action in reward units (the DP's"
        " gain from executing now, the net value of each send) and adds value_gain x slope_type"
        " x value to its logit, the four slopes learnt from 0; the value net reads the execute"
        " and best-send values too. The PPO hybrids, MAPPO and MAAC (learner.flat_values) read"
        " them; where the values come from is train.value_source.",
        False,
    )
    value_source: str = doc(
        'With value_features: where the actions\' values come from. "rule": the dp_sends_all'
        " rule (sim.values.value_sends), on the sender's whole queue and every member's report,"
        " other groups' members included (more than an observation holds; hamrl eval only)."
        ' "local": sim.values.local_values, from each agent\'s own observation row alone (its'
        " K smallest tasks and the rest as equal shares, its region's forecast, its mates'"
        " reports; another group's member has no value: -clip), so the swarm's UAV processes"
        ' compute them too. "local_neutral": "local" with another group\'s member at 0, so its'
        ' logit is the learnt one alone. "reports": "local", and another group\'s member valued'
        " as a mate on the report its leader's message closes with, as received (needs"
        " train.report_message = true; the rule dp_reports).",
        "rule",
    )
    value_gain: float = doc(
        "With value_features: an action's logit gains value_gain x slope_type x value; a larger"
        " gain lets Adam move the slopes (from 0) further per update (the shipped recipes: 16"
        " under PPO's clip, 0.25 for MAAC's unclipped soft policy step).",
        4.0,
    )
    value_clip: float = doc(
        "With value_features: the actions' values are clipped to +-value_clip reward units"
        " before the actor reads them (an action without a value reads -value_clip).",
        10.0,
    )
    ppo_epochs: int = doc(
        "PPO (the hybrids and MAPPO): passes over each rollout; 0 = the learner's own (the"
        " hybrids 4, MAPPO 10).",
        0,
    )
    ppo_minibatch: int = doc(
        "PPO hybrids: joint steps (all N agents each) per minibatch (MAPPO: mappo.minibatches).",
        64,
    )
    ppo_clip: float = doc("PPO (the hybrids and MAPPO): ratio clip epsilon.", 0.2)
    gae_lambda: float = doc("PPO (the hybrids and MAPPO): GAE lambda.", 0.95)
    value_coef: float = doc(
        "PPO (the hybrids and MAPPO): weight of the value loss; 0 = the learner's own (the"
        " hybrids 0.5 on their normalised returns, MAPPO 1 on its Huber loss).",
        0.0,
    )
    ppo_entropy_coef: float = doc(
        "PPO (the hybrids and MAPPO): weight of the exploration bonus, the hybrids'"
        " -KL(pi || type-balanced prior), MAPPO's policy entropy.",
        0.01,
    )
    bc_steps: int = doc(
        "Warm start, an extension (the paper trains from scratch): environment steps of"
        " behaviour cloning from the rule bc_policy before RL (the PPO hybrids and MAAC);"
        " 0 = from scratch.",
        0,
    )
    bc_policy: str = doc("The rule the warm start clones (a sim.policies name).", "nntm")
    bc_value: bool = doc(
        "PPO hybrids: during the warm start, fit the value net to the teacher's returns as well,"
        " so RL starts with a critic of the cloned policy (off: the value net starts untrained).",
        True,
    )
    bc_keep: float = doc(
        "PPO hybrids: after the warm start, weight of the teacher's log-likelihood on the RL"
        " rollouts (the teacher labels the learner's own states; 0 = pure RL).",
        0.0,
    )
    bc_soft: float = doc(
        "PPO hybrids: temperature (reward units) of soft cloning targets (warm start and"
        " bc_keep) from the teacher's values of its choices, for bc_policy = dp_sends |"
        " dp_sends_all (sim.values.value_sends.ValueSends.targets): near-ties share the mass;"
        " 0 = the teacher's own actions.",
        0.0,
    )
    lr_end: float = doc(
        "PPO hybrids: the learning rate of the RL at train.env_steps, as a fraction of lr: it"
        " falls linearly with the env steps trained from lr at the RL's first step (after any"
        " warm start) to lr * lr_end at train.env_steps (a run that train.max_wall_s stops"
        " first ends above it); 1 = constant.",
        1.0,
    )

    @property
    def epochs(self) -> int:
        """``ppo_epochs`` as this learner runs it (0: its own, ``OWN_PPO``)."""
        return self.ppo_epochs or int(OWN_PPO["ppo_epochs"][self._ppo_kind])

    @property
    def value_weight(self) -> float:
        """``value_coef`` as this learner runs it (0: its own, ``OWN_PPO``)."""
        return self.value_coef or float(OWN_PPO["value_coef"][self._ppo_kind])

    @property
    def _ppo_kind(self) -> str:
        return "mappo" if self.algo == "mappo" else "hybrid"

    def __post_init__(self) -> None:
        require(self.algo in ALGOS, "train.algo", self.algo, " | ".join(ALGOS))
        require(self.lr > 0, "train.lr", self.lr, "> 0")
        require(self.hidden >= 4, "train.hidden", self.hidden, ">= 4")
        require(0 <= self.gamma <= 1, "train.gamma", self.gamma, "0..1")
        require(0 < self.tau <= 1, "train.tau", self.tau, "0 < tau <= 1")
        for name in ("buffer_size", "batch_size", "n_envs", "env_steps", "eval_every"):
            require(getattr(self, name) >= 1, f"train.{name}", getattr(self, name), ">= 1")
        require(self.eval_episodes >= 1, "train.eval_episodes", self.eval_episodes, ">= 1")
        for name in ("updates_per_step", "hybrid_updates_per_step", "threads"):
            require(getattr(self, name) >= 0, f"train.{name}", getattr(self, name), ">= 0")
        require(self.entropy_coef >= 0, "train.entropy_coef", self.entropy_coef, ">= 0")
        require(self.buffer_gb > 0, "train.buffer_gb", self.buffer_gb, "> 0")
        require(self.max_wall_s >= 0, "train.max_wall_s", self.max_wall_s, ">= 0")
        require(self.update in ("ppo", "maddpg"), "train.update", self.update, "ppo | maddpg")
        for name in ("credit_own", "credit_group", "credit_team"):
            require(getattr(self, name) >= 0, f"train.{name}", getattr(self, name), ">= 0")
        require(0 <= self.credit_handoff <= 1, "train.credit_handoff", self.credit_handoff, "0..1")
        total = self.credit_own + self.credit_group + self.credit_team
        require(total > 0, "train.credit_own", self.credit_own, "credit weights summing to > 0")
        require(self.ppo_epochs >= 0, "train.ppo_epochs", self.ppo_epochs, ">= 0 (0: own)")
        require(self.ppo_minibatch >= 1, "train.ppo_minibatch", self.ppo_minibatch, ">= 1")
        require(0 < self.ppo_clip < 1, "train.ppo_clip", self.ppo_clip, "0 < clip < 1")
        require(0 <= self.gae_lambda <= 1, "train.gae_lambda", self.gae_lambda, "0..1")
        require(self.value_coef >= 0, "train.value_coef", self.value_coef, ">= 0 (0: own)")
        require(self.ppo_entropy_coef >= 0, "train.ppo_entropy_coef", self.ppo_entropy_coef, ">= 0")
        self._check_values()
        self._check_warm_start()

    def _check_values(self) -> None:
        require(
            not self.value_features or self.update == "ppo" or self.algo in FLAT_ALGOS,
            "train.value_features",
            self.value_features,
            'false unless train.update = "ppo" or train.algo is mappo or maac',
        )
        require(
            self.value_source in VALUE_SOURCES,
            "train.value_source",
            self.value_source,
            " | ".join(VALUE_SOURCES),
        )
        require(
            not (self.value_features and self.algo in FLAT_ALGOS)
            or self.value_source in ("rule", "local", "local_neutral"),
            "train.value_source",
            self.value_source,
            "rule | local | local_neutral with train.algo = mappo or maac (they send no"
            ' messages: "reports" reads the leaders\')',
        )
        require(
            self.value_source != "reports" or self.report_message,
            "train.value_source",
            self.value_source,
            'not "reports" unless train.report_message = true (it values the reports)',
        )
        require(self.value_gain > 0, "train.value_gain", self.value_gain, "> 0")
        require(self.value_clip > 0, "train.value_clip", self.value_clip, "> 0")

    def _check_warm_start(self) -> None:
        ppo_hybrid = self.algo in HYBRID_ALGOS and self.update == "ppo"
        require(self.bc_steps >= 0, "train.bc_steps", self.bc_steps, ">= 0")
        require(
            self.bc_steps == 0 or self.algo != "mappo",
            "train.bc_steps",
            self.bc_steps,
            "0 with train.algo = mappo (the warm start is built for the PPO hybrids and MAAC)",
        )
        require(self.bc_keep >= 0, "train.bc_keep", self.bc_keep, ">= 0")
        require(self.bc_soft >= 0, "train.bc_soft", self.bc_soft, ">= 0")
        require(
            self.bc_soft == 0 or self.bc_policy in SOFT_TEACHERS,
            "train.bc_soft",
            self.bc_soft,
            f"0 unless train.bc_policy is {' | '.join(SOFT_TEACHERS)} (the rules that value"
            " their choices)",
        )
        require(
            self.bc_soft == 0 or ppo_hybrid,
            "train.bc_soft",
            self.bc_soft,
            "0 unless a hybrid (HAMRL, HAMA, an ablation) trains with train.update = ppo",
        )
        require(0 < self.lr_end <= 1, "train.lr_end", self.lr_end, "0 < fraction <= 1")
        require(
            self.lr_end == 1 or ppo_hybrid,
            "train.lr_end",
            self.lr_end,
            "1 unless a hybrid (HAMRL, HAMA, an ablation) trains with train.update = ppo",
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class MaacConfig:
    """MAAC (Iqbal & Sha 2019); defaults of the reference code (shariqiqbal2810/MAAC)."""

    reward_scale: float = doc(
        "SAC reward scale, entropy weight 1 / reward_scale (the reference's main.py: 100).", 100.0
    )
    attend_heads: int = doc("Attention heads of the critic (train.hidden must divide by it).", 4)
    critic_weight_decay: float = doc("Adam weight decay of the critic (reference: 1e-3).", 1e-3)
    attend_reg: float = doc("Weight of the squared attention logits in the critic loss.", 1e-3)
    policy_reg: float = doc("Weight of the squared legal-logit penalty in the policy loss.", 1e-3)
    critic_clip: float = doc("Critic gradient-norm clip of the agent-mean loss.", 10.0)
    policy_clip: float = doc("Policy gradient-norm clip (reference: 0.5).", 0.5)
    n_step: int = doc(
        "Steps of the critic's target: the discounted credit of the next n steps, then the"
        " bootstrapped soft value (the entropy terms inside the n steps left out); 1: the"
        " reference's one-step target.",
        1,
    )
    explore: float = doc(
        "Share of the training actions drawn from the type-balanced prior instead of the policy"
        " (a legal type, standby / execute / intra-group, uniformly, then a legal target of it"
        " uniformly; never another group, which MAAC cannot see), so the critic sees the"
        " alternatives the near-greedy soft policy rarely takes; evaluation stays greedy; 0: off"
        " (the reference's behaviour).",
        0.0,
    )

    def __post_init__(self) -> None:
        require(self.reward_scale > 0, "maac.reward_scale", self.reward_scale, "> 0")
        require(0 <= self.explore <= 1, "maac.explore", self.explore, "0..1 (0: off)")
        require(1 <= self.n_step <= 1000, "maac.n_step", self.n_step, "1..1000")
        require(self.attend_heads >= 1, "maac.attend_heads", self.attend_heads, ">= 1")
        for name in ("critic_weight_decay", "attend_reg", "policy_reg"):
            require(getattr(self, name) >= 0, f"maac.{name}", getattr(self, name), ">= 0")
        require(self.critic_clip > 0, "maac.critic_clip", self.critic_clip, "> 0")
        require(self.policy_clip > 0, "maac.policy_clip", self.policy_clip, "> 0")


@dataclasses.dataclass(frozen=True, kw_only=True)
class MappoConfig:
    """What MAPPO (Yu et al. 2022) adds to the PPO fields of ``train`` (``ppo_clip``,
    ``ppo_epochs``, ``gae_lambda``, ``value_coef``, ``ppo_entropy_coef``); defaults near the
    reference code (marlbenchmark/on-policy)."""

    minibatches: int = doc("Minibatches per epoch (split over episode steps, all agents kept).", 4)
    huber_delta: float = doc("Huber loss threshold of the normalised value loss.", 10.0)
    max_grad_norm: float = doc("Gradient-norm clip of actor and critic.", 10.0)
    value_norm_beta: float = doc(
        "Decay of the running mean/std that normalises value targets.", 0.99999
    )

    def __post_init__(self) -> None:
        require(self.minibatches >= 1, "mappo.minibatches", self.minibatches, ">= 1")
        require(self.huber_delta > 0, "mappo.huber_delta", self.huber_delta, "> 0")
        require(self.max_grad_norm > 0, "mappo.max_grad_norm", self.max_grad_norm, "> 0")
        require(0 < self.value_norm_beta < 1, "mappo.value_norm_beta", self.value_norm_beta, "0..1")
