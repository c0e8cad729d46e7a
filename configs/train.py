"""Config sections of the learners: algorithm, networks and training schedule (``TrainConfig``)
and the hyper-parameters of MAAC and MAPPO that ``TrainConfig`` lacks."""

from __future__ import annotations

import dataclasses

from configs.schema import doc, require

ALGOS = ("hamrl", "maac", "hama", "mappo", "hamrl_nomsg", "hamrl_notemporal", "hamrl_noleader")
VALUE_SOURCES = ("rule", "local", "local_neutral", "reports")  # train.value_source
SOFT_TEACHERS = ("dp_sends", "dp_sends_all")  # the rules with soft targets (train.bc_soft)


FLAT_ALGOS = ("maac", "mappo")
"""The learners with a flat actor (no hybrid-attention network)."""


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
        "Scale of each agent's learning signal (the credit mix of credit_own / credit_group /"
        " credit_team); the MADDPG-style trainer learns on reward_scale * team reward / N.",
        1.0,
    )
    entropy_coef: float = doc(
        "HAMRL/HAMA: weight of the policy-entropy bonus in the actor loss (keeps exploring).", 0.05
    )
    buffer_gb: float = doc("Most memory the replay buffer may take, GB (caps buffer_size).", 4.0)
    max_wall_s: float = doc(
        "Stop training after this many seconds of wall time (0 = only env_steps stops it); for"
        " comparisons at one equal wall budget.",
        0.0,
    )
    update: str = doc(
        "HAMRL/HAMA/ablations: ppo (on-policy clipped actor-critic, GAE, per-agent credit) |"
        " maddpg (the off-policy Gumbel straight-through trainer of Eqs. 19-20).",
        "ppo",
    )
    credit_own: float = doc(
        "PPO hybrids: weight of the agent's own reward (eta w_i - E_i - T_i) in its learning"
        " signal.",
        0.5,
    )
    credit_group: float = doc(
        "PPO hybrids: weight of the mean own reward of the agent's group (credits intra-group"
        " migrations to the sender).",
        0.5,
    )
    credit_team: float = doc(
        "PPO hybrids: weight of the team reward / N (credits inter-group migrations).", 0.0
    )
    credit_handoff: float = doc(
        "Every learner: share phi of the net gain (eta w - E) of executing a migrated task that"
        " moves from the executor to the UAV that sent it (info['handoff']; zero-sum, so the team"
        " reward is unchanged); pays a migration, intra- or inter-group, for the work it enables.",
        0.5,
    )
    slot_message: bool = doc(
        "HAMRL/HAMA (an extension, off in the paper's setting): the member-aware group message."
        " A linear code of the leader's mate rows is added to its message, and a target in"
        " another group is scored from slot keys decoded from that group's message.",
        False,
    )
    report_message: bool = doc(
        "HAMRL/HAMA (an extension, off in the paper's setting): the leader's message ends with"
        " its members' reports (speed, load, queue length per slot, 3 x the largest group of the"
        " budget.d_msg values), and a target in another group is scored from its report the way"
        " a group mate is scored from its row.",
        False,
    )
    pair_score: bool = doc(
        "HAMRL/HAMA (an extension, off in the paper's setting; needs report_message): a small"
        " MLP of each (sender, receiver) pair, on the sender's state and the receiver's speed,"
        " load, queue length and migration cost, added to every target logit"
        " (learner.pair_score).",
        False,
    )
    value_features: bool = doc(
        "PPO hybrids (an extension, off in the paper's setting): the actor reads the value of"
        " every action in reward units (sim.values.value_sends.ValueSends.features: the DP's gain"
        " from"
        " executing now, the net value of each send on the receivers' reports) and adds"
        " slope_type x value to its logit, the four slopes learnt from 0; the value net reads"
        " the execute and best-send values too. No teacher: RL from scratch on these inputs."
        " Runs in hamrl eval and training; in the swarm's UAV processes with value_source"
        ' "local" or "reports". MAPPO and MAAC (learner.flat_values) read them the same way'
        ' (value_source "rule", "local" or "local_neutral": they send no messages).',
        False,
    )
    value_source: str = doc(
        'With value_features: where the actions\' values come from. "rule":'
        " the dp_sends_all rule (sim.values.value_sends), on the sender's whole queue and every"
        " member's report, other groups' members included (more than the paper's observation"
        ' holds; hamrl eval only). "local": sim.values.local_values, from each agent\'s own'
        " observation row alone (its K smallest tasks and the rest as equal shares, its"
        " region's forecast, its mates' reports; another group's member has no value: -clip,"
        " as every action without one), so the swarm's UAV processes compute them too."
        ' "local_neutral": "local" with another group\'s member at 0, so its logit is the'
        ' learnt one (from the leaders\' messages) alone. "reports": "local", and another'
        " group's member valued as a mate on the report its leader's message closes with, as"
        " received (quantised, or held; needs train.report_message = true; the rule"
        " dp_reports), in the swarm too.",
        "rule",
    )
    value_gain: float = doc(
        "With value_features (hybrids, MAPPO, MAAC): an action's logit gains value_gain x"
        " slope_type x value; a larger gain lets Adam move the slopes (from 0) further per"
        " update. PPO's clip holds the hybrids and MAPPO at 16; MAAC's soft policy step has"
        " no clip, and at 16 its first updates saturated it (docs/learner.md): it runs at"
        " 0.25.",
        4.0,
    )
    value_clip: float = doc(
        "With value_features: the actions' values are clipped to +-value_clip"
        " reward units before the actor reads them (an action without a value reads"
        " -value_clip). At 10 (the default) 6% of the sending agents have a best send above"
        " the clip, which ties their large sends; the shipped value-reading actors read them at"
        " 100.",
        10.0,
    )
    value_log: bool = doc(
        "With value_features: the clipped values are read on a log scale,"
        " sign(v) log(1 + |v|) (sim.values.value_sends.encode_value). Monotone, so the values' rule"
        " is still an argmax with a bias (log(1 + margin)) on the sends; with a wide"
        " value_clip the large sends stay apart without their logits growing linearly.",
        False,
    )
    value_init: float = doc(
        "PPO hybrids with value_features: the slopes' start, in logits per reward unit (0: learnt"
        " from 0, the first policy the plain one). Above 0 the first policy is the values' rule"
        " (sim.values.value_sends, dp_sends_all) softened: every slope starts at value_init and the"
        " send types' biases at -value_init x the rule's margin + log(the paper shape's legal"
        " count), so RL starts from the rule (residual RL; an extension) and no teacher is cloned.",
        0.0,
    )
    value_warmup: int = doc(
        "PPO hybrids: the first value_warmup env steps of RL fit the value net alone, the actor"
        " held (0: none). For a good starting policy (train.value_init) whose critic starts"
        " untrained, so the first policy steps follow a fitted critic, not a random one.",
        0,
    )
    ppo_epochs: int = doc("PPO hybrids: passes over each rollout.", 4)
    ppo_minibatch: int = doc("PPO hybrids: joint steps (all N agents each) per minibatch.", 64)
    ppo_clip: float = doc("PPO hybrids: ratio clip epsilon.", 0.2)
    gae_lambda: float = doc("PPO hybrids: GAE lambda.", 0.95)
    value_coef: float = doc("PPO hybrids: weight of the value loss.", 0.5)
    ppo_entropy_coef: float = doc(
        "PPO hybrids: weight of the -KL(pi || type-balanced prior) exploration bonus.", 0.01
    )
    bc_steps: int = doc(
        "Warm start (a labelled extension, not the paper's from-scratch setting): environment"
        " steps of behaviour cloning from the local rule bc_policy before RL (the PPO hybrids and"
        " MAAC); 0 = from scratch.",
        0,
    )
    bc_policy: str = doc("Local rule the warm start clones (a sim.policies name).", "nntm")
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
    dagger_steps: int = doc(
        "PPO hybrids: environment steps after the warm start in which the learner acts and is"
        " trained only to take the teacher's actions on its own states (DAgger, Ross et al."
        " 2011), before RL; 0 = none.",
        0,
    )
    dagger_greedy: bool = doc(
        "PPO hybrids: in the DAgger phase the learner acts by its argmax (the states the"
        " deployed policy reaches) instead of sampling its policy.",
        False,
    )
    bc_send_weight: float = doc(
        "PPO hybrids: weight, in the cloning loss (warm start and DAgger), of the states where"
        " the teacher sends the task to another UAV (the other labelled states weigh 1).",
        1.0,
    )
    bc_soft: float = doc(
        "PPO hybrids: temperature (reward units) of soft cloning targets (warm start, DAgger"
        " and bc_keep) from the teacher's values of its choices, for bc_policy = dp_sends |"
        " dp_sends_all (sim.values.value_sends.ValueSends.targets): near-ties share the mass; 0 ="
        " the"
        " teacher's own actions.",
        0.0,
    )
    bc_lr_end: float = doc(
        "PPO hybrids: the learning rate at the end of the warm start, as a fraction of lr: it"
        " falls linearly from lr over the bc_steps, stays there in the DAgger phase and is lr"
        " again for the RL after it; 1 = constant.",
        1.0,
    )
    lr_end: float = doc(
        "PPO hybrids: the learning rate of the RL at train.env_steps, as a fraction of lr: it"
        " falls linearly with the env steps trained from lr at the RL's first step (after any"
        " warm start and DAgger) to lr * lr_end at train.env_steps (a run that train.max_wall_s"
        " stops first ends above it); 1 = constant.",
        1.0,
    )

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
        require(self.max_wall_s >= 0, "train.max_wall_s", self.max_wall_s, ">= 0")
        require(self.update in ("ppo", "maddpg"), "train.update", self.update, "ppo | maddpg")
        for name in ("credit_own", "credit_group", "credit_team"):
            require(getattr(self, name) >= 0, f"train.{name}", getattr(self, name), ">= 0")
        require(0 <= self.credit_handoff <= 1, "train.credit_handoff", self.credit_handoff, "0..1")
        total = self.credit_own + self.credit_group + self.credit_team
        require(total > 0, "train.credit_own", self.credit_own, "credit weights summing to > 0")
        require(self.ppo_epochs >= 1, "train.ppo_epochs", self.ppo_epochs, ">= 1")
        require(self.ppo_minibatch >= 1, "train.ppo_minibatch", self.ppo_minibatch, ">= 1")
        require(0 < self.ppo_clip < 1, "train.ppo_clip", self.ppo_clip, "0 < clip < 1")
        require(0 <= self.gae_lambda <= 1, "train.gae_lambda", self.gae_lambda, "0..1")
        require(self.value_coef > 0, "train.value_coef", self.value_coef, "> 0")
        require(self.ppo_entropy_coef >= 0, "train.ppo_entropy_coef", self.ppo_entropy_coef, ">= 0")
        require(self.bc_steps >= 0, "train.bc_steps", self.bc_steps, ">= 0")
        require(
            self.bc_steps == 0 or self.algo != "mappo",
            "train.bc_steps",
            self.bc_steps,
            "0 with train.algo = mappo (the warm start is built for the PPO hybrids and MAAC)",
        )
        require(self.bc_keep >= 0, "train.bc_keep", self.bc_keep, ">= 0")
        require(
            not self.pair_score or self.report_message,
            "train.pair_score",
            self.pair_score,
            "false unless train.report_message = true (the pair score reads the reports)",
        )
        require(
            not self.value_features or self.update == "ppo" or self.algo in FLAT_ALGOS,
            "train.value_features",
            self.value_features,
            'false unless train.update = "ppo" or train.algo is mappo or maac',
        )
        require(
            not (self.value_features and self.algo in FLAT_ALGOS)
            or self.value_source in ("rule", "local", "local_neutral"),
            "train.value_source",
            self.value_source,
            "rule | local | local_neutral with train.algo = mappo or maac (they send no"
            ' messages: "reports" reads the leaders\')',
        )
        require(self.value_gain > 0, "train.value_gain", self.value_gain, "> 0")
        require(
            self.value_source in VALUE_SOURCES,
            "train.value_source",
            self.value_source,
            " | ".join(VALUE_SOURCES),
        )
        require(
            self.value_source != "reports" or self.report_message,
            "train.value_source",
            self.value_source,
            'not "reports" unless train.report_message = true (it values the reports)',
        )
        require(self.value_init >= 0, "train.value_init", self.value_init, ">= 0")
        require(self.value_clip > 0, "train.value_clip", self.value_clip, "> 0")
        require(self.value_warmup >= 0, "train.value_warmup", self.value_warmup, ">= 0")
        require(
            self.value_init == 0 or (self.value_features and self.algo not in FLAT_ALGOS),
            "train.value_init",
            self.value_init,
            "0 unless train.value_features = true and train.algo is a hybrid (it starts the"
            " values' slopes and the hybrids' type biases)",
        )
        require(self.dagger_steps >= 0, "train.dagger_steps", self.dagger_steps, ">= 0")
        require(
            self.dagger_steps == 0 or self.bc_steps > 0,
            "train.dagger_steps",
            self.dagger_steps,
            "0 unless train.bc_steps > 0 (DAgger follows the warm start and clones its teacher)",
        )
        require(
            self.dagger_steps == 0 or (self.algo not in ("maac", "mappo") and self.update == "ppo"),
            "train.dagger_steps",
            self.dagger_steps,
            "0 unless a hybrid (HAMRL, HAMA, an ablation) trains with train.update = ppo",
        )
        require(self.bc_send_weight > 0, "train.bc_send_weight", self.bc_send_weight, "> 0")
        require(self.bc_soft >= 0, "train.bc_soft", self.bc_soft, ">= 0")
        for name in ("bc_lr_end", "lr_end"):  # the learning-rate schedules' end fractions
            end = getattr(self, name)
            require(0 < end <= 1, f"train.{name}", end, "0 < fraction <= 1")
            require(
                end == 1 or (self.algo not in ("maac", "mappo") and self.update == "ppo"),
                f"train.{name}",
                end,
                "1 unless a hybrid (HAMRL, HAMA, an ablation) trains with train.update = ppo",
            )
        require(
            self.bc_soft == 0 or self.bc_policy in SOFT_TEACHERS,
            "train.bc_soft",
            self.bc_soft,
            f"0 unless train.bc_policy is {' | '.join(SOFT_TEACHERS)} (the rules that value"
            " their choices)",
        )
        require(
            self.bc_soft == 0 or (self.algo not in ("maac", "mappo") and self.update == "ppo"),
            "train.bc_soft",
            self.bc_soft,
            "0 unless a hybrid (HAMRL, HAMA, an ablation) trains with train.update = ppo",
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class MaacConfig:
    """MAAC (Iqbal & Sha 2019); defaults of the reference code (shariqiqbal2810/MAAC)."""

    reward_scale: float = doc(
        "SAC reward scale, entropy weight 1 / reward_scale (reference main.py: 100; its class"
        " default is 10).",
        100.0,
    )
    attend_heads: int = doc("Attention heads of the critic (train.hidden must divide by it).", 4)
    critic_weight_decay: float = doc("Adam weight decay of the critic (reference: 1e-3).", 1e-3)
    attend_reg: float = doc("Weight of the squared attention logits in the critic loss.", 1e-3)
    policy_reg: float = doc("Weight of the squared legal-logit penalty in the policy loss.", 1e-3)
    critic_clip: float = doc("Critic gradient-norm clip of the agent-mean loss.", 10.0)
    policy_clip: float = doc("Policy gradient-norm clip (reference: 0.5).", 0.5)
    type_prior: bool = doc(
        "Add the hybrids' type-balanced prior -log(#legal actions of the type) to the logits"
        " (without it, at the reference calibration, MAAC collapsed to standby at the paper"
        " setting: 49 of its 51 initial-mass shares are migrations).",
        True,
    )
    reward_per_agent: bool = doc(
        "Divide each agent's credit by N (the earlier calibration); the reference learns on"
        " undivided per-agent rewards.",
        False,
    )
    relative: bool = doc(
        "Agent-relative observation columns and action units for the shared actor and critic"
        " (MAPPO's learner.mappo.relative_orders: 'execute' is one output unit for every agent);"
        " off: the reference's flat head over absolute UAV indices.",
        True,
    )
    expected_pg: bool = doc(
        "Policy loss on the exact expectation sum_a pi(a) (alpha log pi(a) - Q(a)) over the"
        " critic's Q of every action (discrete SAC); off: the reference's one sampled action with"
        " the counterfactual baseline.",
        True,
    )
    target_entropy: float = doc(
        "Auto-tuned entropy weight (discrete SAC, Christodoulou 2019): the policy's entropy is"
        " held at this fraction of log(#legal actions) of each state by learning log alpha,"
        " started at 1 / reward_scale; 0: the fixed weight 1 / reward_scale (the reference's).",
        0.0,
    )
    alpha_lr: float = doc("Adam learning rate of log alpha (maac.target_entropy > 0).", 1e-3)
    n_step: int = doc(
        "Steps of the critic's target: the discounted credit of the next n steps, then the"
        " bootstrapped soft value (the entropy terms inside the n steps left out); 1: the"
        " reference's one-step target.",
        1,
    )
    policy_lr: float = doc(
        "Adam learning rate of the policy (0: train.lr, the reference's one rate for both); a"
        " slower policy follows the critic's Q more smoothly.",
        0.0,
    )
    eval_ema: float = doc(
        "Rate of a Polyak average of the policy's weights, updated after every policy step"
        " (0.001: about the last 1,000 updates); evaluation, the exported actor and the best"
        " actor use the average, training episodes the current policy; 0: the current policy"
        " everywhere (the reference's).",
        0.0,
    )
    twin_q: bool = doc(
        "Two critics, the smaller of their Q in the soft target and the policy loss (clipped"
        " double Q, as discrete SAC); off: the reference's one critic.",
        False,
    )
    cql: float = doc(
        "Weight of a conservative term in the critic loss (CQL(H), Kumar et al. 2020): the mean"
        " of logsumexp of Q over the legal actions minus Q of the taken action, which lowers the"
        " Q of actions the data rarely holds, so the near-greedy policy step does not follow"
        " their extrapolated values; 0: off (the reference's critic).",
        0.0,
    )
    explore: float = doc(
        "Share of the training actions drawn from the type-balanced prior instead of the policy"
        " (a legal type, standby / execute / intra-group, uniformly, then a legal target of it"
        " uniformly; uniform over those legal actions with maac.type_prior off; never another"
        " group, which MAAC cannot see), so the critic sees the alternatives the near-greedy soft"
        " policy rarely takes; evaluation stays greedy; 0: off (the reference's behaviour).",
        0.0,
    )
    kl: float = doc(
        "Weight of KL(pi || target policy) in the exact expected policy loss (mirror-descent"
        " SAC): each policy step is held near the slowly averaged policy (train.tau); 0: off.",
        0.0,
    )

    def __post_init__(self) -> None:
        require(self.reward_scale > 0, "maac.reward_scale", self.reward_scale, "> 0")
        require(0 <= self.explore <= 1, "maac.explore", self.explore, "0..1 (0: off)")
        require(self.kl >= 0, "maac.kl", self.kl, ">= 0 (0: off)")
        require(
            0 <= self.target_entropy < 1, "maac.target_entropy", self.target_entropy, "0 <= x < 1"
        )
        require(self.alpha_lr > 0, "maac.alpha_lr", self.alpha_lr, "> 0")
        require(1 <= self.n_step <= 1000, "maac.n_step", self.n_step, "1..1000")
        require(self.policy_lr >= 0, "maac.policy_lr", self.policy_lr, ">= 0 (0: train.lr)")
        require(self.cql >= 0, "maac.cql", self.cql, ">= 0 (0: off)")
        require(0 <= self.eval_ema <= 1, "maac.eval_ema", self.eval_ema, "0..1 (0: off)")
        require(self.attend_heads >= 1, "maac.attend_heads", self.attend_heads, ">= 1")
        require(
            self.critic_weight_decay >= 0,
            "maac.critic_weight_decay",
            self.critic_weight_decay,
            ">= 0",
        )
        require(self.attend_reg >= 0, "maac.attend_reg", self.attend_reg, ">= 0")
        require(self.policy_reg >= 0, "maac.policy_reg", self.policy_reg, ">= 0")
        require(self.critic_clip > 0, "maac.critic_clip", self.critic_clip, "> 0")
        require(self.policy_clip > 0, "maac.policy_clip", self.policy_clip, "> 0")


@dataclasses.dataclass(frozen=True, kw_only=True)
class MappoConfig:
    """MAPPO (Yu et al. 2022); defaults near the reference code (marlbenchmark/on-policy)."""

    clip: float = doc("PPO ratio clip epsilon.", 0.2)
    epochs: int = doc("Passes over each rollout.", 10)
    minibatches: int = doc("Minibatches per epoch (split over episode steps, all agents kept).", 4)
    gae_lambda: float = doc("GAE lambda.", 0.95)
    entropy_coef: float = doc("Weight of the policy entropy bonus.", 0.01)
    value_coef: float = doc("Weight of the value loss.", 1.0)
    huber_delta: float = doc("Huber loss threshold of the normalised value loss.", 10.0)
    max_grad_norm: float = doc("Gradient-norm clip of actor and critic.", 10.0)
    value_norm_beta: float = doc(
        "Decay of the running mean/std that normalises value targets.", 0.99999
    )

    def __post_init__(self) -> None:
        require(0 < self.clip < 1, "mappo.clip", self.clip, "0 < clip < 1")
        require(self.epochs >= 1, "mappo.epochs", self.epochs, ">= 1")
        require(self.minibatches >= 1, "mappo.minibatches", self.minibatches, ">= 1")
        require(0 <= self.gae_lambda <= 1, "mappo.gae_lambda", self.gae_lambda, "0..1")
        require(self.entropy_coef >= 0, "mappo.entropy_coef", self.entropy_coef, ">= 0")
        require(self.value_coef > 0, "mappo.value_coef", self.value_coef, "> 0")
        require(self.huber_delta > 0, "mappo.huber_delta", self.huber_delta, "> 0")
        require(self.max_grad_norm > 0, "mappo.max_grad_norm", self.max_grad_norm, "> 0")
        require(0 < self.value_norm_beta < 1, "mappo.value_norm_beta", self.value_norm_beta, "0..1")
