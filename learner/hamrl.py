"""HAMRL, HAMA and the HAMRL ablations: one MADDPG-style discrete actor-critic trainer (Eqs. 19-20).

Per batched environment step every agent acts with a hard Gumbel-softmax sample of its masked
logits; leaders' messages go through the inter-group budget (``learner.runtime.message_budget``),
and the
transition stores what was delivered, so that training rebuilds the very messages the agents saw:
fresh ones (recomputed with gradient, quantised with a straight-through estimator) where the budget
delivered them, the stale held ones otherwise. Updates: the TD loss of Eq. 19 on ``Q(o_i, a_i,
M_i)`` against target networks with target-policy actions, then the policy gradient of Eq. 20
through the Gumbel-softmax straight-through sample of the agent's own action (mates' actions from
the buffer; exploration bonus ``-KL(pi || type-balanced prior)``), then soft target updates,
``train.hybrid_updates_per_step`` updates per batched step. ``batch_size`` and ``buffer_size``
count agent transitions (as the MAAC learner does); a joint transition holds N of them.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from configs.bus import BudgetConfig
from configs.run import RunConfig
from learner.base import Algorithm
from learner.group_critic import GroupCritic, action_features
from learner.networks import ILLEGAL_LOGIT, HybridActor, NetSpec
from learner.policy_ops import set_threads, train_seeds
from learner.replay_buffer import ReplayBuffer
from learner.runtime.message_budget import MessageChannel
from sim.env import BatchEnv
from sim.obs import Observation, ObsLayout
from sim.policies import value_rule
from sim.values.local_values import LocalRule
from sim.values.value_sends import ValueSends

# variant -> (temporal, leader_attention, inter-group messages, quantised and budgeted, V^m)
VARIANTS: dict[str, dict[str, bool]] = {
    "hamrl": dict(temporal=True, leader=True, messages=True, budgeted=True, per_group=True),
    "hamrl_nomsg": dict(temporal=True, leader=True, messages=False, budgeted=True, per_group=True),
    "hamrl_notemporal": dict(
        temporal=False, leader=True, messages=True, budgeted=True, per_group=True
    ),
    "hamrl_noleader": dict(
        temporal=True, leader=False, messages=True, budgeted=True, per_group=True
    ),
    "hama": dict(temporal=False, leader=True, messages=True, budgeted=False, per_group=False),
}
LOGIT_REG = 1e-3
GRAD_CLIP = 0.5


def net_spec(cfg: RunConfig, variant: str) -> NetSpec:
    """The network sizes and switches of ``variant`` under ``cfg``."""
    v, e, lay = VARIANTS[variant], cfg.env, ObsLayout.from_config(cfg.env)
    return NetSpec(
        n_uavs=e.n_uavs,
        n_groups=e.n_groups,
        max_group=lay.max_group,
        queue_obs=e.queue_obs,
        risk_history=e.risk_history,
        sizes=tuple(e.sizes),
        hidden=cfg.train.hidden,
        msg_dim=cfg.budget.d_msg if v["budgeted"] else cfg.train.hidden,
        temporal=v["temporal"],
        leader_attention=v["leader"],
        quantise=v["budgeted"],
        per_group_values=v["per_group"],
        slot_message=cfg.train.slot_message,
        report_message=cfg.train.report_message,
        value_features=cfg.train.value_features,
        value_gain=cfg.train.value_gain,
        value_clip=cfg.train.value_clip,
        value_local=cfg.train.value_source != "rule",
        value_neutral=cfg.train.value_source == "local_neutral",
        value_reports=cfg.train.value_source == "reports",
    )


def variant_budget(cfg: RunConfig, variant: str) -> BudgetConfig:
    """HAMA's messages are raw and always delivered; nomsg delivers none."""
    from learner.runtime.policy import variant_budget_config

    v = VARIANTS[variant]
    return variant_budget_config(cfg.budget, v["budgeted"], v["messages"], cfg.train.hidden)


def split_obs(layout: ObsLayout, flat: torch.Tensor) -> dict[str, torch.Tensor]:
    """Torch ``ObsLayout.split``: structured parts of ``flat [..., D]``, mask as float."""
    parts = {}
    start, lead, shapes = 0, flat.shape[:-1], layout.shapes
    for name, width in layout.sizes.items():
        parts[name] = flat[..., start : start + width].reshape(*lead, *shapes[name])
        start += width
    return parts


def gather_leaders(parts: dict[str, torch.Tensor], leader: torch.Tensor) -> dict[str, torch.Tensor]:
    """Parts of each group leader's observation: ``[S, N, ...] -> [S, M, ...]`` (-1 -> agent 0)."""
    rows = torch.arange(leader.shape[0])[:, None]
    safe = leader.clamp(min=0)
    return {k: v[rows, safe] for k, v in parts.items()}


def gumbel_st(logits: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Hard one-hot Gumbel-softmax sample with the straight-through gradient of the soft one."""
    u = torch.rand(logits.shape, generator=generator).clamp_(1e-20, 1.0 - 1e-7)
    noisy = logits - torch.log(-torch.log(u))
    soft = torch.softmax(noisy, dim=-1)
    hard = F.one_hot(noisy.argmax(-1), logits.shape[-1]).to(soft.dtype)
    return hard - soft.detach() + soft


class HybridBase(Algorithm):
    """What every hybrid-attention learner shares: the actor, its messages under the budget,
    acting on any ``BatchEnv`` and the export for the swarm. Subclasses add the training."""

    actor: HybridActor

    def _init_common(self, cfg: RunConfig, variant: str) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant={variant!r}; allowed: {', '.join(VARIANTS)}")
        self.name, self.cfg, self.tc = variant, cfg, cfg.train
        set_threads(self.tc.threads)
        self.spec = net_spec(cfg, variant)
        self.budget = variant_budget(cfg, variant)
        self.layout = self.spec.layout
        self.env = BatchEnv(cfg.env, cfg.risk, batch=self.tc.n_envs, auto_reset=False)
        self.N, self.M = self.env.N, self.env.M
        self.iteration = self.total_env_steps = self.total_updates = 0
        self._channels: dict[int, tuple[BatchEnv, MessageChannel]] = {}
        self._train_channel = MessageChannel(self.budget, self.env.B, self.M, self.spec.msg_dim)
        # train.value_features: the rule whose values the actor reads
        self._value_rule: ValueSends | LocalRule | None = (
            value_rule(
                self.spec.value_clip,
                local=self.spec.value_local,
                neutral=self.spec.value_neutral,
                reports=self.spec.value_reports,
            )
            if self.spec.value_features
            else None
        )

    # ----------------------------------------------------------------------------- messages
    def _channel(self, env: BatchEnv) -> MessageChannel:
        """The message state of ``env``'s episodes, reset where an episode is at t = 0."""
        held = self._channels.get(id(env))
        if held is None or held[0] is not env:
            self._channels = {
                id(env): (env, MessageChannel(self.budget, env.B, self.M, self.spec.msg_dim))
            }
        return self._channels[id(env)][1]

    def messages(
        self,
        actor: HybridActor,
        parts: dict[str, torch.Tensor],
        leader: torch.Tensor,
        snap: dict[str, torch.Tensor],
    ) -> tuple[
        torch.Tensor,
        torch.Tensor,
        torch.Tensor,
        torch.Tensor,
        tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    ]:
        """(received msgs [S, M, d], avail [S, M], ages [S, M], sent [S, M, d], summaries) of a
        step; the leaders' messages come out of the agents' own embedding pass (``summaries``)."""
        summ = actor.summaries(parts)
        _, sent = actor.leader_messages(summ[2], leader, snap["bits"].long())
        delivered = snap["delivered"] & (leader >= 0)
        msgs = torch.where(delivered[..., None], sent, snap["held"])
        ages = torch.where(delivered, torch.zeros_like(snap["age"]), snap["age"] + 1.0)
        return msgs, snap["avail"] | delivered, ages, sent, summ

    def _logits(
        self,
        actor: HybridActor,
        parts: dict[str, torch.Tensor],
        leader: torch.Tensor,
        snap: dict[str, torch.Tensor],
        mask: torch.Tensor,
        values: Callable[[torch.Tensor, torch.Tensor], torch.Tensor | None] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(masked logits [S, N, N+1], context [S, N, H], messages sent [S, M, d]) of a step;
        ``values`` (``action_values`` of the step): ``parts["vfeat"]`` from the messages as
        received and their availability (``train.value_source = "reports"`` reads them)."""
        msgs, avail, ages, sent, summ = self.messages(actor, parts, leader, snap)
        if values is not None:
            vfeat = values(msgs, avail)
            if vfeat is not None:
                parts["vfeat"] = vfeat
        logits, ctx = actor.policy(parts, *summ, msgs, avail, ages, mask)
        return logits, ctx, sent

    # ----------------------------------------------------------------------------- acting
    def action_values(
        self,
        env: BatchEnv,
        obs: Observation,
        msgs: torch.Tensor | None = None,
        avail: torch.Tensor | None = None,
    ) -> torch.Tensor | None:
        """``[B, N, N+1]`` the actions' values an actor with ``train.value_features`` reads
        (``sim.values.value_sends.ValueSends.features`` of the ``dp_sends_all`` rule, or with
        ``train.value_source = "local"`` ``sim.values.local_values``'; with ``"reports"`` from the
        messages ``msgs`` [B, M, d] as received, ``avail`` [B, M]); None without."""
        rule = self._value_rule
        if rule is None:
            return None
        if self.spec.value_reports:
            assert isinstance(rule, LocalRule) and msgs is not None and avail is not None
            return torch.from_numpy(
                rule.features(env, obs, msgs=msgs.numpy(), avail=avail.numpy())
            )  # fmt: skip
        return torch.from_numpy(rule.features(env, obs))

    def step_values(
        self, env: BatchEnv, obs: Observation
    ) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor | None]:
        """``_logits``' ``values`` at ``obs``: ``action_values`` once the messages are known."""
        return lambda msgs, avail: self.action_values(env, obs, msgs, avail)

    @torch.inference_mode()
    def _policy_step(
        self,
        obs: Observation,
        snap: dict[str, np.ndarray],
        deterministic: bool,
        values: Callable[[torch.Tensor, torch.Tensor], torch.Tensor | None] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(actions [B, N], messages sent [B, M, d]) at ``obs`` with the channel's ``snap``
        (``values``: ``step_values``, for an actor that reads the actions' values)."""
        parts = split_obs(self.layout, torch.from_numpy(obs.flat))
        leader = torch.as_tensor(obs.leader, dtype=torch.long)
        snap_t = {k: torch.as_tensor(v) for k, v in snap.items()}
        mask = torch.as_tensor(obs.action_mask)
        logits, _, sent = self._logits(self.actor, parts, leader, snap_t, mask, values)
        if deterministic:
            actions = logits.argmax(-1)
        else:
            actions = gumbel_st(logits, self.generator).argmax(-1)
        return actions.numpy(), sent.numpy()

    def act(self, env: BatchEnv, obs: Observation, deterministic: bool = True) -> np.ndarray:
        assert env.state is not None
        channel = self._channel(env)
        channel.begin_step(env.state.t == 0, obs.leader >= 0)
        values = None if self._value_rule is None else self.step_values(env, obs)
        actions, sent = self._policy_step(obs, channel.snapshot(), deterministic, values)
        channel.receive(sent)
        return actions

    def export_actor(self) -> dict[str, np.ndarray]:
        """The actor and message networks as plain float32 arrays (see ``learner.export``)."""
        from learner.export import actor_arrays

        return actor_arrays(self)


class HybridAC(HybridBase):
    """HAMRL (and HAMA, ablations) trained MADDPG-style (``train.update = "maddpg"``)."""

    def __init__(self, cfg: RunConfig, variant: str = "hamrl") -> None:
        self._init_common(cfg, variant)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.tc.seed)
            self.actor = HybridActor(self.spec)
            self.critic = GroupCritic(self.spec)
        self.target_actor = copy.deepcopy(self.actor).requires_grad_(False)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self._target_params: list[torch.Tensor] = [
            *self.target_critic.parameters(),
            *self.target_actor.parameters(),
        ]
        self._source_params: list[torch.Tensor] = [
            *self.critic.parameters(),
            *self.actor.parameters(),
        ]
        self._actor_params = list(self.actor.parameters())
        self.actor_opt = torch.optim.Adam(self._actor_params, lr=self.tc.lr, foreach=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=self.tc.lr, foreach=True)
        mate_ids, valid = self.env.static_obs[0], self.env.static_obs[1]
        self.mate_ids = torch.as_tensor(np.where(valid, mate_ids, 0))
        table = np.full((self.M, self.layout.max_group), -1)
        table_slots = self.spec.slot_of_uav()
        table.reshape(-1)[table_slots] = np.arange(self.N)
        self.uav_of_slot = torch.as_tensor(np.maximum(table, 0))
        self.slot_valid = torch.as_tensor(table >= 0, dtype=torch.float32)
        self.joint_batch = max(1, math.ceil(self.tc.batch_size / self.N))
        N, M, D, d, A = self.N, self.M, self.layout.flat_dim, self.spec.msg_dim, self.N + 1
        msg_fields: dict[str, tuple[tuple[int, ...], type]] = {
            "held": ((M, d), np.float32),
            "avail": ((M,), np.bool_),
            "age": ((M,), np.float32),
            "delivered": ((M,), np.bool_),
            "bits": ((M,), np.int8),
        }
        fields: dict[str, tuple[tuple[int, ...], type]] = {
            "obs": ((N, D), np.float32),
            "mask": ((N, A), np.bool_),
            "leader": ((M,), np.int16),
            "action": ((N,), np.int16),
            "reward": ((), np.float32),
            "done": ((), np.float32),
            "next_obs": ((N, D), np.float32),
            "next_mask": ((N, A), np.bool_),
            "next_leader": ((M,), np.int16),
            **{f"msg_{k}": v for k, v in msg_fields.items()},
            **{f"next_msg_{k}": v for k, v in msg_fields.items()},
        }
        capacity = max(self.joint_batch, math.ceil(self.tc.buffer_size / N))
        self.buffer = ReplayBuffer(fields, capacity, self.tc.buffer_gb * 1e9)
        self.rng = np.random.default_rng([self.tc.seed, 0x4841])
        self.generator = torch.Generator().manual_seed(self.tc.seed + 0x4841)

    # ----------------------------------------------------------------------------- training
    def _collect(self) -> tuple[int, int, float]:
        """n_envs fresh training episodes with Gumbel-sampled actions into the buffer."""
        env = self.env
        obs = env.reset(train_seeds(self.tc.seed, self.iteration, env.B))
        assert env.state is not None
        channel = self._train_channel
        channel.begin_step(np.ones(env.B, bool), obs.leader >= 0)
        batched = env_steps = 0
        total_reward = 0.0
        while not env.state.done.all():
            active = ~env.state.done
            snap = channel.snapshot()
            actions, sent = self._policy_step(obs, snap, deterministic=False)
            channel.receive(sent)
            next_obs, reward, done, _ = env.step(actions)
            # whether a message goes out depends only on the buckets: decide step t+1 now
            if not env.state.done.all():
                channel.begin_step(np.zeros(env.B, bool), next_obs.leader >= 0)
            next_snap = channel.snapshot()
            row = {
                "obs": obs.flat,
                "mask": obs.action_mask,
                "leader": obs.leader,
                "action": actions,
                "reward": reward,
                "done": done,
                "next_obs": next_obs.flat,
                "next_mask": next_obs.action_mask,
                "next_leader": next_obs.leader,
                **{f"msg_{k}": v for k, v in snap.items()},
                **{f"next_msg_{k}": v for k, v in next_snap.items()},
            }
            self.buffer.add({k: np.asarray(v)[active] for k, v in row.items()})
            total_reward += float(reward.sum())
            batched += 1
            env_steps += int(active.sum())
            obs = next_obs
        return batched, env_steps, total_reward / env.B

    def _snap(self, b: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
        return {k: b[f"{prefix}{k}"] for k in ("held", "avail", "age", "delivered", "bits")}

    def _q(
        self,
        critic: GroupCritic,
        flat: torch.Tensor,
        parts: dict[str, torch.Tensor],
        own_af: torch.Tensor,
        mates_af: torch.Tensor,
        ctx: torch.Tensor,
    ) -> torch.Tensor:
        return critic(
            flat, parts["mates"], parts["mate_mask"], self.mate_ids, own_af, mates_af, ctx
        )

    def _features(self, onehot: torch.Tensor, parts: dict[str, torch.Tensor]) -> torch.Tensor:
        return action_features(onehot, parts, self.uav_of_slot, self.slot_valid)

    def _update(self) -> dict[str, float]:
        """One critic update (Eq. 19), one actor update (Eq. 20), soft target updates."""
        tc = self.tc
        raw = self.buffer.sample(self.rng, self.joint_batch)
        b = {k: torch.from_numpy(v) for k, v in raw.items()}
        b["leader"], b["next_leader"] = b["leader"].long(), b["next_leader"].long()
        reward = b["reward"] / self.N
        parts, nparts = split_obs(self.layout, b["obs"]), split_obs(self.layout, b["next_obs"])
        with torch.no_grad():
            nsnap = self._snap(b, "next_msg_")
            nlogits, nctx, _ = self._logits(
                self.target_actor, nparts, b["next_leader"], nsnap, b["next_mask"]
            )
            naf = self._features(gumbel_st(nlogits, self.generator), nparts)
            nq = self._q(self.target_critic, b["next_obs"], nparts, naf, naf, nctx)
            target = reward[:, None] + tc.gamma * (1.0 - b["done"])[:, None] * nq
        snap = self._snap(b, "msg_")
        logits, ctx, _ = self._logits(self.actor, parts, b["leader"], snap, b["mask"])
        buf_af = self._features(F.one_hot(b["action"].long(), self.N + 1).float(), parts)
        q = self._q(self.critic, b["obs"], parts, buf_af, buf_af, ctx.detach())
        q_loss = F.mse_loss(q, target)
        self.critic_opt.zero_grad(set_to_none=True)
        q_loss.backward()
        nn.utils.clip_grad_norm_(self.critic.parameters(), GRAD_CLIP)
        self.critic_opt.step()
        # Eq. 20: own action from the policy (straight-through), mates' from the buffer
        pi_af = self._features(gumbel_st(logits, self.generator), parts)
        q_pi = self._q(self.critic, b["obs"], parts, pi_af, buf_af, ctx.detach())
        legal = b["mask"].float()
        # squared-logit penalty on the scores, not on the fixed -log(count) part of the prior
        prior = self.actor.type_prior(parts, b["mask"], learnt=False)
        scores = logits - prior
        reg = LOGIT_REG * (torch.where(b["mask"], scores, 0.0).pow(2) * legal).sum() / legal.sum()
        log_probs = torch.log_softmax(logits, -1)
        probs = log_probs.exp()
        entropy = -(probs * torch.where(b["mask"], log_probs, 0.0)).sum(-1).mean()
        # the bonus is -KL(pi || q), q the type-balanced prior: it spreads the policy over the
        # action types, not over the many migration targets as a plain entropy bonus would
        log_q = torch.log_softmax(torch.where(b["mask"], prior, ILLEGAL_LOGIT), -1)
        bonus = -(probs * torch.where(b["mask"], log_probs - log_q, 0.0)).sum(-1).mean()
        pi_loss = -q_pi.mean() + reg - tc.entropy_coef * bonus
        # gradients of the actor only (the critic's weights get none from the policy loss)
        grads = torch.autograd.grad(pi_loss, self._actor_params, allow_unused=True)
        for param, grad in zip(self._actor_params, grads, strict=True):
            param.grad = grad
        nn.utils.clip_grad_norm_(self.actor.parameters(), GRAD_CLIP)
        self.actor_opt.step()
        with torch.no_grad():  # Polyak averaging of both targets in one fused op
            torch._foreach_lerp_(self._target_params, self._source_params, tc.tau)
        return {
            "q_loss": q_loss.item(),
            "pi_loss": pi_loss.item(),
            "q_mean": q.mean().item(),
            "entropy": entropy.item(),
        }

    def iterate(self) -> dict[str, float]:
        """n_envs full training episodes, then hybrid_updates_per_step updates per batched step."""
        batched, env_steps, episode_reward = self._collect()
        self.iteration += 1
        self.total_env_steps += env_steps
        stats = {"env_steps": float(env_steps), "updates": 0.0, "train_reward": episode_reward}
        if self.total_env_steps < self.tc.warmup_steps:
            return stats
        stats.update(self.run_updates(batched * self.tc.hybrid_updates_per_step))
        return stats

    # ----------------------------------------------------------------------------- checkpoints
    stateful = (
        "actor",
        "critic",
        "target_actor",
        "target_critic",
        "actor_opt",
        "critic_opt",
        "buffer",
    )

    def state_dict(self) -> dict[str, Any]:
        from learner.checkpoint import to_tensors  # numpy arrays -> tensors: weights_only-safe

        return to_tensors({**self.common_state(), "channel": self._train_channel.state_dict()})

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_common_state(state)
        self._train_channel.load_state_dict(state["channel"])
