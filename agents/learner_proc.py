"""The learner process: trains online beside the swarm and promotes weights that are no worse.

Two ways to learn (``swarm.online``):
- ``simulator`` (default, with ``train.update = "ppo"``): after every swarm episode (a ``step``
  record with ``done``) the learner runs ``swarm.online_iters`` PPO iterations on simulator
  episodes seeded with that swarm episode's seed (``train.n_envs`` of them: the seed and its
  neighbours), continuing from the UAVs' actor;
- ``log``: consecutive step records become joint transitions (with the group messages and ages
  as delivered) in an off-policy replay buffer, ``train.updates_per_step`` MADDPG-style updates
  per transition once ``train.warmup_steps`` agent-steps are in.

Either way new weights reach the UAVs only through the **gate**: every ``swarm.weights_every``
updates the candidate actor and the UAVs' current one are evaluated on the same
``swarm.gate_episodes`` validation episodes (seeds ``train.eval_seed ..``, paired); the candidate
is promoted (signed, versioned, published) when its mean reward is no lower, otherwise it is
rejected and the learner goes back to the current weights. Promotions and rejections are counted
in the log, TensorBoard and ``<out>/learner.json`` (read into the run's ``summary.json``). The
learner checkpoints to ``<out>/learner.pt`` so that a restarted learner resumes where it stopped.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from bus import keys, messages
from bus.node import Node
from configs.errors import ConfigError
from configs.run import RunConfig
from learner.checkpoint import actor_state
from learner.offline import OFFLINE_ALGOS

log = logging.getLogger(__name__)

# online learning is learning from logged transitions, as it happens
ONLINE_ALGOS = OFFLINE_ALGOS
CHECKPOINT = "learner.pt"
STATS = "learner.json"


class OnlineLearner:
    """Transitions from step records into an off-policy algorithm."""

    def __init__(self, cfg: RunConfig, out: Path, init: Path | None = None) -> None:
        if cfg.train.algo not in ONLINE_ALGOS:
            raise ConfigError(
                f"train.algo={cfg.train.algo!r} cannot learn online in the swarm: "
                f"expected one of {', '.join(ONLINE_ALGOS)}"
            )
        from configs.run import replace
        from learner.train import make_algorithm

        self.simulator = cfg.swarm.online == "simulator" and cfg.train.update == "ppo"
        if not self.simulator:  # learning from logged transitions is off-policy (MADDPG-style)
            cfg = replace(cfg, train={"update": "maddpg"})
        self.cfg = cfg
        algo: Any = make_algorithm(cfg)
        self.algo = algo
        self.out = out
        self.path = out / CHECKPOINT
        self.updates = 0
        self.transitions = 0
        self.version = 0
        self.promotions = self.rejections = 0
        self.last_gate: dict[str, float] = {}
        self.current: dict[str, np.ndarray] = algo.export_actor()  # what the UAVs run
        self.prev: messages.Step | None = None
        from learner.tensorboard import TB_DIR, OnlineBoard

        self.board = OnlineBoard(out / TB_DIR / "learner")  # beside the run's metrics.csv
        if self.path.exists():
            self.resume()
        elif init is not None:
            self.start_from(init)

    def start_from(self, init: Path) -> None:
        """Begin from a shipped actor (``actor.npz``) or a training run's checkpoint.pt."""
        from learner.checkpoint import load_checkpoint

        if init.suffix == ".npz":
            from learner.runtime.actor import NumpyActor

            arrays = dict(np.load(init))
            NumpyActor(arrays)  # a clear error for a damaged or foreign file
            self.load_actor(arrays)
            self.current = self.algo.export_actor()
            log.info("learner starts from the actor %s", init)
            return
        payload = load_checkpoint(init)
        if payload["algo"] != self.cfg.train.algo:
            raise ConfigError(
                f"{init} holds algo={payload['algo']!r}; this learner trains "
                f"train.algo={self.cfg.train.algo!r}"
            )
        state = payload["state"]
        if "critic" in state:
            self.algo.load_state_dict(state)
        else:  # an on-policy (PPO) run: its actor, with a fresh critic and buffer
            self.algo.actor.load_state_dict(state["actor"])
            if hasattr(self.algo, "target_actor"):
                self.algo.target_actor.load_state_dict(state["actor"])
        self.current = self.algo.export_actor()
        log.info("learner starts from %s", init)

    def load_actor(self, arrays: dict[str, np.ndarray]) -> None:
        """Put exported actor arrays into the algorithm's actor (and its target, if any)."""
        state = actor_state(arrays)
        self.algo.actor.load_state_dict(state)
        if hasattr(self.algo, "target_actor"):
            self.algo.target_actor.load_state_dict(state)

    # ----------------------------------------------------------------------------- the gate
    def gate(self) -> bool:
        """Evaluate the candidate against the current weights (paired seeds); promote or reject.

        Returns whether the candidate was promoted (then ``current`` is the candidate)."""
        from learner.runtime.actor import NumpyActor
        from learner.runtime.policy import NumpyPolicy
        from sim.evaluate import run_episodes

        candidate = self.algo.export_actor()
        n = self.cfg.swarm.gate_episodes
        if n == 0:
            self.current, self.promotions = candidate, self.promotions + 1
            return True
        env, risk, seed = self.cfg.env, self.cfg.risk, self.cfg.train.eval_seed

        def score(arrays: dict[str, np.ndarray]) -> float:
            policy = NumpyPolicy(NumpyActor(arrays), self.cfg.budget)
            return float(run_episodes(env, risk, policy, n, seed)["reward"].mean())

        new, old = score(candidate), score(self.current)
        self.last_gate = {"candidate_reward": new, "current_reward": old}
        if new >= old:
            self.current, self.promotions = candidate, self.promotions + 1
            log.info("gate: promoted (validation reward %.2f >= %.2f)", new, old)
            return True
        self.rejections += 1
        self.load_actor(self.current)  # back to what the UAVs run: no drift from a bad step
        log.info("gate: rejected (validation reward %.2f < %.2f)", new, old)
        return False

    def stats(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "updates": self.updates,
            "transitions": self.transitions,
            "promotions": self.promotions,
            "rejections": self.rejections,
            "mode": "simulator" if self.simulator else "log",
            **self.last_gate,
        }

    def write_stats(self) -> None:
        (self.out / STATS).write_text(json.dumps(self.stats()) + "\n", encoding="utf-8")

    def resume(self) -> None:
        from learner.checkpoint import load_checkpoint

        payload = load_checkpoint(self.path)
        self.algo.load_state_dict(payload["state"])
        extra = payload["extra"]
        self.updates, self.transitions = int(extra["updates"]), int(extra["transitions"])
        self.version = int(extra["version"])
        self.promotions = int(extra.get("promotions", 0))
        self.rejections = int(extra.get("rejections", 0))
        self.current = self.algo.export_actor()
        log.info(
            "learner resumed from %s: %d updates, version %d", self.path, self.updates, self.version
        )

    def checkpoint(self) -> None:
        from learner.checkpoint import save_checkpoint

        save_checkpoint(
            self.path,
            self.algo,
            self.cfg,
            {
                "updates": self.updates,
                "transitions": self.transitions,
                "version": self.version,
                "promotions": self.promotions,
                "rejections": self.rejections,
            },
        )

    def add(self, step: messages.Step) -> int:
        """Add the transition that ``step`` completes; return the number added (0 or 1 or 2).

        In the simulator mode nothing is buffered: a finished episode's seed is what counts."""
        if self.simulator:
            self.transitions += 1
            return 0
        added = 0
        prev = self.prev
        follows = prev is not None and prev.episode == step.episode and prev.t + 1 == step.t
        if follows and prev is not None and not prev.done:
            self._push(prev, step)
            added += 1
        if step.done:
            self._push(step, step)
            added += 1
        self.prev = step
        return added

    def _push(self, cur: messages.Step, nxt: messages.Step) -> None:
        """One joint transition: ``cur``'s step, followed by ``nxt`` (``cur`` itself when done)."""
        from learner.offline import transition_rows

        pair = SimpleNamespace(
            obs=cur.obs[None],
            mask=cur.mask[None],
            action=cur.action[None],
            reward=np.array([cur.reward]),
            done=np.array([cur.done]),
            next_obs=nxt.obs[None],
            next_mask=nxt.mask[None],
            msg=cur.msg[None],
            msg_age=cur.msg_age[None],
            next_msg=nxt.msg[None],
            next_msg_age=nxt.msg_age[None],
        )
        self.algo.buffer.add(transition_rows(self.algo, pair))
        self.transitions += 1

    def train_episode(self, seed: int, iterations: int | None = None) -> int:
        """Simulator mode: PPO iterations (default ``swarm.online_iters``) on episodes seeded
        from the swarm episode's ``seed`` (that seed and its ``train.n_envs - 1`` successors)."""
        algo = self.algo
        n = self.cfg.swarm.online_iters if iterations is None else iterations
        done = 0
        for _ in range(n):
            stats = algo.iterate_on(np.arange(seed, seed + algo.env.B, dtype=np.int64))
            self.board.iteration(stats)
            done += int(stats["updates"])
        self.updates += done
        return done

    def train(self, n_new: int) -> int:
        """Updates for ``n_new`` new transitions once warm; return updates done."""
        agent_steps = self.transitions * self.cfg.env.n_uavs
        if n_new == 0 or agent_steps < self.cfg.train.warmup_steps:
            return 0
        n = n_new * self.cfg.train.updates_per_step
        for _ in range(n):  # one at a time, so each update's losses reach TensorBoard
            self.board.iteration(self.algo.run_updates(1))  # the algorithm's update (Eqs. 19-20)
        self.updates += n
        return n


def main(cfg: RunConfig, out: str, init: str | None = None) -> int:
    """Run the learner until the world says stop (``init``: an actor .npz or a checkpoint.pt).

    Messages are drained before every unit of training (one PPO iteration in the simulator
    mode), so a stop is seen within one unit; SIGTERM ends the process the same clean way."""
    import signal

    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    learner = OnlineLearner(cfg, out_dir, Path(init) if init else None)
    learner.write_stats()
    run = cfg.bus.run

    def on_term(signum: int, frame: object) -> None:
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, on_term)
    pending: list[int] = []  # simulator mode: episode seeds, one entry per PPO iteration to do
    try:
        with Node(cfg.bus, "learner") as node:
            node.subscribe(keys.step(run), "step")
            node.subscribe(keys.ctl(run, "stop"), "ctl")
            node.prepare(keys.weights(run), "weights", 0.0)  # known to the UAVs by the first put
            node.token(keys.alive(run, "learner", "0"))
            last_pub = learner.updates
            stop = False
            while not stop:
                item = node.next(0.0 if pending else 0.5)
                if item is not None:
                    msg = node.decode(item[1], item[2])
                    if isinstance(msg, messages.Ctl) and msg.command == "stop":
                        stop = True
                    elif isinstance(msg, messages.Step):
                        learner.train(learner.add(msg))
                        if msg.done and learner.simulator:
                            pending += [int(msg.seed)] * cfg.swarm.online_iters
                        learner.board.step(msg, learner.version, learner.transitions)
                        if msg.done:
                            learner.checkpoint()
                    if not stop:
                        continue  # drain what has arrived before training
                elif pending:
                    learner.train_episode(pending.pop(0), iterations=1)
                if learner.updates - last_pub >= cfg.swarm.weights_every:
                    last_pub = learner.updates
                    if learner.gate():
                        learner.version += 1
                        publish_weights(node, cfg, learner.current, learner.version)
                    learner.checkpoint()  # before the stats file says so: a kill resumes here
                    learner.write_stats()
    finally:
        learner.write_stats()
        learner.checkpoint()
        learner.board.close()
        log.info(
            "learner stopping: %d transitions, %d updates, version %d, %d promoted, %d rejected",
            learner.transitions,
            learner.updates,
            learner.version,
            learner.promotions,
            learner.rejections,
        )
    return 0


def publish_weights(
    node: Node, cfg: RunConfig, arrays: dict[str, np.ndarray], version: int
) -> None:
    """Sign (with the key in ``bus.hmac_key_env``, when it is set) and publish actor weights."""
    from bus.security import hmac_key_from_env, sign_weights

    msg = messages.Weights(version=version, arrays=arrays)
    key = hmac_key_from_env(cfg.bus.hmac_key_env)
    if key is not None:
        msg = sign_weights(msg, key)
    node.publish(keys.weights(cfg.bus.run), msg)
