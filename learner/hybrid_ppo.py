"""HAMRL, HAMA and the ablations trained on-policy: clipped actor-critic, GAE, per-agent credit.

The actor is the hybrid-attention network of ``learner.networks`` (Eqs. 13-18) with its leaders'
messages under the inter-group budget, exactly as in ``learner.hamrl``; only the training differs.
Why on-policy: with the MADDPG-style trainer (Eqs. 19-20) the per-agent Q-gaps between actions are
a few hundredths of the team reward / N, below its regularisers, so the argmax policy never
migrated and stayed at "execute where it pays". Here every iteration:

1. **Rollout** of ``train.n_envs`` fresh training episodes, actions sampled from the policy; each
   step stores the observations, the leaders, the message-channel snapshot (what the budget
   delivered), the actions, their log-probabilities and the per-agent rewards.
2. **Credit**: agent i learns on ``credit_own * r_i + credit_group * mean_{j in g(i)} r_j +
   credit_team * R / N`` (``r_i`` = ``info["reward_agent"]``, its own part of Eq. 11). Own reward
   times execution precisely; the group mean pays a sender for the work its mate does with the
   task; evaluation always reports the team reward of Eq. 11.
3. **Returns the learner can see**: values are learnt on returns standardised by a running mean
   and standard deviation (MAPPO's value normalisation); advantages (GAE) are standardised per
   rollout, so the exploration weight means the same at every reward scale and swarm size.
4. **Update**: ``ppo_epochs`` (4) passes over minibatches of ``ppo_minibatch`` joint steps (all
   agents of a step together, so the leaders' messages are recomputed with gradient from the
   leaders' own rows), clipped surrogate, value loss, exploration bonus ``-KL(pi || type prior)``.

The value network ``V(o_i, M_i)`` sees the agent's flat observation and its inter-group context
``M_i`` (detached), the same information its actor has.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from configs.run import RunConfig
from learner.flat_values import VALUE_SUMMARY, value_inputs
from learner.hamrl import HybridAC, HybridBase, split_obs
from learner.networks import ILLEGAL_LOGIT, HybridActor
from learner.policy_ops import (
    agent_rewards,
    credit_mix,
    group_mean_matrix,
    iter_minibatches,
    train_seeds,
)
from sim.values.value_sends import encode_value

GRAD_CLIP = 1.0
SNAP_KEYS = ("held", "avail", "age", "delivered", "bits")


class RunningNorm(nn.Module):
    """Debiased running mean and variance of returns (exponential, ``beta``); a state dict."""

    mean: torch.Tensor  # buffers (``register_buffer``), declared for the type checker
    sq: torch.Tensor
    debias: torch.Tensor

    def __init__(self, beta: float = 0.999) -> None:
        super().__init__()
        self.beta = beta
        self.register_buffer("mean", torch.zeros(()))
        self.register_buffer("sq", torch.zeros(()))
        self.register_buffer("debias", torch.zeros(()))

    def update(self, x: torch.Tensor) -> None:
        b = self.beta
        self.mean.mul_(b).add_((1 - b) * x.mean())
        self.sq.mul_(b).add_((1 - b) * (x * x).mean())
        self.debias.mul_(b).add_(1 - b)

    def stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        d = self.debias.clamp(min=1e-5)
        mean = self.mean / d
        var = (self.sq / d - mean * mean).clamp(min=1e-4)
        return mean, var.sqrt()


class ValueNet(nn.Module):
    """``V(o_i, M_i)``: an MLP on the flat observation and the detached inter-group context."""

    def __init__(self, flat_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(flat_dim + hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, 1),
        )

    def forward(self, flat: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([flat, ctx], dim=-1)).squeeze(-1)  # type: ignore[no-any-return]


class HybridPPO(HybridBase):
    """A hybrid-attention variant (``hamrl``, ``hama``, ``hamrl_*``) trained by PPO."""

    def __init__(self, cfg: RunConfig, variant: str = "hamrl") -> None:
        self._init_common(cfg, variant)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.tc.seed)
            self.actor = HybridActor(self.spec)
            extra = VALUE_SUMMARY if self.spec.value_features else 0
            self.value = ValueNet(self.layout.flat_dim + extra, self.spec.hidden)
        self.ret_norm = RunningNorm()
        # the largest encoded value: the value net reads its inputs over it (value_inputs)
        self.value_bound = float(encode_value(self.spec.value_clip, self.spec.value_clip, False))
        self._params = [*self.actor.parameters(), *self.value.parameters()]
        self.opt = torch.optim.Adam(self._params, lr=self.tc.lr, foreach=True)
        self.rng = np.random.default_rng([self.tc.seed, 0x5050])
        self.generator = torch.Generator().manual_seed(self.tc.seed + 0x5050)
        self._group_mean = group_mean_matrix(self.env.group_of)
        self.bc_done = 0

    stateful = ("actor", "value", "opt", "ret_norm")

    def state_dict(self) -> dict[str, Any]:
        from learner.checkpoint import to_tensors

        extra = {"channel": self._train_channel.state_dict(), "bc_done": self.bc_done}
        return to_tensors({**self.common_state(), **extra})

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_common_state(state)
        self._train_channel.load_state_dict(state["channel"])
        self.bc_done = int(state.get("bc_done", 0))

    # ----------------------------------------------------------------------------- rollout
    def credit(self, reward_agent: torch.Tensor) -> torch.Tensor:
        """The learning signal ``[..., N]`` of each agent from the per-agent rewards."""
        return credit_mix(reward_agent, self._group_mean, self.tc)

    @torch.inference_mode()
    def _rollout(
        self,
        teacher: Any = None,
        seeds: np.ndarray | None = None,
        labeller: Any = None,
    ) -> dict[str, torch.Tensor]:
        """``n_envs`` episodes (fresh training seeds unless ``seeds``); ``teacher`` (a sim
        policy) acts instead of the actor; ``labeller`` (a sim policy) only labels the actor's
        states with its actions (``teacher_action``)."""
        env = self.env
        soft = self.tc.bc_soft  # train.bc_soft: the teacher's soft targets beside its actions
        if seeds is None:
            seeds = train_seeds(self.tc.seed, self.iteration, env.B)
        obs = env.reset(seeds)
        assert env.state is not None
        channel = self._train_channel
        channel.begin_step(np.ones(env.B, bool), obs.leader >= 0)
        rows: dict[str, list[np.ndarray]] = {}
        while not env.state.done.all():
            active = ~env.state.done
            snap = channel.snapshot()
            parts = split_obs(self.layout, torch.from_numpy(obs.flat))
            values = None if self._value_rule is None else self.step_values(env, obs)
            leader = torch.as_tensor(obs.leader, dtype=torch.long)
            snap_t = {k: torch.as_tensor(v) for k, v in snap.items()}
            mask = torch.as_tensor(obs.action_mask)
            logits, ctx, sent = self._logits(self.actor, parts, leader, snap_t, mask, values)
            vfeat = parts.get("vfeat")
            if teacher is None:
                u = torch.rand(logits.shape, generator=self.generator).clamp_(1e-20, 1 - 1e-7)
                actions = (logits - torch.log(-torch.log(u))).argmax(-1)
            elif soft:
                acts, probs = teacher.targets(env, obs, soft)
                actions = torch.as_tensor(acts, dtype=torch.long)
            else:
                actions = torch.as_tensor(np.asarray(teacher(env, obs)), dtype=torch.long)
            logp = torch.log_softmax(logits, -1).gather(-1, actions[..., None])[..., 0]
            flat = torch.from_numpy(obs.flat)
            value = self.value(value_inputs(flat, vfeat, self.value_bound), ctx)
            channel.receive(sent.numpy())
            next_obs, _, done, info = env.step(actions.numpy())
            if not env.state.done.all():
                channel.begin_step(np.zeros(env.B, bool), next_obs.leader >= 0)
            step = {
                "flat": obs.flat,
                "mask": obs.action_mask,
                "leader": obs.leader.astype(np.int64),
                "action": actions.numpy(),
                "logp": logp.numpy(),
                "value": value.numpy(),
                "reward": agent_rewards(info, self.tc),
                "active": active,
                **{f"snap_{k}": np.asarray(v) for k, v in snap.items()},
            }
            if vfeat is not None:
                step["vfeat"] = vfeat.numpy()
            if labeller is not None and soft:
                acts, probs = labeller.targets(env, obs, soft)
                step["teacher_action"] = acts
            elif labeller is not None:
                step["teacher_action"] = np.asarray(labeller(env, obs), np.int64)
            if soft and (teacher is not None or labeller is not None):
                step["teacher_probs"] = probs.astype(np.float32)
            for k, v in step.items():
                rows.setdefault(k, []).append(np.asarray(v))
            obs = next_obs
        return {k: torch.as_tensor(np.stack(v)) for k, v in rows.items()}  # [T, B, ...]

    def _advantages(self, r: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(GAE advantages, normalised return targets), both ``[T, B, N]``."""
        tc = self.tc
        mean, std = self.ret_norm.stats()
        values = r["value"] * std + mean
        reward = self.credit(r["reward"])
        alive = r["active"].float()[..., None].expand_as(values)
        T = values.shape[0]
        adv = torch.zeros_like(values)
        last = torch.zeros_like(values[0])
        for t in reversed(range(T)):
            nxt = values[t + 1] * alive[t + 1] if t + 1 < T else torch.zeros_like(values[0])
            delta = reward[t] + tc.gamma * nxt - values[t]
            carry = alive[t + 1] if t + 1 < T else torch.zeros_like(last)
            last = delta + tc.gamma * tc.gae_lambda * carry * last
            adv[t] = last * alive[t]
        returns = adv + values
        live = alive > 0
        self.ret_norm.update(returns[live])
        mean, std = self.ret_norm.stats()
        return adv, (returns - mean) / std

    # ----------------------------------------------------------------------------- update
    def _minibatch_loss(
        self, b: dict[str, torch.Tensor], bc: bool
    ) -> tuple[torch.Tensor, dict[str, float]]:
        parts = split_obs(self.layout, b["flat"])
        if "vfeat" in b:
            parts["vfeat"] = b["vfeat"]
        snap = {k: b[f"snap_{k}"] for k in SNAP_KEYS}
        logits, ctx, _ = self._logits(self.actor, parts, b["leader"], snap, b["mask"])
        log_probs = torch.log_softmax(logits, -1)
        logp = log_probs.gather(-1, b["action"][..., None])[..., 0]
        # agents with a choice (more than standby legal) in live episodes carry the loss
        weight = (b["mask"].sum(-1) > 1).float() * b["active"].float()[:, None]
        if "use" in b:  # learnt from traffic: only the agents' own choices (learner.online)
            weight = weight * b["use"].float()
        denom = weight.sum().clamp(min=1.0)
        if bc:
            acc = ((logits.argmax(-1) == b["action"]).float() * weight).sum() / denom
            target = logp if "teacher_probs" not in b else soft_logp(log_probs, b["teacher_probs"])
            loss = -(target * weight).sum() / denom
            stats = {"bc_loss": loss.item(), "bc_accuracy": acc.item()}
            if self.tc.bc_value:
                v_loss = self._value_loss(b, ctx)
                loss = loss + self.tc.value_weight * v_loss
                stats["v_loss"] = v_loss.item()
            return loss, stats
        adv = b["adv"]
        ratio = torch.exp(logp - b["logp"])
        clip = self.tc.ppo_clip
        surrogate = torch.minimum(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv)
        pi_loss = -(surrogate * weight).sum() / denom
        v_loss = self._value_loss(b, ctx)
        probs = log_probs.exp()
        prior = self.actor.exploration_prior(parts, b["mask"])
        log_q = torch.log_softmax(torch.where(b["mask"], prior, ILLEGAL_LOGIT), -1)
        kl = (probs * torch.where(b["mask"], log_probs - log_q, 0.0)).sum(-1)
        kl_mean = (kl * weight).sum() / denom
        loss = pi_loss + self.tc.value_weight * v_loss + self.tc.ppo_entropy_coef * kl_mean
        with torch.no_grad():
            approx_kl = (((ratio - 1) - (logp - b["logp"])) * weight).sum() / denom
        stats = {
            "pi_loss": pi_loss.item(),
            "v_loss": v_loss.item(),
            "kl_prior": kl_mean.item(),
            "approx_kl": approx_kl.item(),
        }
        if "teacher_action" in b:  # train.bc_keep: the teacher's labels of these states
            if "teacher_probs" in b:
                keep = soft_logp(log_probs, b["teacher_probs"])
            else:
                keep = log_probs.gather(-1, b["teacher_action"][..., None])[..., 0]
            keep_loss = -(keep * weight).sum() / denom
            loss = loss + self.tc.bc_keep * keep_loss
            stats["keep_loss"] = keep_loss.item()
        return loss, stats

    def _value_loss(self, b: dict[str, torch.Tensor], ctx: torch.Tensor) -> torch.Tensor:
        """Huber loss of the value net against the normalised returns ``b["ret"]`` over the live
        steps (the inter-group context detached: the value does not train the messages)."""
        value = self.value(value_inputs(b["flat"], b.get("vfeat"), self.value_bound), ctx.detach())
        live = b["active"].float()[:, None].expand_as(value)
        return (F.smooth_l1_loss(value, b["ret"], reduction="none") * live).sum() / live.sum()

    def _optimise(self, data: dict[str, torch.Tensor], epochs: int, bc: bool) -> dict[str, float]:
        rows = torch.nonzero(data["active"].reshape(-1))[:, 0].numpy()  # live (t, b) steps
        flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in data.items()}
        n_batches = max(1, math.ceil(len(rows) / self.tc.ppo_minibatch))
        sums: dict[str, float] = {}
        count = 0
        for _ in range(epochs):
            for idx in iter_minibatches(len(rows), n_batches, self.rng):
                sel = torch.as_tensor(rows[idx])
                loss, stats = self._minibatch_loss({k: v[sel] for k, v in flat.items()}, bc)
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self._params, GRAD_CLIP)
                self.opt.step()
                count += 1
                for k, v in stats.items():
                    sums[k] = sums.get(k, 0.0) + v
        self.total_updates += count
        return {"updates": float(count), **{k: v / max(count, 1) for k, v in sums.items()}}

    def rl_lr(self) -> float:
        """The learning rate of an RL update: ``lr`` falling linearly with the env steps from the
        RL's first (after the warm start) to ``lr * lr_end`` at ``env_steps`` (``train.lr_end``);
        the warm start runs at ``lr``."""
        tc = self.tc
        start = tc.bc_steps
        span = max(tc.env_steps - start, 1)
        done = min(max(self.total_env_steps - start, 0) / span, 1.0)
        return tc.lr * (1.0 - (1.0 - tc.lr_end) * done)

    def _set_lr(self, lr: float) -> None:
        for group in self.opt.param_groups:
            group["lr"] = lr

    def iterate(self) -> dict[str, float]:
        """One rollout of ``n_envs`` episodes, then the PPO (or warm-start cloning) passes."""
        return self.iterate_on(None)

    def iterate_on(self, seeds: np.ndarray | None) -> dict[str, float]:
        """``iterate`` on the episodes ``seeds [n_envs]`` (None: fresh training seeds); the
        swarm's online learner trains on its own episodes' seeds."""
        from sim.policies import make_policy

        tc = self.tc
        bc = self.bc_done < tc.bc_steps
        keep = not bc and tc.bc_steps > 0 and tc.bc_keep > 0
        teacher = make_policy(tc.bc_policy, tc.seed) if bc or keep else None
        if keep:
            data = self._rollout(None, seeds, labeller=teacher)
        else:
            data = self._rollout(teacher, seeds)
        env_steps = int(data["active"].sum())
        team = float(data["reward"].sum()) / self.env.B
        self.iteration += 1
        self.total_env_steps += env_steps
        if bc:
            self._set_lr(tc.lr)
            self.bc_done += env_steps
            if self.tc.bc_value:
                data["ret"] = self._advantages(data)[1]
            stats = self._optimise(data, self.tc.epochs, bc=True)
        else:
            self._set_lr(self.rl_lr())
            adv, ret = self._advantages(data)
            alive = (data["active"].float()[..., None].expand_as(adv)) > 0
            std = adv[alive].std().clamp(min=1e-6)
            data["adv"] = (adv - adv[alive].mean()) / std
            data["ret"] = ret
            stats = self._optimise(data, self.tc.epochs, bc=False)
        return {"env_steps": float(env_steps), "train_reward": team, **stats}


def soft_logp(log_probs: torch.Tensor, probs: torch.Tensor) -> torch.Tensor:
    """``sum_a q(a) log pi(a)`` of soft targets ``probs`` (0 on illegal actions, whose log
    probabilities are about -1e10) over the last axis."""
    return torch.where(probs > 0, probs * log_probs, 0.0).sum(-1)


def make_hamrl(cfg: RunConfig) -> HybridBase:
    """Registry factory for ``train.algo`` in hamrl, hama and the hamrl_* ablations: trained by
    PPO (``train.update = "ppo"``, ``learner.hybrid_ppo``) or MADDPG-style (``"maddpg"``)."""
    if cfg.train.update == "ppo":
        return HybridPPO(cfg, cfg.train.algo)
    return HybridAC(cfg, cfg.train.algo)
