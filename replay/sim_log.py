"""A recording without a bus: simulated episodes written as the world writes its step records.

What ``replay.dataset`` and the offline trainer read, made straight from the simulator (the
offline benchmark, and logs for the tests of everything that reads recordings).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bus import codec, keys, messages
from configs.run import RunConfig
from replay.process import run_metadata
from replay.sink import McapSink
from sim.env import BatchEnv


def write_sim_log(
    path: str | Path,
    cfg: RunConfig,
    *,
    episodes: int = 2,
    seed: int = 0,
    policy: str = "random",
) -> int:
    """A recording as the world writes it: one ``step`` record per step of ``episodes`` episodes.

    Episode e is simulated alone with seed ``seed + e``; ``policy`` is random (uniform over
    legal actions), standby, or a simulator policy by name (``sim.policies``: a rule, taken
    with the behaviour's log-probability 0, or -log #legal for random). Returns the number of
    step records written.
    """
    from sim.policies import POLICIES, make_policy
    from sim.policies.research import RESEARCH_POLICIES

    rng = np.random.default_rng(seed)
    run = cfg.bus.run
    named = policy in POLICIES or (policy in RESEARCH_POLICIES and policy != "standby")
    rule = make_policy(policy, seed) if named and policy != "random" else None
    behaviour = {"policy": policy if policy != "standby" else "standby"}
    sink = McapSink(path, cfg.record, run_metadata(cfg, behaviour))
    written = 0
    n_groups, d_msg = cfg.env.n_groups, cfg.budget.d_msg
    for e in range(episodes):
        env = BatchEnv(cfg.env, cfg.risk, batch=1)
        obs = env.reset(seed + e)
        done = False
        while not done:
            mask = obs.action_mask[0]
            logp = np.zeros(env.N, np.float32)
            if rule is not None:
                action = np.asarray(rule(env, obs))[0]
            elif policy == "random":
                action = np.argmax(rng.random(mask.shape) * mask, axis=1)
                logp = -np.log(mask.sum(-1)).astype(np.float32)
            else:
                action = np.zeros(env.N, dtype=np.int64)
            flat = obs.flat[0].astype(np.float32)
            t = int(env.state.t[0]) if env.state is not None else 0
            obs, reward, dones, info = env.step(action[None])
            done = bool(dones[0])
            metrics = {k: float(v[0]) for k, v in info["final"].items()} if done else {}
            msg = messages.Step(
                run=run, episode=e, seed=seed + e, t=t, obs=flat, mask=mask.copy(),
                action=action.astype(np.int64), reward=float(reward[0]), done=done,
                msg=np.zeros((n_groups, d_msg), np.float32),
                msg_age=np.full(n_groups, -1 if rule is not None else 0, np.int64),
                metrics=metrics, rewards=info["reward_agent"][0].astype(np.float32),
                handoff=info["handoff"][0].astype(np.float32), logp=logp,
                explore=np.zeros(env.N, np.bool_), version=np.zeros(env.N, np.int64),
            )  # fmt: skip
            now = time.time_ns()
            sink.write(
                keys.step(run),
                now,
                now,
                written,
                codec.encode(msg, seq=written, sender="world", ts=now),
            )
            written += 1
    sink.close({"received": str(written), "written": str(written), "dropped": "0"})
    return written
