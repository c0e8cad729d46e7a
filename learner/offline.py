"""Training from recordings alone: ``fit(dataset, cfg)`` and ``hamrl replay train``.

Three methods (``offline.method``), all on the step records as the swarm delivered them (the
group messages as received, with their ages; the bus budget as recorded):

- ``bc``: behaviour cloning, the log-likelihood of every recorded action. The leaders' messages
  that were delivered fresh are recomputed by the actor's own message network, so the messages
  are learnt with the actions they lead to; stale ones are read as recorded.
- ``awbc``: advantage-weighted cloning (AWAC, IQL's policy extraction): a critic ``V(o_i)`` is
  fit on each agent's recorded discounted return of its credit (``train.credit_*``, the
  learners' mix of per-agent rewards and the hand-off credit), and each action is cloned with
  weight ``min(exp(A / (beta std A)), max_weight)``, ``A = G - V``. Robust where the log mixes
  good and bad behaviour (exploration draws, several policies): it keeps to the logged actions,
  so it never queries the value of an action the log does not hold, and it filters the bad
  ones out by their returns. Needs the per-agent rewards (schema 2).
- ``maddpg``: the hybrids' off-policy actor-critic update on the logged joint actions, kept for
  comparison (it coordinates poorly from fixed data).

Every ``offline.select_every`` epochs the actor is evaluated on the validation seeds and the
best one is kept. The result is a model folder (``actor.npz``, ``config.toml``, ``train.json``)
that ``hamrl eval --checkpoint`` and ``hamrl launch --checkpoint`` take, and its evaluation on
held-out seeds, paired (every policy on the same episodes): the learnt policy, the behaviour of
each recording (read from its ``hamrl.behaviour`` metadata), NNTM and random, with the score
``100 (R - R_random) / (R_behaviour - R_random)``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from bus import messages
from configs.errors import ConfigError
from configs.run import RunConfig
from configs.schema import dump_toml
from configs.train import HYBRID_ALGOS
from learner.policy_ops import credit_mix, group_mean_matrix
from replay.episodes import Dataset, Episode
from sim.obs import OwnField

OFFLINE_ALGOS = HYBRID_ALGOS  # the hybrids (HAMRL, HAMA, the ablations): one actor class
ACTOR_FILE, CONFIG_FILE, TRAIN_FILE = "actor.npz", "config.toml", "train.json"


def leaders_from_obs(flat: np.ndarray, queue_obs: int, group_of: np.ndarray, M: int) -> np.ndarray:
    """[B, M] leader of each group from the is_leader column of observations [B, N, D]."""
    is_leader = flat[..., queue_obs + OwnField.IS_LEADER] > 0.5  # [B, N]
    B, N = is_leader.shape
    leader = np.full((B, M), -1, np.int16)
    b, i = np.nonzero(is_leader)
    leader[b, group_of[i]] = i
    return leader


def _msg_fields(msg: np.ndarray, age: np.ndarray, d: int, bits: int, prefix: str) -> dict:
    B, M = age.shape
    held = np.zeros((B, M, d), np.float32)
    if msg.size:
        width = min(d, msg.shape[-1])
        held[..., :width] = msg[..., :width]
    a = age.astype(np.float32)
    return {
        f"{prefix}held": held,
        f"{prefix}avail": a >= 0,
        f"{prefix}age": np.maximum(a, 0),
        f"{prefix}delivered": a == 0,
        f"{prefix}bits": np.full((B, M), bits, np.int8),
    }


def transition_rows(algo: Any, t: Any) -> dict[str, np.ndarray]:
    """Replay rows ``[B, ...]`` of ``learner.hamrl.HybridAC`` from transitions ``t`` (arrays with
    the fields of ``replay.dataset.Transitions``): the MADDPG-style update and the online
    learner's ``log`` mode."""
    M, q = algo.M, algo.layout.queue_obs
    group_of, d, bits = algo.env.group_of, algo.spec.msg_dim, algo.budget.bits
    return {
        "obs": t.obs,
        "mask": t.mask,
        "leader": leaders_from_obs(t.obs, q, group_of, M),
        "action": t.action.astype(np.int16),
        "reward": np.asarray(t.reward, np.float32),
        "done": np.asarray(t.done, np.float32),
        "next_obs": t.next_obs,
        "next_mask": t.next_mask,
        "next_leader": leaders_from_obs(t.next_obs, q, group_of, M),
        **_msg_fields(t.msg, t.msg_age, d, bits, "msg_"),
        **_msg_fields(t.next_msg, t.next_msg_age, d, bits, "next_msg_"),
    }


# --------------------------------------------------------------------------------- the steps
@dataclasses.dataclass
class Steps:
    """All recorded joint steps as the actor's training inputs (S steps x N agents)."""

    obs: torch.Tensor  # [S, N, D]
    mask: torch.Tensor  # [S, N, N+1]
    action: torch.Tensor  # [S, N]
    leader: torch.Tensor  # [S, M]
    snap: dict[str, torch.Tensor]  # the message state before each step's sends
    vfeat: torch.Tensor | None  # [S, N, N+1] the actions' values, for actors that read them
    choice: torch.Tensor  # [S, N] bool: a decision to clone (> 1 legal action, a known choice)
    weight: torch.Tensor  # [S, N] the cloning weight (1 for bc)

    def __len__(self) -> int:
        return int(self.obs.shape[0])


def message_state(msg: np.ndarray, age: np.ndarray, d: int, bits: int) -> dict[str, np.ndarray]:
    """The message state before a step's sends (``HybridBase.messages``' ``snap``) from the
    messages as delivered at the step: fresh ones (age 0) are the leaders' own, recomputed;
    stale ones are held at age - 1 (one more step passes)."""
    fields = _msg_fields(msg, age, d, bits, "")
    fields["age"] = np.maximum(age.astype(np.float32) - 1.0, 0.0)
    return fields


def build_steps(algo: Any, episodes: list[Episode], cfg: RunConfig) -> Steps:
    """The training inputs of ``episodes`` for the hybrid learner ``algo`` (its layout, message
    width and value inputs)."""
    obs = np.concatenate([e.obs for e in episodes])
    mask = np.concatenate([e.mask for e in episodes])
    version = np.concatenate([e.version for e in episodes])
    msg = np.concatenate([e.msg for e in episodes])
    # a behaviour that sent no messages (a rule): the learnt actor's leaders send its own,
    # fresh every step, as they will when it runs; recorded deliveries are kept as they were
    age = np.concatenate(
        [np.zeros_like(e.msg_age) if (e.msg_age < 0).all() else e.msg_age for e in episodes]
    )
    leader = leaders_from_obs(obs, algo.layout.queue_obs, algo.env.group_of, algo.M)
    snap = message_state(msg, age, algo.spec.msg_dim, algo.budget.bits)
    known = version != messages.NOT_RECORDED
    if not known.any():  # a schema-1 log: every recorded action counts as the behaviour's
        known[:] = True
    choice = (mask.sum(-1) > 1) & known
    vfeat = _value_inputs(algo, cfg, obs, mask, snap) if algo.spec.value_features else None
    return Steps(
        obs=torch.from_numpy(obs),
        mask=torch.from_numpy(mask),
        action=torch.from_numpy(np.concatenate([e.action for e in episodes])),
        leader=torch.from_numpy(leader.astype(np.int64)),
        snap={k: torch.from_numpy(v) for k, v in snap.items()},
        vfeat=None if vfeat is None else torch.from_numpy(vfeat.astype(np.float32)),
        choice=torch.from_numpy(choice),
        weight=torch.ones(choice.shape),
    )


def _value_inputs(
    algo: Any, cfg: RunConfig, obs: np.ndarray, mask: np.ndarray, snap: dict[str, np.ndarray]
) -> np.ndarray:
    """[S, N, N+1] the actions' values each UAV computed from its row (and, reading the
    reports, from the messages as received), as ``agents.actor_adapter`` does."""
    from sim.values.local_values import LocalValues

    spec = algo.spec
    if not spec.value_local:
        raise ConfigError(
            "an actor reading the dp_sends_all rule's values (train.value_source = rule) cannot"
            " learn from a recording: its values need the simulator's state"
        )
    values = LocalValues(
        cfg.env, cfg.risk, clip=spec.value_clip,
        neutral=spec.value_neutral, reports=spec.value_reports,
    )  # fmt: skip
    S, N = obs.shape[:2]
    ids = np.broadcast_to(np.arange(N), (S, N))
    if not spec.value_reports:
        return values.rows(obs, ids, mask)
    held = snap["held"]  # what each agent held after the step's deliveries: the messages read
    avail = snap["avail"] | snap["delivered"]
    msgs = np.broadcast_to(held[:, None], (S, N, *held.shape[1:]))
    avail_rows = np.broadcast_to(avail[:, None], (S, N, avail.shape[-1]))
    return values.rows(obs, ids, mask, msgs=msgs, avail=avail_rows)


# ------------------------------------------------------------------------------ awbc weights
class Critic(nn.Module):
    """``V(o_i)``: an agent's expected return of its credit from its own observation row."""

    def __init__(self, dim: int, hidden: int = 128) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, 1),
        )  # fmt: skip

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1)


def returns(episodes: list[Episode], cfg: RunConfig, group_of: np.ndarray) -> np.ndarray:
    """[S, N] each agent's discounted return (``train.gamma``) of its credit (``credit_mix`` of
    its own reward plus ``credit_handoff`` of the hand-off credit), NaN on steps of an episode
    the recording cut (no return to learn from)."""
    tc = cfg.train
    mean = group_mean_matrix(group_of)
    out = []
    for e in episodes:
        r = e.rewards + tc.credit_handoff * e.handoff
        credit = credit_mix(torch.from_numpy(r), mean, tc).numpy()
        g = np.zeros_like(credit)
        acc = np.zeros(credit.shape[1], np.float32)
        for t in range(len(e) - 1, -1, -1):
            acc = credit[t] + tc.gamma * acc
            g[t] = acc
        out.append(g if e.terminated else np.full_like(g, np.nan))
    return np.concatenate(out)


def advantage_weights(
    steps: Steps, g: np.ndarray, cfg: RunConfig, progress: bool = False
) -> dict[str, float]:
    """Fit the critic on the returns ``g`` and set ``steps.weight`` to the clipped
    exponentiated advantages (0 where there is no return); figures of the fit."""
    oc = cfg.offline
    torch.manual_seed(cfg.train.seed)
    S, N, D = steps.obs.shape
    have = torch.from_numpy(~np.isnan(g))
    target = torch.from_numpy(np.nan_to_num(g))
    mu, sd = float(target[have].mean()), float(target[have].std().clamp(min=1e-6))
    x, y = steps.obs.reshape(-1, D), ((target - mu) / sd).reshape(-1)
    rows = torch.nonzero(have.reshape(-1)).squeeze(-1)
    critic = Critic(D)
    opt = torch.optim.Adam(critic.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(cfg.train.seed)
    for _ in _bar(range(oc.critic_epochs), progress, "critic"):
        for idx in rows[torch.randperm(len(rows), generator=gen)].split(4096):
            loss = nn.functional.mse_loss(critic(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        v = critic(x).reshape(S, N) * sd + mu
    adv = torch.where(have, target - v, torch.zeros(()))
    use = have & steps.choice
    scale = float(adv[use].std().clamp(min=1e-6)) if use.any() else 1.0
    w = torch.exp(adv / (oc.beta * scale)).clamp(max=oc.max_weight)
    w = torch.where(use, w, torch.zeros(()))
    steps.weight = w / w[use].mean().clamp(min=1e-12) if use.any() else w
    resid = (target - v)[have]
    return {
        "critic_r2": float(1 - resid.var() / target[have].var().clamp(min=1e-12)),
        "advantage_std": scale,
        "weight_max": float(steps.weight.max()),
        "clipped": float((w[use] >= oc.max_weight).float().mean()) if use.any() else 0.0,
        "no_return": int((~have & steps.choice).sum()),
    }


def _bar(it: Any, progress: bool, desc: str) -> Any:
    if not progress:
        return it
    from tqdm import tqdm

    return tqdm(it, desc=desc, leave=False)


# ------------------------------------------------------------------------------ the training
def offline_config(data: Dataset, overrides: list[str] | tuple[str, ...] = ()) -> RunConfig:
    """The recording's own config (its ``hamrl.config``) with ``--set`` overrides."""
    from configs.run import config_from_data

    if data.config is None:
        raise ConfigError(
            "the recording carries no hamrl.config metadata: pass its config with --config"
        )
    # how to learn is this command's choice, not the recording's: its offline section is dropped
    recorded = {k: v for k, v in data.config.items() if k != "offline"}
    return config_from_data(recorded, overrides)


def clone(
    algo: Any,
    steps: Steps,
    cfg: RunConfig,
    select: Callable[[], float],
    progress: bool = False,
) -> dict[str, Any]:
    """Weighted cloning of ``steps`` into ``algo.actor``: Adam on ``-sum w log pi(a)`` over the
    decisions, ``offline.epochs`` passes; every ``select_every`` epochs ``select()`` (the
    validation reward) and the best actor kept (loaded back at the end)."""
    from learner.hamrl import split_obs

    oc = cfg.offline
    actor = algo.actor
    opt = torch.optim.Adam(actor.parameters(), lr=oc.lr)
    gen = torch.Generator().manual_seed(cfg.train.seed)
    best = (-math.inf, 0, {k: v.clone() for k, v in actor.state_dict().items()})
    history, updates = [], 0
    epochs = _bar(range(1, oc.epochs + 1), progress, f"{cfg.offline.method} epochs")
    for epoch in epochs:
        total = 0.0
        for idx in torch.randperm(len(steps), generator=gen).split(oc.batch_steps):
            parts = split_obs(algo.layout, steps.obs[idx])
            snap = {k: v[idx] for k, v in steps.snap.items()}
            vfeat = None if steps.vfeat is None else steps.vfeat[idx]
            values = None if vfeat is None else (lambda m, a, v=vfeat: v)
            logits, _, _ = algo._logits(actor, parts, steps.leader[idx], snap, steps.mask[idx],
                                        values)  # fmt: skip
            logp = torch.log_softmax(logits, -1).gather(-1, steps.action[idx, :, None])[..., 0]
            w = steps.weight[idx] * steps.choice[idx]
            loss = -(w * logp).sum() / w.sum().clamp(min=1.0)
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(actor.parameters(), 1.0)
            opt.step()
            total += float(loss.detach()) * len(idx)
            updates += 1
        if epoch % oc.select_every == 0 or epoch == oc.epochs:
            reward = select()
            history.append({"epoch": epoch, "loss": total / len(steps), "validation": reward})
            if reward > best[0]:
                best = (reward, epoch, {k: v.clone() for k, v in actor.state_dict().items()})
            if progress and hasattr(epochs, "set_postfix"):
                epochs.set_postfix(loss=f"{total / len(steps):.3f}", val=f"{reward:.1f}")
    actor.load_state_dict(best[2])
    return {"updates": updates, "selected_epoch": best[1], "validation_reward": best[0],
            "history": history}  # fmt: skip


def _maddpg(algo: Any, data: Dataset, cfg: RunConfig, select: Callable[[], float]) -> dict:
    """The hybrids' MADDPG-style update on the logged joint transitions (for comparison)."""
    from replay.dataset import load

    tr = load(data.files)
    algo.buffer.add(transition_rows(algo, tr))
    rounds = max(1, cfg.offline.epochs // cfg.offline.select_every)
    per_round = max(200, len(tr) * max(cfg.train.updates_per_step, 1)) // rounds + 1
    best = (-math.inf, 0, algo.export_actor())
    for r in range(1, rounds + 1):
        algo.run_updates(per_round)
        reward = select()
        if reward > best[0]:
            best = (reward, r, algo.export_actor())
    from learner.checkpoint import actor_state

    algo.actor.load_state_dict(actor_state(best[2]))
    return {"updates": per_round * rounds, "selected_epoch": best[1], "validation_reward": best[0]}


def _exported(algo: Any, decoding: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The actor's arrays with argmax decoding (cloning learns the decoded action itself) and
    the behaviour's rule on full queues."""
    arrays = dict(algo.export_actor())
    arrays["meta.type_first"] = np.asarray(0.0)
    arrays["meta.skip_full"] = decoding.get("meta.skip_full", np.asarray(0))
    return arrays


def fit(
    data: Dataset,
    cfg: RunConfig,
    *,
    init: str | None = None,
    out: str | Path | None = None,
    progress: bool = False,
    command: str = "",
) -> dict[str, Any]:
    """Learn ``cfg.train.algo`` from ``data`` by ``cfg.offline.method``; select on validation
    seeds; write the model folder ``out`` (if given); return the record with its evaluation."""
    from learner.checkpoint import actor_state
    from learner.offline_eval import paired_table
    from learner.runtime.actor import NumpyActor
    from learner.runtime.policy import NumpyPolicy
    from learner.train import make_algorithm
    from sim.evaluate import run_episodes

    start = time.monotonic()
    tc, oc = cfg.train, cfg.offline
    if tc.algo not in OFFLINE_ALGOS:
        raise ConfigError(
            f"train.algo={tc.algo!r} cannot train offline: expected one of"
            f" {', '.join(OFFLINE_ALGOS)}"
        )
    if oc.method == "awbc" and not all(e.per_agent for e in data.episodes if e.terminated):
        raise ConfigError(
            "offline.method = awbc needs the per-agent rewards of schema-2 recordings (this log"
            " has none: record it again, or use --method bc)"
        )
    if oc.method == "maddpg" and tc.value_features:
        raise ConfigError(
            "offline.method = maddpg cannot learn an actor that reads the actions' values"
            " (train.value_features: the PPO trainers only): use --method bc or awbc"
        )
    update = "maddpg" if oc.method == "maddpg" else "ppo"
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(tc, update=update))
    algo: Any = make_algorithm(cfg)
    shape = data.episodes[0].obs.shape[1:]
    if shape != (algo.N, algo.layout.flat_dim):
        raise ConfigError(
            f"the recording's observations are {list(shape)}; this config's actor reads"
            f" [{algo.N}, {algo.layout.flat_dim}] (use the recording's own config)"
        )
    decoding: dict[str, np.ndarray] = {}
    if init:
        with np.load(Path(init) / ACTOR_FILE if Path(init).is_dir() else init) as f:
            arrays = {k: f[k] for k in f.files}
        NumpyActor(arrays)  # a clear error for a damaged or foreign file
        algo.actor.load_state_dict(actor_state(arrays))
        decoding = {k: arrays[k] for k in ("meta.skip_full",) if k in arrays}
    elif data.behaviour and data.behaviour[0].get("weights"):
        w = Path(data.behaviour[0]["weights"])
        if w.is_file():
            with np.load(w) as f:
                decoding = {k: f[k] for k in ("meta.skip_full",) if k in f.files}

    def select() -> float:
        actor = NumpyActor(_exported(algo, decoding))
        df = run_episodes(cfg.env, cfg.risk, NumpyPolicy(actor, cfg.budget),
                          oc.select_episodes, tc.eval_seed)  # fmt: skip
        return float(df["reward"].mean())

    fit_info: dict[str, Any] = {}
    if oc.method == "maddpg":
        result = _maddpg(algo, data, cfg, select)
    else:
        steps = build_steps(algo, data.episodes, cfg)
        if oc.method == "awbc":
            g = returns(data.episodes, cfg, algo.env.group_of)
            fit_info = advantage_weights(steps, g, cfg, progress)
        result = clone(algo, steps, cfg, select, progress)
    arrays = _exported(algo, decoding)
    actor = NumpyActor(arrays)
    evaluation = paired_table(NumpyPolicy(actor, cfg.budget), data, cfg)
    record = {
        "algo": tc.algo,
        "method": oc.method,
        "command": command,
        "logs": [
            {"file": f, "sha256": s, "behaviour": b}
            for f, s, b in zip(data.files, data.sha256, data.behaviour, strict=True)
        ],
        "init": init,
        "steps": {
            "read": data.counts.read,
            "used": data.counts.used,
            "dropped": data.counts.dropped,
            "unaccounted": data.counts.unaccounted,
            "episodes": data.counts.episodes,
            "truncated_episodes": data.counts.truncated,
            "agent_steps_without_behaviour": data.counts.no_behaviour,
        },
        **{k: v for k, v in result.items() if k != "history"},
        "advantage": fit_info or None,
        "wall_s": round(time.monotonic() - start, 1),
        "selected_on": f"{oc.select_episodes} validation episodes from {tc.eval_seed}",
        "evaluation": evaluation,
        "history": result.get("history", []),
    }
    if out is not None:
        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
        payload: dict[str, Any] = dict(arrays)  # savez's keywords are arrays of any dtype
        with open(folder / ACTOR_FILE, "wb") as fh:
            np.savez(fh, **payload)
        (folder / CONFIG_FILE).write_text(dump_toml(cfg), encoding="utf-8")
        text = json.dumps(record, indent=2, default=float, allow_nan=True)
        (folder / TRAIN_FILE).write_text(text + "\n", encoding="utf-8")
        record["out"] = str(folder)
    return record
