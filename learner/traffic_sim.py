"""Swarm traffic without a bus: an episode as the world records it, the actor's actions sampled.

``sampled_steps`` plays one episode with a numpy actor whose agents draw their actions from its
softmax, as the swarm's UAVs do while the learner learns from the traffic
(``swarm.behaviour = sample``), and returns the ``step`` records the world would publish: the
observations, actions, the behaviour's log-probabilities and weights version, rewards per agent,
hand-off credit, and the group messages as delivered with their ages. The tests of the traffic
learner and ``bench/online_traffic.py`` (the traffic mode in-process) read them.
"""

from __future__ import annotations

import numpy as np

from bus import messages
from configs.run import RunConfig
from learner.runtime.actor import NumpyActor
from learner.runtime.policy import NumpyPolicy
from sim.env import BatchEnv


def sample_actions(logits: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(actions [...], their log-probabilities) drawn from ``softmax(logits [..., A])``."""
    z = np.asarray(logits, np.float64)
    z = z - z.max(-1, keepdims=True)
    p = np.exp(z)
    p /= p.sum(-1, keepdims=True)
    u = rng.random(p.shape[:-1])[..., None]
    action = np.minimum((p.cumsum(-1) <= u).sum(-1), p.shape[-1] - 1)
    logp = np.log(np.take_along_axis(p, action[..., None], -1)[..., 0])
    return action, logp.astype(np.float32)


def sampled_steps(
    cfg: RunConfig,
    arrays: dict[str, np.ndarray],
    seed: int,
    rng: np.random.Generator,
    *,
    version: int = 0,
    episode: int | None = None,
) -> list[messages.Step]:
    """The step records of one episode (seed ``seed``) of the actor ``arrays`` sampling its
    actions; ``version``: the weights version each act says it came from."""
    actor = NumpyActor(arrays)
    policy = NumpyPolicy(actor, cfg.budget)
    env = BatchEnv(cfg.env, cfg.risk, batch=1)
    obs = env.reset(np.array([seed]))
    steps: list[messages.Step] = []
    while True:
        inputs = policy.inputs(env, obs)  # advances the message channel one step
        action, logp = sample_actions(actor.logits(*inputs)[0], rng)
        msgs, avail, ages = inputs[2][0, 0], inputs[3][0, 0], inputs[4][0, 0]
        flat, mask, t = obs.flat[0], obs.action_mask[0], len(steps)
        obs, reward, done, info = env.step(action[None])
        steps.append(
            messages.Step(
                run=cfg.bus.run,
                episode=seed if episode is None else episode,
                seed=seed,
                t=t,
                obs=flat,
                mask=mask,
                action=action,
                reward=float(reward[0]),
                done=bool(done[0]),
                msg=np.asarray(msgs, np.float32),
                msg_age=np.where(avail, ages, -1).astype(np.int64),
                metrics={},
                rewards=info["reward_agent"][0].astype(np.float32),
                handoff=info["handoff"][0].astype(np.float32),
                logp=logp,
                explore=np.zeros(env.N, np.bool_),
                version=np.full(env.N, version, np.int64),
            )
        )
        if done[0]:
            return steps
