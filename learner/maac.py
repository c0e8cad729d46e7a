"""MAAC (Iqbal & Sha 2019): an attention critic over all agents and a discrete soft actor.

Built as the reference implementation (shariqiqbal2810/MAAC, ``algorithms/attention_sac.py`` and
``utils/critics.py``) builds it, with parameters shared across the N agents and every operation
batched over samples and agents:

- critic: a state-action encoder ``e_j = g(o_j, a_j)`` and a state encoder ``s_i = f(o_i)``
  (LeakyReLU layers); per head a selector ``W_q s_i``, key ``W_k e_j`` (no bias) and value
  ``LeakyReLU(V e_j)``; agent i attends over every other agent j with a softmax of scaled dot
  products; ``Q_i(o, ., a_-i)`` for every action of agent i from ``[s_i, x_i]`` by a 2-layer MLP.
  Loss: MSE to the soft target ``r + gamma (1 - d) (Q'(o', a') - log pi'(a'|o') / reward_scale)``
  with ``a'`` drawn from the target policy, plus ``1e-3`` times the squared attention logits; the
  reference's Adam weight decay (1e-3) and gradient clip; soft target updates.
- actor: a 3-layer MLP on the agent's own flat observation giving masked logits over N + 1
  actions; loss ``E[log pi(a) (log pi(a) / reward_scale - (Q(a) - sum_b pi(b) Q(b)))]`` with ``a``
  sampled from the current policies of all agents (the counterfactual baseline), plus ``1e-3``
  times the squared legal logits.

Two changes from the reference: the actor and the critic read agent-relative observation columns
and write agent-relative action units (MAPPO's ``learner.mappo.relative_orders``: "execute" is one
output unit for every agent, the mates by slot, the other groups in the agent's own order), where
the reference's flat head over absolute UAV indices makes "execute" a different unit for each of
the N agents sharing the network; and the policy loss is the exact expectation ``sum_a pi(a)
(log pi(a) / reward_scale - Q(a))`` over the critic's Q of every action of the agent (discrete
SAC), other agents' actions drawn from their current policies, where the reference uses one
sampled action and the counterfactual baseline. The policy's logits carry the hybrids'
type-balanced prior ``-log(#legal actions of the type)``, without which a near-uniform policy over
N + 1 actions puts almost all its mass on migrations. Options: ``maac.n_step`` critic targets over
n steps; ``maac.explore`` draws that share of the training actions from the type prior over
standby, execute and the mates (never another group, which MAAC cannot see);
``train.value_features`` (``learner.flat_values``) adds ``value_gain * slope[type] * value`` of
each action's value from the agent's own row (``train.value_source = "local"``) to the policy's
logits, the slopes part of the policy (and of its target copy), the values stored in the replay
at both observations of a transition.

Deviations, all deliberate: the reference's input BatchNorm is left out (observations are already
scaled to about [0, 1]); the entropy term of the target is inside the discount and cut at terminal
steps (the soft Bellman equation; the reference subtracts it after discounting); the team reward
is each agent's own credit (``train.credit_own / credit_group / credit_team`` of the per-agent
rewards, as the other learners), undivided, with the reference's reward scale 100 (entropy weight
0.01).
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from configs.run import RunConfig
from configs.train import MaacConfig
from learner.base import Algorithm
from learner.flat_values import flat_values
from learner.maac_nets import AttentionCritic, DiscretePolicy
from learner.maac_replay import JointReplay, NextObs, Step, n_step_targets
from learner.mappo import relative_orders
from learner.policy_ops import (
    agent_rewards,
    credit_mix,
    group_mean_matrix,
    gumbel_sample,
    legal_argmax,
    masked_logits,
    set_threads,
    soft_update,
    train_seeds,
)
from learner.runtime.flat import action_types
from sim.env import BatchEnv
from sim.obs import Observation


class Maac(Algorithm):
    """MAAC on ``train.n_envs`` parallel training episodes, one shared actor and critic."""

    name = "maac"

    def __init__(self, cfg: RunConfig, maac: MaacConfig | None = None) -> None:
        self.cfg, self.tc = cfg, cfg.train
        self.mc = maac or cfg.maac
        set_threads(self.tc.threads)
        self.env = BatchEnv(cfg.env, cfg.risk, batch=self.tc.n_envs, auto_reset=False)
        self.N, self.A, self.D = self.env.N, self.env.n_actions, self.env.layout.flat_dim
        self._group_mean = group_mean_matrix(self.env.group_of)
        self._action_type = torch.as_tensor(action_types(tuple(cfg.env.sizes)))  # [N, A]
        unit, obs_index = relative_orders(tuple(cfg.env.sizes), self.env.layout.sizes)
        self._unit = torch.as_tensor(unit)  # [N, A] output unit of each absolute action
        self._obs_index = torch.as_tensor(obs_index)  # [N, D] input column of each relative one
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.tc.seed)
            values = flat_values(self.tc, tuple(cfg.env.sizes))  # train.value_features
            self.policy = DiscretePolicy(self.D, self.A, self.tc.hidden, values)
            self.critic = AttentionCritic(self.D, self.A, self.tc.hidden, self.mc.attend_heads)
        self.target_policy = copy.deepcopy(self.policy).requires_grad_(False)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.policy_opt = torch.optim.Adam(self.policy.parameters(), lr=self.tc.lr)
        self.critic_opt = torch.optim.Adam(
            self.critic.parameters(), lr=self.tc.lr, weight_decay=self.mc.critic_weight_decay
        )
        # buffer_size and batch_size count agent transitions; a joint transition holds N of them
        self.joint_batch = max(1, math.ceil(self.tc.batch_size / self.N))
        self.buffer = JointReplay(
            max(self.joint_batch, math.ceil(self.tc.buffer_size / self.N)),
            self.N,
            self.D,
            self.A,
            self.tc.gamma,
            values=self.tc.value_features,
        )
        self.rng = np.random.default_rng([self.tc.seed, 0x4D41])  # minibatch draws
        self.generator = torch.Generator().manual_seed(self.tc.seed + 0x4D41)  # action draws
        self.alpha = 1.0 / self.mc.reward_scale  # the entropy weight
        self.iteration = 0
        self.total_env_steps = 0
        self.total_updates = 0
        self.bc_done = 0  # env steps of the warm start (train.bc_steps) done
        self._cloning = False

    def state_dict(self) -> dict[str, Any]:
        return {**self.common_state(), "bc_done": self.bc_done}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_common_state(state)
        self.bc_done = int(state.get("bc_done", 0))

    # ----------------------------------------------------------------------------- acting
    def type_prior(self, mask: torch.Tensor) -> torch.Tensor:
        """``-log(#legal actions of the type)`` per action ``[..., N, N+1]`` (types standby,
        execute, intra-group, inter-group), so every legal type starts at equal mass."""
        kind = self._action_type.expand(mask.shape)
        onehot = F.one_hot(kind, 4) * mask[..., None]
        counts = onehot.sum(-2).clamp(min=1).float()
        return -torch.log(counts).gather(-1, kind)

    def _view(self, flat: torch.Tensor) -> torch.Tensor:
        """What the shared networks read of ``flat [..., N, D]``: agent-relative columns."""
        return torch.gather(flat, -1, self._obs_index.expand(flat.shape))

    def _absolute(self, out: torch.Tensor) -> torch.Tensor:
        """A network's per-action output ``[..., N, A]`` in absolute action order."""
        return torch.gather(out, -1, self._unit.expand(out.shape))

    def _units(self, actions: torch.Tensor) -> torch.Tensor:
        """Absolute actions ``[..., N]`` as the networks' output units."""
        table = self._unit.expand((*actions.shape, self.A))
        return torch.gather(table, -1, actions[..., None])[..., 0]

    def _raw(self, net: nn.Module, flat: torch.Tensor) -> torch.Tensor:
        """The policy network's output in absolute action order, before prior and mask."""
        return self._absolute(net(self._view(flat)))

    def _value_logits(self, net: nn.Module, vfeat: torch.Tensor | None) -> torch.Tensor | float:
        """``net``'s value logits of ``vfeat`` (0 without ``train.value_features``)."""
        values = getattr(net, "values", None)
        if values is None:
            return 0.0
        if vfeat is None:
            raise ValueError("this policy reads the actions' values: pass vfeat")
        return values(vfeat)

    def _logits(
        self,
        net: nn.Module,
        flat: torch.Tensor,
        mask: torch.Tensor,
        vfeat: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Masked logits of ``net`` with the type prior (and the value logits)."""
        out = self._raw(net, flat) + self.type_prior(mask) + self._value_logits(net, vfeat)
        return masked_logits(out, mask)

    def policy_logits(
        self, flat: torch.Tensor, mask: torch.Tensor, vfeat: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Masked logits ``[..., N, A]`` (absolute action order) of the current policy."""
        return self._logits(self.policy, flat, mask, vfeat)

    def step_values(self, env: BatchEnv, obs: Observation) -> torch.Tensor | None:
        """The actions' values ``[B, N, N+1]`` the policy reads at ``obs`` (None without)."""
        values = self.policy.values
        return None if values is None else values.features(env, obs)

    def _q(
        self, critic: AttentionCritic, flat: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Q of every absolute action of every agent ``[S, N, A]`` given the others' ``actions``
        (absolute), and the attention logits."""
        q, attend = critic(self._view(flat), self._units(actions))
        return self._absolute(q), attend

    def _policy_actions(
        self,
        flat: torch.Tensor,
        mask: torch.Tensor,
        deterministic: bool,
        target: bool = False,
        vfeat: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(actions, their log-probabilities) of the (target) policy on ``flat`` [..., D]."""
        net = self.target_policy if target else self.policy
        logits = self._logits(net, flat, mask, vfeat)
        if deterministic:
            actions = torch.argmax(logits, dim=-1)
        else:
            actions = gumbel_sample(logits, self.generator)
        log_p = torch.log_softmax(logits, dim=-1).gather(-1, actions[..., None])[..., 0]
        return actions, log_p

    @torch.no_grad()
    def act(
        self,
        env: BatchEnv,
        obs: Observation,
        deterministic: bool = True,
        vfeat: torch.Tensor | None = None,
    ) -> np.ndarray:
        """The policy's actions at ``obs`` (``vfeat``: the values there, computed if None)."""
        mask = torch.from_numpy(np.ascontiguousarray(obs.action_mask))
        flat = torch.from_numpy(obs.flat)
        if vfeat is None:
            vfeat = self.step_values(env, obs)
        if deterministic:
            net = self.policy
            raw = self._raw(net, flat) + self._value_logits(net, vfeat)
            return legal_argmax(raw + self.type_prior(mask), mask).numpy()
        return self._policy_actions(flat, mask, deterministic=False, vfeat=vfeat)[0].numpy()

    def _explore(self, obs: Observation, actions: np.ndarray) -> np.ndarray:
        """``maac.explore``: that share of ``actions`` replaced by draws from the type prior over
        standby, execute and the mates (MAAC sends no messages: it cannot see another group)."""
        if self.mc.explore <= 0:
            return actions
        mask = torch.from_numpy(np.ascontiguousarray(obs.action_mask)) & (self._action_type < 3)
        prior = gumbel_sample(masked_logits(self.type_prior(mask), mask), self.generator)
        swap = torch.rand(prior.shape, generator=self.generator) < self.mc.explore
        return np.where(swap.numpy(), prior.numpy(), actions)

    # ----------------------------------------------------------------------------- training
    def _collect(self, teacher: Any = None) -> tuple[int, int, float]:
        """Run n_envs fresh training episodes with the stochastic policy (or the warm start's
        ``teacher``) into the buffer."""
        env = self.env
        obs = env.reset(train_seeds(self.tc.seed, self.iteration, env.B).tolist())
        batched_steps = env_steps = 0
        episode_reward = 0.0
        steps: list[Step] = []
        values: list[np.ndarray] = []  # train.value_features: the actions' values at each obs
        assert env.state is not None
        while not env.state.done.all():
            active = ~env.state.done
            vfeat = self.step_values(env, obs)
            if vfeat is not None:
                values.append(vfeat.numpy())
            if teacher is not None:
                actions = np.asarray(teacher(env, obs), dtype=np.int64)
            else:
                actions = self._explore(obs, self.act(env, obs, False, vfeat))
            next_obs, reward, done, info = env.step(actions)
            rewards = torch.from_numpy(agent_rewards(info, self.tc))
            credit = credit_mix(rewards, self._group_mean, self.tc).numpy().astype(np.float32)
            steps.append((obs, actions, credit, next_obs, done.copy(), active))
            episode_reward += float(reward.sum())
            batched_steps += 1
            env_steps += int(active.sum())
            obs = next_obs
        if values:  # each step's next observation with its values (the last one's computed here)
            last = self.step_values(env, obs)
            assert last is not None
            values.append(last.numpy())
            steps = [
                (o, a, c, NextObs(nx.flat, nx.action_mask, values[t + 1]), d, act)
                for t, (o, a, c, nx, d, act) in enumerate(steps)
            ]
        for t, row in enumerate(n_step_targets(steps, self.mc.n_step, self.tc.gamma)):
            o, actions, _, _, _, active = steps[t]
            ret, nxt, ended, discount = row
            extra = {}
            if values:
                extra = {"vfeat": values[t][active], "next_vfeat": nxt.vfeat[active]}
            self.buffer.add(
                obs=o.flat[active],
                mask=o.action_mask[active],
                action=actions[active],
                reward=ret[active],
                next_obs=nxt.flat[active],
                next_mask=nxt.action_mask[active],
                done=ended[active].astype(np.float32),
                discount=discount[active].astype(np.float32),
                **extra,
            )
        return batched_steps, env_steps, episode_reward / env.B

    def _critic_step(
        self,
        critic: AttentionCritic,
        opt: torch.optim.Optimizer,
        b: dict[str, torch.Tensor],
        target: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One step of ``critic`` toward ``target`` on the batch's actions; (Q, its MSE)."""
        mc = self.mc
        q_all, attend_logits = self._q(critic, b["obs"], b["action"])
        q = q_all.gather(-1, b["action"][..., None])[..., 0]
        q_loss = F.mse_loss(q, target)
        attend_pen = mc.attend_reg * mc.attend_heads * attend_logits.pow(2).mean()
        loss = q_loss + attend_pen
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(critic.parameters(), mc.critic_clip)
        opt.step()
        return q, q_loss

    def _update(self) -> dict[str, float]:
        """One critic update, one policy update and the soft target updates (reference order)."""
        mc = self.mc
        b = self.buffer.sample(self.joint_batch, self.rng)
        reward, alpha = b["reward"], self.alpha
        # critic
        with torch.no_grad():
            next_a, next_logp = self._policy_actions(
                b["next_obs"], b["next_mask"], False, True, b.get("next_vfeat")
            )
            next_q_all, _ = self._q(self.target_critic, b["next_obs"], next_a)
            next_q = next_q_all.gather(-1, next_a[..., None])[..., 0]
            # discount = gamma^m of the n-step window, 0 when the episode ended inside it
            target = reward + b["discount"][:, None] * (next_q - alpha * next_logp)
        q, q_loss = self._critic_step(self.critic, self.critic_opt, b, target)
        # policy, with actions of all agents drawn from the current policy
        raw = self._raw(self.policy, b["obs"])
        value_logits = self._value_logits(self.policy, b.get("vfeat"))
        logits = masked_logits(raw + self.type_prior(b["mask"]) + value_logits, b["mask"])
        log_probs = torch.log_softmax(logits, dim=-1)
        probs = log_probs.exp()
        with torch.no_grad():
            sampled = gumbel_sample(logits, self.generator)
            q_all_pi, _ = self._q(self.critic, b["obs"], sampled)
        legal = b["mask"].to(raw.dtype)
        if self._cloning:  # the warm start: the teacher's actions, which the buffer holds
            pol_loss = -log_probs.gather(-1, b["action"][..., None]).mean()
        else:  # the exact expectation over the legal actions (illegal ones have probability 0)
            safe_logp = torch.where(b["mask"], log_probs, torch.zeros_like(log_probs))
            per_action = probs * (alpha * safe_logp - q_all_pi.masked_fill(~b["mask"], 0.0))
            pol_loss = per_action.sum(-1).mean()
        logit_pen = mc.policy_reg * (raw.pow(2) * legal).sum() / legal.sum()
        self.policy_opt.zero_grad(set_to_none=True)
        (pol_loss + logit_pen).backward()
        nn.utils.clip_grad_norm_(self.policy.parameters(), mc.policy_clip)
        self.policy_opt.step()
        soft_update(self.target_critic, self.critic, self.tc.tau)
        soft_update(self.target_policy, self.policy, self.tc.tau)
        with torch.no_grad():
            safe = torch.where(b["mask"], log_probs, torch.zeros_like(log_probs))
            state_entropy = -(probs * safe).sum(-1)  # [S, N]
        return {
            "q_loss": q_loss.item(),
            "pol_loss": pol_loss.item(),
            "entropy": state_entropy.mean().item(),
            "q_mean": q.mean().item(),
            "alpha": alpha,
        }

    def iterate(self) -> dict[str, float]:
        """n_envs full training episodes, then updates_per_step updates per batched step taken;
        during the warm start (``train.bc_steps``) the teacher ``train.bc_policy`` acts and the
        policy is fitted to its actions (the critic learns as always)."""
        from sim.policies import make_policy

        self._cloning = self.bc_done < self.tc.bc_steps
        teacher = make_policy(self.tc.bc_policy, self.tc.seed) if self._cloning else None
        batched_steps, env_steps, episode_reward = self._collect(teacher)
        if self._cloning:
            self.bc_done += env_steps
        self.iteration += 1
        self.total_env_steps += env_steps
        stats: dict[str, float] = {
            "env_steps": float(env_steps),
            "updates": 0.0,
            "train_reward": episode_reward,
        }
        if self.total_env_steps < self.tc.warmup_steps or self.buffer.size == 0:
            return stats
        stats.update(self.run_updates(batched_steps * self.tc.updates_per_step))
        return stats

    # ----------------------------------------------------------------------------- export
    def export_actor(self) -> dict[str, np.ndarray]:
        """The policy network (not the target) as plain arrays (``learner.runtime.flat``)."""
        from learner.export import flat_actor_arrays

        tables = {"unit_of_action": self._unit.numpy(), "obs_index": self._obs_index.numpy()}
        net = self.policy
        return flat_actor_arrays(self, net.net, type_prior=True, relative=tables, values=net.values)

    # ----------------------------------------------------------------------------- checkpoints
    stateful: tuple[str, ...] = (
        "policy",
        "critic",
        "target_policy",
        "target_critic",
        "policy_opt",
        "critic_opt",
        "buffer",
    )


def make_maac(cfg: RunConfig) -> Maac:
    """Registry factory: MAAC from a run config."""
    return Maac(cfg)
