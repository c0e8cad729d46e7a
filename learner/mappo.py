"""MAPPO (Yu et al. 2022): a shared PPO policy with a centralised, normalised value over all agents.

- actor: an MLP on the agent's own flat observation, masked logits over the N + 1 actions;
- critic: an MLP on the agent-specific global state, the agent's own flat observation concatenated
  with every agent's ``own`` part (queue, load, speed, alive, leader flag, t/T) and every group's
  current risk, which is what a central trainer can assemble from the observations alone;
- value normalisation: targets standardised by a debiased running mean and variance (MAPPO's
  ``ValueNorm``); the critic predicts normalised values and GAE works on denormalised ones;
- agent-relative action units and group rows (``relative_orders``): "execute" is the same output
  unit for every agent, the mates and the other groups follow in the agent's own order, so one
  shared MLP need not learn a separate output per UAV index;
- on-policy rollouts of ``train.n_envs`` full episodes per iteration, GAE(lambda) on each agent's
  credit (``train.credit_own / credit_group / credit_team``, as the hybrids), then
  ``train.ppo_epochs`` (10) passes of ``mappo.minibatches`` minibatches with the clipped surrogate
  (``train.ppo_clip``), a Huber value loss (``train.value_coef``: 1), an entropy bonus
  (``train.ppo_entropy_coef``) and gradient clipping; advantages standardised per rollout. An
  episode ends at the horizon or when every task is done; both are terminal states (the
  observation carries t / T), so nothing is bootstrapped past them.

With ``train.value_features`` (an extension, ``learner.flat_values``) the actor also reads each
action's value from the agent's own row (``train.value_source = "local"``): ``value_gain *
slope[type] * value`` is added to its logits, the slopes learnt from 0, and the critic reads the
agent's execute and best-send values as the hybrids' value net does.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from configs.run import RunConfig
from configs.train import MappoConfig
from learner.base import Algorithm
from learner.flat_values import VALUE_SUMMARY, flat_values, value_inputs
from learner.policy_ops import (
    agent_rewards,
    credit_mix,
    group_mean_matrix,
    gumbel_sample,
    iter_minibatches,
    legal_argmax,
    masked_logits,
    mlp,
    set_threads,
    train_seeds,
)
from sim.env import BatchEnv
from sim.obs import Observation


def relative_orders(sizes: tuple[int, ...], layout_sizes: dict[str, int]) -> tuple[np.ndarray, ...]:
    """Agent-relative action units and observation columns, so one shared MLP reads its own
    situation the same way whoever it is.

    Returns ``(unit_of_action [N, N+1], obs_index [N, D])``: action ``a`` of agent i is output
    unit ``unit_of_action[i, a]`` (0 standby, 1 execute, then the mates by slot, then the other
    groups in the order ``g(i)+1, g(i)+2, ...`` by slot); the actor reads ``flat[obs_index[i]]``,
    which rolls the per-group rows so that its own group comes first.
    """
    sizes_a = np.asarray(sizes)
    M, N = len(sizes_a), int(sizes_a.sum())
    start = np.r_[0, np.cumsum(sizes_a)[:-1]]
    group_of = np.repeat(np.arange(M), sizes_a)
    unit = np.zeros((N, N + 1), dtype=np.int64)
    width = {k: v for k, v in layout_sizes.items()}
    offsets = np.cumsum([0, *width.values()])[:-1]
    base = dict(zip(width, offsets, strict=True))
    D = int(sum(width.values()))
    obs_index = np.tile(np.arange(D), (N, 1))
    per_group = width["groups"] // M
    for i in range(N):
        order = [i]
        g = group_of[i]
        order += [j for j in range(start[g], start[g] + sizes_a[g]) if j != i]
        for k in range(1, M):
            h = (g + k) % M
            order += list(range(start[h], start[h] + sizes_a[h]))
        unit[i, np.asarray(order) + 1] = np.arange(1, N + 1)
        rolled = (np.arange(M) + g) % M  # relative row r reads absolute group g + r
        cols = (rolled[:, None] * per_group + np.arange(per_group)).reshape(-1)
        obs_index[i, base["groups"] : base["groups"] + width["groups"]] = base["groups"] + cols
    return unit, obs_index


def global_state(obs: Observation) -> np.ndarray:
    """[B, G] float32 central state: every agent's ``own`` part and each group's current risk."""
    B, N = obs.own.shape[:2]
    first_of_group = np.searchsorted(obs.group_of, np.arange(int(obs.group_of.max()) + 1))
    risk_now = obs.risk[:, first_of_group, -1]  # [B, M]
    return np.concatenate([obs.own.reshape(B, -1), risk_now], axis=-1).astype(np.float32)


class ValueNorm(nn.Module):
    """Debiased running mean and variance of value targets (MAPPO's ``ValueNorm``)."""

    mean: torch.Tensor
    mean_sq: torch.Tensor
    debias: torch.Tensor

    def __init__(self, beta: float) -> None:
        super().__init__()
        self.beta = beta
        self.register_buffer("mean", torch.zeros(()), persistent=True)
        self.register_buffer("mean_sq", torch.zeros(()), persistent=True)
        self.register_buffer("debias", torch.zeros(()), persistent=True)

    def _stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        debias = self.debias.clamp(min=1e-5)
        mean, mean_sq = self.mean / debias, self.mean_sq / debias
        return mean, (mean_sq - mean**2).clamp(min=1e-2)

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        w = self.beta
        self.mean.mul_(w).add_(x.mean() * (1 - w))
        self.mean_sq.mul_(w).add_((x**2).mean() * (1 - w))
        self.debias.mul_(w).add_(1 - w)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self._stats()
        return (x - mean) / var.sqrt()

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, var = self._stats()
        return x * var.sqrt() + mean


class Mappo(Algorithm):
    """MAPPO on ``train.n_envs`` parallel training episodes per iteration, weights shared."""

    name = "mappo"

    def __init__(self, cfg: RunConfig, mappo: MappoConfig | None = None) -> None:
        self.cfg, self.tc = cfg, cfg.train
        self.pc = mappo or cfg.mappo
        set_threads(self.tc.threads)
        self.env = BatchEnv(cfg.env, cfg.risk, batch=self.tc.n_envs, auto_reset=False)
        env, H = self.env, self.tc.hidden
        self.N, self.A, self.D = env.N, env.n_actions, env.layout.flat_dim
        self.G = env.N * env.layout.own_dim + env.M
        self.values = flat_values(self.tc, tuple(cfg.env.sizes))  # train.value_features
        extra = VALUE_SUMMARY if self.values is not None else 0
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.tc.seed)
            self.actor = mlp([self.D, H, H, self.A], out_gain=0.01)
            self.critic = mlp([self.D + extra + self.G, H, H, 1], out_gain=1.0)
        self.value_norm = ValueNorm(self.pc.value_norm_beta)
        unit, obs_index = relative_orders(tuple(cfg.env.sizes), env.layout.sizes)
        self._unit = torch.as_tensor(unit)  # [N, A] output unit of each absolute action
        self._obs_index = torch.as_tensor(obs_index)  # [N, D]
        self._group_mean = group_mean_matrix(env.group_of)
        params = [*self.actor.parameters(), *self.critic.parameters()]
        if self.values is not None:
            params.append(self.values.slope)
            self.stateful = (*type(self).stateful, "values")
        self.opt = torch.optim.Adam(params, lr=self.tc.lr, eps=1e-5)
        self.rng = np.random.default_rng([self.tc.seed, 0x5050])  # minibatch order
        self.generator = torch.Generator().manual_seed(self.tc.seed + 0x5050)  # action draws
        self.iteration = 0
        self.total_env_steps = 0
        self.total_updates = 0

    # ----------------------------------------------------------------------------- acting
    def _critic_in(
        self, flat: torch.Tensor, state: torch.Tensor, vfeat: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Per-agent critic input [..., N, D (+ 2) + G] from flat obs [..., N, D], state
        [..., G] and the actions' values [..., N, N+1] (``train.value_features``)."""
        if self.values is not None:
            flat = value_inputs(flat, vfeat, self.values.bound)
        expanded = state.unsqueeze(-2).expand(*flat.shape[:-1], state.shape[-1])
        return torch.cat([flat, expanded], dim=-1)

    def policy_logits(self, flat: torch.Tensor, vfeat: torch.Tensor | None = None) -> torch.Tensor:
        """Logits ``[..., N, N+1]`` in absolute action order from agent-relative units; with
        ``train.value_features`` plus the value logits of ``vfeat [..., N, N+1]``."""
        rel_in = flat.gather(-1, self._obs_index.expand(*flat.shape[:-1], -1))
        rel = self.actor(rel_in)
        logits = rel.gather(-1, self._unit.expand(*rel.shape[:-1], -1))
        if self.values is not None:
            if vfeat is None:
                raise ValueError("this actor reads the actions' values: pass vfeat")
            logits = logits + self.values(vfeat)
        return logits

    def step_values(self, env: BatchEnv, obs: Observation) -> torch.Tensor | None:
        """The actions' values ``[B, N, N+1]`` the actor reads at ``obs`` (None without)."""
        return None if self.values is None else self.values.features(env, obs)

    def credit(self, reward_agent: torch.Tensor) -> torch.Tensor:
        """Per-agent learning signal: the documented own / group / team mix (as the hybrids)."""
        return credit_mix(reward_agent, self._group_mean, self.tc)

    @torch.no_grad()
    def act(self, env: BatchEnv, obs: Observation, deterministic: bool = True) -> np.ndarray:
        mask = torch.from_numpy(np.ascontiguousarray(obs.action_mask))
        logits = self.policy_logits(torch.from_numpy(obs.flat), self.step_values(env, obs))
        if deterministic:
            return legal_argmax(logits, mask).numpy()
        return gumbel_sample(masked_logits(logits, mask), self.generator).numpy()

    # ----------------------------------------------------------------------------- rollout
    @torch.no_grad()
    def _rollout(self) -> dict[str, torch.Tensor]:
        """n_envs fresh episodes with the stochastic policy; tensors with leading dims [T, B]."""
        env = self.env
        obs = env.reset(train_seeds(self.tc.seed, self.iteration, env.B).tolist())
        assert env.state is not None
        steps: dict[str, list[np.ndarray | torch.Tensor]] = {
            k: []
            for k in (
                "flat",
                "state",
                "mask",
                "action",
                "logp",
                "value",
                "reward",
                "team",
                "active",
                *(("vfeat",) if self.values is not None else ()),
            )
        }
        while not env.state.done.all():
            active = ~env.state.done
            flat = torch.from_numpy(obs.flat)
            state = torch.from_numpy(global_state(obs))
            mask = torch.from_numpy(np.ascontiguousarray(obs.action_mask))
            vfeat = self.step_values(env, obs)
            logits = masked_logits(self.policy_logits(flat, vfeat), mask)
            action = gumbel_sample(logits, self.generator)
            logp = torch.log_softmax(logits, -1).gather(-1, action[..., None])[..., 0]
            critic_in = self._critic_in(flat, state, vfeat)
            value = self.value_norm.denormalize(self.critic(critic_in)[..., 0])
            if vfeat is not None:
                steps["vfeat"].append(vfeat)
            obs, team, _, info = env.step(action.numpy())
            reward = self.credit(torch.from_numpy(agent_rewards(info, self.tc)))
            for key, item in (("flat", flat), ("state", state), ("mask", mask),
                              ("action", action), ("logp", logp), ("value", value),
                              ("reward", reward), ("team", torch.from_numpy(team).float()),
                              ("active", torch.from_numpy(active))):  # fmt: skip
                steps[key].append(item)
        return {
            key: torch.stack([torch.as_tensor(x) for x in items]) for key, items in steps.items()
        }

    def _advantages(self, roll: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """GAE over time for every (episode, agent); steps after an episode's end are zero."""
        value, reward, active = roll["value"], roll["reward"], roll["active"].float()
        T = reward.shape[0]
        gamma, lam = self.tc.gamma, self.tc.gae_lambda
        adv = torch.zeros_like(value)
        running = torch.zeros_like(value[0])
        for t in reversed(range(T)):  # over time steps only; agents and episodes are batched
            next_alive = active[t + 1] if t + 1 < T else torch.zeros_like(active[t])
            next_value = value[t + 1] if t + 1 < T else torch.zeros_like(value[t])
            delta = reward[t] + gamma * next_alive[:, None] * next_value - value[t]
            running = (delta + gamma * lam * next_alive[:, None] * running) * active[t][:, None]
            adv[t] = running
        return adv, adv + value

    # ----------------------------------------------------------------------------- update
    def _ppo_epochs(self, roll: dict[str, torch.Tensor]) -> dict[str, float]:
        pc, tc = self.pc, self.tc
        clip = tc.ppo_clip
        adv, returns = self._advantages(roll)
        keep = roll["active"].reshape(-1)  # rows are (step, episode) pairs with all N agents
        rows = {
            k: v.reshape(-1, *v.shape[2:])[keep]
            for k, v in roll.items()
            if k not in ("reward", "team")
        }
        rows["adv"], rows["returns"] = (
            adv.reshape(-1, self.N)[keep],
            returns.reshape(-1, self.N)[keep],
        )
        self.value_norm.update(rows["returns"])
        rows["adv"] = (rows["adv"] - rows["adv"].mean()) / (rows["adv"].std() + 1e-8)
        sums = {"pol_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "clip_frac": 0.0}
        n_updates = 0
        for _ in range(tc.epochs):
            for idx in iter_minibatches(len(keep.nonzero()), pc.minibatches, self.rng):
                mb = {k: v[torch.from_numpy(idx)] for k, v in rows.items()}
                vfeat = mb.get("vfeat")
                logits = masked_logits(self.policy_logits(mb["flat"], vfeat), mb["mask"])
                log_probs = torch.log_softmax(logits, -1)
                logp = log_probs.gather(-1, mb["action"][..., None])[..., 0]
                ratio = torch.exp(logp - mb["logp"])
                surr = torch.min(ratio * mb["adv"], ratio.clamp(1 - clip, 1 + clip) * mb["adv"])
                pol_loss = -surr.mean()
                entropy = -(log_probs.exp() * log_probs).sum(-1).mean()
                value = self.critic(self._critic_in(mb["flat"], mb["state"], vfeat))[..., 0]
                target = self.value_norm.normalize(mb["returns"])
                value_loss = F.huber_loss(value, target, delta=pc.huber_delta)
                loss = pol_loss - tc.ppo_entropy_coef * entropy + tc.value_weight * value_loss
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self.actor.parameters(), pc.max_grad_norm)
                nn.utils.clip_grad_norm_(self.critic.parameters(), pc.max_grad_norm)
                self.opt.step()
                n_updates += 1
                sums["pol_loss"] += pol_loss.item()
                sums["value_loss"] += value_loss.item()
                sums["entropy"] += entropy.item()
                sums["clip_frac"] += ((ratio - 1).abs() > clip).float().mean().item()
        self.total_updates += n_updates
        return {"updates": float(n_updates), **{k: v / n_updates for k, v in sums.items()}}

    def iterate(self) -> dict[str, float]:
        """One on-policy rollout of n_envs episodes, then the PPO epochs on it."""
        roll = self._rollout()
        self.iteration += 1
        env_steps = int(roll["active"].sum())
        self.total_env_steps += env_steps
        stats = {
            "env_steps": float(env_steps),
            "train_reward": float(roll["team"].sum()) / self.env.B,
        }
        stats.update(self._ppo_epochs(roll))
        return stats

    # ----------------------------------------------------------------------------- export
    def export_actor(self) -> dict[str, np.ndarray]:
        """The actor and its agent-relative index tables as plain arrays (``runtime.flat``)."""
        from learner.export import flat_actor_arrays

        tables = {"unit_of_action": self._unit.numpy(), "obs_index": self._obs_index.numpy()}
        return flat_actor_arrays(self, self.actor, relative=tables, values=self.values)

    # ----------------------------------------------------------------------------- checkpoints
    stateful: tuple[str, ...] = ("actor", "critic", "value_norm", "opt")


def make_mappo(cfg: RunConfig) -> Mappo:
    """Registry factory: MAPPO from a run config."""
    return Mappo(cfg)
