"""The paired evaluation of a policy learnt from recordings: beside the recordings' behaviours.

Every policy runs on the same held-out episodes: the learnt actor, the behaviour of each
recording (``hamrl.behaviour``: a rule by name or an actor's weights, with its ``epsilon``
exploration, checked against the recorded sha256; drawn from the actor's softmax where the UAVs
sampled), NNTM and random. The log's behaviour reward
is the episode-weighted mean over the recordings (a log made by several policies is their
mixture); the normalised score is ``100 (R - R_random) / (R_behaviour - R_random)``.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from configs.run import RunConfig
from replay.episodes import Dataset


class EpsilonPolicy:
    """A batched simulator policy with ``epsilon``-uniform exploration over its actions, as the
    swarm's UAVs explore (``agents.behaviour.EpsilonGreedy``)."""

    def __init__(self, policy: Callable[[Any, Any], np.ndarray], epsilon: float, seed: int) -> None:
        self.policy, self.epsilon = policy, epsilon
        self.rng = np.random.default_rng(seed)

    def __call__(self, env: Any, obs: Any) -> np.ndarray:
        actions = np.asarray(self.policy(env, obs))
        if self.epsilon <= 0:
            return actions
        mask = obs.action_mask  # [B, N, N+1]
        draw = self.rng.random(actions.shape) < self.epsilon
        # a uniform legal action: the argmax of random keys over the legal ones
        keys = np.where(mask, self.rng.random(mask.shape), -1.0)
        return np.where(draw, keys.argmax(-1), actions)


class SamplingPolicy:
    """A hybrid actor's batched policy drawing each agent's action from the softmax of its
    logits, as a sampling swarm's UAVs do (``swarm.behaviour = sample``)."""

    def __init__(self, policy: Any, seed: int) -> None:
        self.policy = policy  # a NumpyPolicy of a NumpyActor
        self.rng = np.random.default_rng(seed)

    def __call__(self, env: Any, obs: Any) -> np.ndarray:
        logits = np.asarray(self.policy.actor.logits(*self.policy.inputs(env, obs)), np.float64)
        gumbel = -np.log(-np.log(self.rng.random(logits.shape)))  # argmax: a softmax draw
        return np.where(obs.action_mask, logits + gumbel, -np.inf).argmax(-1)


def behaviour_policy(
    meta: dict[str, str], cfg: RunConfig, seed: int
) -> tuple[str, Callable[[Any, Any], np.ndarray] | None, str]:
    """(label, policy or None, why none) of one recording's ``hamrl.behaviour``."""
    from learner.runtime.actor import NumpyActor
    from learner.runtime.policy import NumpyPolicy, load_actor
    from sim.policies import POLICIES, RESEARCH_POLICIES, make_policy

    name = meta.get("policy", "")
    eps = float(meta.get("epsilon", "0") or 0)
    tail = f" eps={eps:g}" if eps else ""
    if not name:
        return "unknown", None, "the recording names no behaviour (hamrl.behaviour)"
    if name == "actor":
        weights = meta.get("weights", "")
        path = Path(weights)
        label = f"{path.parent.name if path.name == 'actor.npz' else path.name}{tail}"
        if not path.is_file():
            return label, None, f"the behaviour's weights {weights!r} are not on this machine"
        if meta.get("sha256") and hashlib.sha256(path.read_bytes()).hexdigest() != meta["sha256"]:
            return label, None, f"{weights!r} is not the file the recording was made with"
        actor = load_actor(path)
        policy: Callable[[Any, Any], np.ndarray] = NumpyPolicy(actor, cfg.budget)
        if meta.get("behaviour") == "sample" and isinstance(actor, NumpyActor):
            label, policy = f"{label} sampled", SamplingPolicy(policy, seed)
    elif name in POLICIES or name in RESEARCH_POLICIES:
        label, policy = f"{name}{tail}", make_policy(name, seed)
    else:
        return name, None, f"the behaviour {name!r} is no simulator policy"
    return label, (EpsilonPolicy(policy, eps, seed) if eps else policy), ""


def paired_table(
    learnt: Callable[[Any, Any], np.ndarray], data: Dataset, cfg: RunConfig
) -> dict[str, Any]:
    """The paired evaluation on ``offline.test_episodes`` from ``offline.test_seed``."""
    from sim.evaluate import run_episodes
    from sim.policies import make_policy

    oc = cfg.offline
    n, seed = oc.test_episodes, oc.test_seed
    per_file = np.bincount([e.file for e in data.episodes], minlength=len(data.files))
    runs: dict[str, np.ndarray] = {}
    completion: dict[str, float] = {}

    def run(label: str, policy: Callable[[Any, Any], np.ndarray]) -> None:
        df = run_episodes(cfg.env, cfg.risk, policy, n, seed)
        runs[label] = df["reward"].to_numpy()
        completion[label] = float(df["completion_rate"].mean())

    run("learnt", learnt)
    behaviours: list[dict[str, Any]] = []
    for meta, count in zip(data.behaviour, per_file, strict=True):
        label, policy, why = behaviour_policy(meta, cfg, seed)
        if policy is not None and label not in runs:
            run(label, policy)
        behaviours.append({"label": label, "episodes_in_log": int(count), "missing": why})
    for ref in ("nntm", "random"):
        run(ref, make_policy(ref, seed))
    known = [(b["label"], b["episodes_in_log"]) for b in behaviours if b["label"] in runs]
    table = {
        k: {"reward": float(v.mean()), "completion_rate": completion[k]} for k, v in runs.items()
    }
    out: dict[str, Any] = {"seeds": f"{seed}..{seed + n - 1}", "table": table, "logs": behaviours}
    if known and sum(c for _, c in known) > 0:
        weights = np.array([c for _, c in known], float)
        mix = sum(w * runs[k] for (k, _), w in zip(known, weights / weights.sum(), strict=True))
        out["behaviour_reward"] = float(np.mean(mix))
        out["best_behaviour"] = max((k for k, _ in known), key=lambda k: runs[k].mean())
        diff = runs["learnt"] - mix
        out["learnt_minus_behaviour"] = _interval(diff)
        out["ratio_to_behaviour"] = _ratio(runs["learnt"].mean(), float(np.mean(mix)))
        out["score"] = normalised_score(
            float(runs["learnt"].mean()), float(np.mean(mix)), float(runs["random"].mean())
        )
    out["ratio_to_nntm"] = _ratio(runs["learnt"].mean(), runs["nntm"].mean())
    return out


def normalised_score(reward: float, behaviour: float, random: float) -> float:
    """``100 (R - R_random) / (R_behaviour - R_random)``: 100 = the behaviour, 0 = random."""
    span = behaviour - random
    return float(100.0 * (reward - random) / span) if abs(span) > 1e-9 else math.nan


def _ratio(a: float, b: float) -> float:
    return float(a / b) if abs(b) > 1e-9 else math.nan


def _interval(diff: np.ndarray) -> dict[str, float]:
    """Mean of paired differences with its 95% interval (t quantile)."""
    from sim.evaluate import t975

    n = len(diff)
    half = t975(n) * float(diff.std(ddof=1)) / math.sqrt(n) if n > 1 else math.nan
    m = float(diff.mean())
    return {"mean": m, "low": m - half, "high": m + half, "won": int((diff > 0).sum()), "n": n}


def label_rows(result: dict[str, Any]) -> Sequence[str]:
    """The evaluation as text lines (what ``hamrl replay train`` prints without --json)."""
    ev = result["evaluation"]
    lines = [f"paired on {ev['seeds']}:"]
    for k, v in ev["table"].items():
        lines.append(f"  {k:<24} {v['reward']:9.1f}  completion {v['completion_rate']:.3f}")
    if "score" in ev:
        d = ev["learnt_minus_behaviour"]
        lines.append(
            f"  learnt - behaviour {d['mean']:+.1f} ({d['low']:+.1f} .. {d['high']:+.1f}),"
            f" {ev['ratio_to_behaviour']:.3f}x, normalised score {ev['score']:.1f};"
            f" {ev['ratio_to_nntm']:.3f}x NNTM"
        )
    for b in ev["logs"]:
        if b["missing"]:
            lines.append(f"  behaviour {b['label']} not evaluated: {b['missing']}")
        elif b["label"].endswith(" sampled"):
            lines.append(
                f"  behaviour {b['label']}: the recorded weights, drawn from as the UAVs drew"
                " (a swarm learning while it recorded moved on from them)"
            )
    return lines
