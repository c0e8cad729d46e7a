"""Learning from the swarm's traffic: step records into trajectories, V-trace and PPO's clip (APPO).

The swarm's ``step`` records carry everything an off-policy actor-critic needs: every agent's
observation, action, the behaviour's log-probability of it and the weights version that chose it,
each agent's own part of the team reward and the hand-off credit, and the group messages as
delivered with their ages. ``StepAssembler`` turns the records, in the order they arrive, into
episodes (``replay.episodes.Episode``) and counts every record it cannot use and why;
``TrafficLearner`` trains the hybrid actor (``learner.hybrid_ppo.HybridPPO``) on them:

- the **target policy** is the learner's own softmax ``pi``; the **behaviour** ``mu`` is what the
  UAVs ran (their sampled softmax at the weights version they held, or a rule), known per action;
- **value targets by V-trace** (IMPALA), per agent on its credit (``train.credit_*``):
  ``v_t = V_t + rho_t delta_t + gamma c_t (v_{t+1} - V_{t+1})``, ``delta_t = r_t + gamma V_{t+1}
  - V_t``, ``rho_t = min(1, pi/mu)``, ``c_t = lambda min(1, pi/mu)`` (rho-bar = c-bar = 1;
  ``train.gae_lambda``): on-policy it is GAE(lambda)'s return;
- **policy by PPO's clipped surrogate on the recorded probabilities** (APPO): ratio ``pi/mu``
  clipped to ``1 +- train.ppo_clip``, advantage ``r_t + gamma v_{t+1} - V_t`` (standardised), the
  value loss and the exploration bonus of ``HybridPPO``; ``train.ppo_epochs`` passes per round;
- **reuse**: a round trains on the episodes that arrived since the last round plus the most
  recent earlier ones, ``swarm.round_episodes`` in all, as long as their behaviour is within
  ``swarm.max_lag`` weights versions of the learner's; the clip keeps each reuse inside the
  trust region around the behaviour that collected it;
- **keeping up**: a round takes every episode that completed since the last one, batched (its
  earlier-episode share shrinks first); rounds that batched more than one new episode are counted.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from bus import messages
from configs.run import RunConfig
from learner.flat_values import value_inputs
from learner.hamrl import split_obs
from learner.offline import Steps, build_steps
from learner.policy_ops import credit_mix, group_mean_matrix
from replay.episodes import Episode, episode_of

log = logging.getLogger(__name__)

FORWARD_CHUNK = 256  # joint steps per no-grad forward pass


@dataclasses.dataclass
class TrafficCounts:
    """Every step record the learner received: ``used`` (trained on at least once), ``dropped``
    by reason, or still ``pending`` (in an episode not yet trained on); ``lag``: how many weights
    versions each step's behaviour was behind the learner, per use in a round."""

    received: int = 0
    used: int = 0
    dropped: dict[str, int] = dataclasses.field(default_factory=dict)
    lag: dict[int, int] = dataclasses.field(default_factory=dict)  # versions behind -> step uses
    rounds: int = 0
    batched_rounds: int = 0  # rounds that took more than one new episode (the learner was behind)
    max_batch: int = 0  # most new episodes one round took
    seeded: int = 0  # steps of recordings (hamrl launch --replay) trained on before the traffic

    def drop(self, reason: str, n: int = 1) -> None:
        if n:
            self.dropped[reason] = self.dropped.get(reason, 0) + n

    def add_lag(self, lags: np.ndarray) -> None:
        values, counts = np.unique(np.asarray(lags, np.int64), return_counts=True)
        for v, c in zip(values.tolist(), counts.tolist(), strict=True):
            self.lag[v] = self.lag.get(v, 0) + c

    def lag_quantile(self, q: float) -> int | None:
        """The ``q`` quantile of the lag over every step use (None before the first round)."""
        total = sum(self.lag.values())
        if total == 0:
            return None
        acc = 0
        for v in sorted(self.lag):
            acc += self.lag[v]
            if acc >= q * total:
                return v
        return max(self.lag)

    def as_dict(self, pending: int) -> dict[str, Any]:
        dropped = sum(self.dropped.values())
        return {
            "received": self.received,
            "used": self.used,
            "dropped": dict(sorted(self.dropped.items())),
            "pending": pending,
            "unaccounted": self.received - self.used - dropped - pending,
            "lag_p50": self.lag_quantile(0.5),
            "lag_p99": self.lag_quantile(0.99),
            "lag": {str(k): v for k, v in sorted(self.lag.items())},
            "rounds": self.rounds,
            "batched_rounds": self.batched_rounds,
            "max_batch": self.max_batch,
            "seeded": self.seeded,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrafficCounts:
        """Counts saved by ``as_dict`` (a resumed learner carries on counting)."""
        return cls(
            received=int(d.get("received", 0)),
            used=int(d.get("used", 0)),
            dropped={str(k): int(v) for k, v in d.get("dropped", {}).items()},
            lag={int(k): int(v) for k, v in d.get("lag", {}).items()},
            rounds=int(d.get("rounds", 0)),
            batched_rounds=int(d.get("batched_rounds", 0)),
            max_batch=int(d.get("max_batch", 0)),
            seeded=int(d.get("seeded", 0)),
        )


class StepAssembler:
    """Step records, in the order they arrive, into episodes of consecutive steps.

    Dropped and counted: ``malformed`` (not this swarm's shape), ``no behaviour`` (a schema-1
    record: no probabilities or per-agent rewards), ``late`` (a step of an episode already closed,
    or before the last one held: it arrived after its successors). A gap closes the open episode
    as cut; a cut episode's last step only bootstraps the return before it (``no successor``).
    """

    def __init__(self, n_uavs: int, flat_dim: int, counts: TrafficCounts) -> None:
        self.shape = (n_uavs, flat_dim)
        self.counts = counts
        self.open: list[messages.Step] = []
        self.last: tuple[str, int, int] | None = None  # (run, episode, t) of the newest step held

    @property
    def pending(self) -> int:
        return len(self.open)

    def add(self, step: messages.Step) -> list[Episode]:
        """Take one record; return the episodes it completes (0, 1 or 2)."""
        self.counts.received += 1
        n = self.shape[0]
        if step.obs.shape != self.shape or step.msg_age.ndim != 1:
            self.counts.drop("malformed")
            return []
        if step.version.size != n or step.rewards.size != n or step.handoff.size != n:
            self.counts.drop("no behaviour")
            return []
        last, here = self.last, (step.run, step.episode, step.t)
        if last is not None and here[0] == last[0] and here[1:] <= last[1:]:
            self.counts.drop("late")  # its successors are in: it arrived after them
            return []
        out = []
        follows = last is not None and here[:2] == last[:2] and step.t == last[2] + 1
        if self.open and not follows:
            out += self._close(terminated=False)
        self.open.append(step)
        self.last = here
        if step.done:
            out += self._close(terminated=True)
        return out

    def flush(self) -> list[Episode]:
        """The open episode, cut (at a stop)."""
        return self._close(terminated=False) if self.open else []

    def _close(self, *, terminated: bool) -> list[Episode]:
        steps, self.open = self.open, []
        if not terminated:
            self.counts.drop("no successor")  # its last step only bootstraps the one before
            if len(steps) < 2:
                return []
        return [episode_of(steps, terminated=terminated)]


@dataclasses.dataclass
class _Entry:
    """An episode as training inputs, with what V-trace needs beside them."""

    steps: Steps
    credit: torch.Tensor  # [T, N] each agent's learning signal
    mu_logp: torch.Tensor  # [T, N] the behaviour's log-probabilities (0 where it had none)
    known: torch.Tensor  # [T, N] bool: the agent's own choice, with a recorded probability
    version: np.ndarray  # [T] the oldest behaviour version among the step's agents
    terminated: bool
    seeded: bool
    uses: int = 0

    def __len__(self) -> int:
        return len(self.steps)

    @property
    def trained(self) -> int:
        """Steps with a transition (a cut episode's last one only bootstraps)."""
        return len(self) if self.terminated else len(self) - 1


class TrafficLearner:
    """The off-policy rounds of the ``traffic`` mode on a ``HybridPPO`` learner ``algo``."""

    def __init__(self, algo: Any, cfg: RunConfig, counts: TrafficCounts | None = None) -> None:
        self.algo, self.cfg, self.tc = algo, cfg, cfg.train
        self.counts = counts or TrafficCounts()
        self.fresh: list[_Entry] = []  # not trained on yet
        self.window: list[_Entry] = []  # trained on, kept for reuse (oldest first)
        self._group_mean = group_mean_matrix(algo.env.group_of)

    @property
    def pending(self) -> int:
        """Steps held for training that no round has used yet."""
        return sum(e.trained for e in self.fresh if not e.seeded)

    def entry(self, episode: Episode, seeded: bool = False) -> _Entry:
        steps = build_steps(self.algo, [episode], self.cfg)
        r = episode.rewards + self.tc.credit_handoff * episode.handoff
        credit = credit_mix(torch.from_numpy(np.asarray(r, np.float32)), self._group_mean, self.tc)
        recorded = episode.version != messages.NOT_RECORDED
        own = np.where(recorded, episode.version, np.iinfo(np.int64).max).min(-1)
        version = np.where(recorded.any(-1), own, -1)
        return _Entry(
            steps=steps,
            credit=credit.float(),
            mu_logp=torch.from_numpy(np.where(recorded, episode.logp, 0.0).astype(np.float32)),
            known=torch.from_numpy(recorded) & steps.choice,
            version=version,
            terminated=episode.terminated,
            seeded=seeded,
        )

    def add(self, episode: Episode) -> None:
        """An episode assembled from the traffic, for the next round."""
        self.fresh.append(self.entry(episode))

    def seed(self, episodes: Sequence[Episode], version: int) -> dict[str, float]:
        """Train one round on recorded episodes (``hamrl launch --replay``) before any traffic;
        they stay in the window for reuse like earlier traffic."""
        usable = [e for e in episodes if e.per_agent and (e.terminated or len(e) > 1)]
        if len(usable) < len(episodes):
            log.info("seeding: %d recorded episodes without per-agent rewards or a transition"
                     " skipped", len(episodes) - len(usable))  # fmt: skip
        entries = [self.entry(e, seeded=True) for e in usable]
        if not entries:
            return {}
        self.counts.seeded += sum(e.trained for e in entries)
        self.fresh = entries + self.fresh
        return self.round(version)

    # ----------------------------------------------------------------------------- a round
    def round(self, version: int) -> dict[str, float]:
        """Train on the new episodes and the reusable earlier ones; empty when nothing is new."""
        if not self.fresh:
            return {}
        cfg = self.cfg.swarm
        fresh, self.fresh = self.fresh, []
        lags = [self._lag(e, version) for e in fresh]
        for e, lag in zip(fresh, lags, strict=True):
            if not e.seeded:
                stale = int((lag[: e.trained] > cfg.max_lag).sum())
                self.counts.drop("stale", stale)
                self.counts.used += e.trained - stale
        live = [e for e in self.window if e.seeded or self._lag(e, version).max() <= cfg.max_lag]
        room = max(cfg.round_episodes - len(fresh), 0)
        again = live[len(live) - room :] if room else []
        batch = fresh + again
        self.window = (live + fresh)[-max(cfg.round_episodes, 1) :]
        n_new = sum(not e.seeded for e in fresh)
        self.counts.rounds += 1
        self.counts.max_batch = max(self.counts.max_batch, n_new)
        if n_new > 1:
            self.counts.batched_rounds += 1
            log.info("learner behind: one round took %d new episodes", n_new)
        data, live_lags = self._data(batch, version)
        self.counts.add_lag(live_lags)
        algo = self.algo
        algo.iteration += 1
        algo.total_env_steps += sum(e.trained for e in fresh if not e.seeded)
        for e in batch:
            e.uses += 1
        info = {"episodes": float(len(batch)), "new_episodes": float(n_new)}
        if not bool(data["active"].any()):  # every step stale: nothing to learn from
            return {"updates": 0.0, **info}
        algo._set_lr(algo.rl_lr())
        return {**algo._optimise(data, self.tc.epochs, bc=False), **info}

    def _lag(self, e: _Entry, version: int) -> np.ndarray:
        """[T] versions each step's behaviour is behind ``version`` (0 for a recording's)."""
        if e.seeded:
            return np.zeros(len(e), np.int64)
        return np.where(e.version >= 0, version - e.version, 0)

    @torch.no_grad()
    def _forward(self, s: Steps) -> tuple[torch.Tensor, torch.Tensor]:
        """(the learner's log-probabilities of the recorded actions [S, N], its values [S, N]
        in reward units)."""
        algo = self.algo
        logps, values = [], []
        for idx in torch.arange(len(s)).split(FORWARD_CHUNK):
            flat = s.obs[idx]
            parts = split_obs(algo.layout, flat)
            vfeat = None if s.vfeat is None else s.vfeat[idx]
            if vfeat is not None:
                parts["vfeat"] = vfeat
            snap = {k: v[idx] for k, v in s.snap.items()}
            logits, ctx, _ = algo._logits(algo.actor, parts, s.leader[idx], snap, s.mask[idx])
            lp = torch.log_softmax(logits, -1).gather(-1, s.action[idx, :, None])[..., 0]
            logps.append(lp)
            values.append(algo.value(value_inputs(flat, vfeat, algo.value_bound), ctx))
        mean, std = algo.ret_norm.stats()
        return torch.cat(logps), torch.cat(values) * std + mean

    def _data(self, batch: list[_Entry], version: int) -> tuple[dict[str, torch.Tensor], Any]:
        """The round's inputs of ``HybridPPO._optimise`` ([S, 1, ...]: every joint step one row)
        with V-trace targets and advantages; the lag of every step trained on."""
        tc, max_lag = self.tc, self.cfg.swarm.max_lag
        rows: dict[str, list[torch.Tensor]] = {}
        lags = []
        for e in batch:
            s = e.steps
            pi_logp, value = self._forward(s)
            lag = self._lag(e, version)
            target, adv = vtrace(
                value, e.credit, pi_logp - e.mu_logp, e.terminated, tc.gamma, tc.gae_lambda
            )
            active = torch.zeros(len(e), dtype=torch.bool)
            active[: e.trained] = True
            if not e.seeded:
                active &= torch.from_numpy(lag <= max_lag)
                lags.append(lag[active.numpy()])
            part = {
                "flat": s.obs,
                "mask": s.mask,
                "leader": s.leader,
                "action": s.action,
                "logp": e.mu_logp,
                "use": e.known,
                "active": active,
                "target": target,
                "adv": adv,
                **{f"snap_{k}": v for k, v in s.snap.items()},
            }
            if s.vfeat is not None:
                part["vfeat"] = s.vfeat
            for k, v in part.items():
                rows.setdefault(k, []).append(v)
        data = {k: torch.cat(v) for k, v in rows.items()}
        live = data["active"][:, None].expand_as(data["adv"])
        algo = self.algo
        if live.any():  # (an empty update would make the running statistics NaN)
            algo.ret_norm.update(data["target"][live])
        mean, std = algo.ret_norm.stats()
        data["ret"] = (data.pop("target") - mean) / std
        chosen = live & data["use"]
        adv = data["adv"]
        if chosen.any():
            spread = adv[chosen].std() if chosen.sum() > 1 else torch.ones(())
            data["adv"] = (adv - adv[chosen].mean()) / spread.clamp(min=1e-6)
        out = {k: v[:, None] for k, v in data.items()}  # [S, 1, ...]: _optimise's [T, B]
        return out, np.concatenate(lags) if lags else np.zeros(0, np.int64)


def vtrace(
    value: torch.Tensor,
    reward: torch.Tensor,
    log_ratio: torch.Tensor,
    terminated: bool,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(V-trace value targets ``v_t``, policy advantages ``r_t + gamma v_{t+1} - V_t``), both
    ``[T, N]``, of one episode's values ``V [T, N]``, rewards and ``log pi/mu``; rho-bar = c-bar
    = 1, ``c_t = lam min(1, pi/mu)``. A cut episode (``terminated`` false) bootstraps from its
    last step's value, whose own targets are then that value (it has no transition)."""
    T = value.shape[0]
    ratio = torch.exp(log_ratio.clamp(max=20.0)).clamp(max=1.0)
    rho, c = ratio, lam * ratio
    target = torch.empty_like(value)
    adv = torch.empty_like(value)
    last = T if terminated else T - 1
    boot = torch.zeros_like(value[0]) if terminated else value[T - 1]
    if not terminated:
        target[T - 1], adv[T - 1] = boot, torch.zeros_like(boot)
    next_v, next_target, acc = boot, boot, torch.zeros_like(boot)
    for t in range(last - 1, -1, -1):
        delta = rho[t] * (reward[t] + gamma * next_v - value[t])
        acc = delta + gamma * c[t] * acc
        target[t] = value[t] + acc
        adv[t] = reward[t] + gamma * next_target - value[t]
        next_v, next_target = value[t], target[t]
    return target, adv
