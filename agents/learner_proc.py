"""The learner process: trains online beside the swarm and promotes weights that are no worse.

Three ways to learn (``swarm.online``):
- ``traffic`` (default): the world's step records, as they arrive, become episodes with the
  behaviour's log-probability and weights version of every action, each agent's reward and the
  messages as delivered (``learner.online.StepAssembler``); after each completed episode a round
  of V-trace value targets and PPO's clipped surrogate on the recorded probabilities
  (``learner.online.TrafficLearner``) on it and the most recent earlier episodes. No simulator
  rollout feeds it; the UAVs sample their actions (``swarm.behaviour = auto``) so that every
  action has its probability. ``--replay FILE...`` trains a first round on recordings.
- ``simulator`` (``train.update = "ppo"``): after every swarm episode ``swarm.online_iters`` PPO
  iterations on simulator episodes seeded with that swarm episode's seed (``train.n_envs`` of
  them: the seed and its neighbours); the step records are only counted.
- ``log``: consecutive step records become joint transitions (with the group messages and ages
  as delivered) in an off-policy replay buffer, ``train.updates_per_step`` MADDPG-style updates
  per transition once ``train.warmup_steps`` agent-steps are in (updates owed beyond one
  episode's worth are skipped and counted, so the learner keeps up).

Every step record is counted: received, used, dropped by reason, pending; the lag of each use in
weights versions (``learner.online.TrafficCounts``). The process drains its whole inbox before
each unit of training, so nothing waits behind a round, and at the stop it trains on what it
holds before it writes its counts.

Either way new weights reach the UAVs only through the **gate**: every ``swarm.weights_every``
updates the candidate actor and the UAVs' current one are evaluated on the same
``swarm.gate_episodes`` validation episodes (seeds ``train.eval_seed ..``, paired); the candidate
is promoted (signed, versioned, published) when its mean reward is no lower, otherwise it is
rejected and the learner goes back to the current weights. Promotions and rejections are counted
in the log, TensorBoard and ``<out>/learner.json`` (read into the run's ``summary.json``); the
weights the UAVs run are in ``<out>/learner_actor.npz``. The learner checkpoints to
``<out>/learner.pt`` so that a restarted learner resumes where it stopped.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from bus import messages
from configs.errors import ConfigError
from configs.run import RunConfig
from learner.checkpoint import actor_state
from learner.offline import OFFLINE_ALGOS
from learner.online import StepAssembler, TrafficCounts, TrafficLearner

log = logging.getLogger(__name__)

# online learning is learning from logged transitions, as it happens
ONLINE_ALGOS = OFFLINE_ALGOS
CHECKPOINT = "learner.pt"
STATS = "learner.json"
ACTOR = "learner_actor.npz"  # the weights the UAVs run (the last promoted)


class OnlineLearner:
    """Step records into the chosen mode's training, the gate, counts and checkpoints."""

    def __init__(
        self,
        cfg: RunConfig,
        out: Path,
        init: Path | None = None,
        replay: Sequence[str] = (),
    ) -> None:
        if cfg.train.algo not in ONLINE_ALGOS:
            raise ConfigError(
                f"train.algo={cfg.train.algo!r} cannot learn online in the swarm: "
                f"expected one of {', '.join(ONLINE_ALGOS)}"
            )
        from configs.run import replace
        from learner.train import make_algorithm

        mode = cfg.swarm.online
        if mode != "log" and cfg.train.update != "ppo":
            # traffic and simulator train by PPO; the off-policy trainer reads the logs
            log.info("train.update=%r learns from the step records: the log mode", cfg.train.update)
            mode = "log"
        if replay and mode != "traffic":
            raise ConfigError(
                f"--replay seeds the traffic learner: swarm.online={cfg.swarm.online!r} is not"
                ' allowed (use swarm.online="traffic")'
            )
        if mode == "log":  # learning from logged transitions is off-policy (MADDPG-style)
            cfg = replace(cfg, train={"update": "maddpg"})
        self.mode = mode
        self.simulator = mode == "simulator"
        self.cfg = cfg
        algo: Any = make_algorithm(cfg)
        self.algo = algo
        self.out = out
        self.path = out / CHECKPOINT
        self.updates = 0
        self.version = 0
        self.promotions = self.rejections = 0
        self.owed = 0  # log mode: updates due for transitions in, not done yet
        self.updates_skipped = 0  # log mode: owed beyond one episode's worth (to keep up)
        self.last_gate: dict[str, float] = {}
        # the starting actor's decoding (meta.type_first, meta.skip_full) on every export
        self.decoding: dict[str, np.ndarray] = {}
        self.current: dict[str, np.ndarray] = algo.export_actor()  # what the UAVs run
        self.prev: messages.Step | None = None
        self.counts = TrafficCounts()
        self.assembler = StepAssembler(cfg.env.n_uavs, algo.layout.flat_dim, self.counts)
        self.traffic = TrafficLearner(algo, cfg, self.counts) if mode == "traffic" else None
        self.inbox_dropped = 0
        from learner.tensorboard import TB_DIR, OnlineBoard

        self.board = OnlineBoard(out / TB_DIR / "learner")  # beside the run's metrics.csv
        if self.path.exists():
            self.resume()
        elif init is not None:
            self.start_from(init)
        if replay:
            self.seed_from(replay)
        self.start_env_steps = int(algo.total_env_steps)  # the simulator mode's samples from here
        self.seeds: list[int] = []  # simulator mode: swarm episode seeds, one per PPO iteration due

    @property
    def transitions(self) -> int:
        """Steps learnt from (traffic, log); the simulator mode learns from none of them."""
        return self.counts.used

    def start_from(self, init: Path) -> None:
        """Begin from a shipped actor (``actor.npz``) or a training run's checkpoint.pt."""
        from learner.checkpoint import load_checkpoint

        if init.suffix == ".npz":
            from learner.runtime.actor import NumpyActor

            arrays = dict(np.load(init))
            NumpyActor(arrays)  # a clear error for a damaged or foreign file
            self.load_actor(arrays)
            self.keep_decoding(init)
            self.current = self.export()
            log.info("learner starts from the actor %s", init)
            return
        payload = load_checkpoint(init)
        if payload["algo"] != self.cfg.train.algo:
            raise ConfigError(
                f"{init} holds algo={payload['algo']!r}; this learner trains "
                f"train.algo={self.cfg.train.algo!r}"
            )
        state = payload["state"]
        same_trainer = all((net in state) == hasattr(self.algo, net) for net in ("critic", "value"))
        if same_trainer:  # its actor, critic or value net, optimiser and counters
            self.algo.load_state_dict(state)
        else:  # a run of the other trainer (PPO <-> MADDPG-style): its actor alone
            self.algo.actor.load_state_dict(state["actor"])
            if hasattr(self.algo, "target_actor"):
                self.algo.target_actor.load_state_dict(state["actor"])
        self.keep_decoding(init.parent / "actor.npz")  # a run folder's actor, as the UAVs run it
        self.current = self.export()
        log.info("learner starts from %s", init)

    def seed_from(self, files: Sequence[str]) -> None:
        """A first round on the recordings ``files`` (``hamrl launch --replay``)."""
        from replay.episodes import Dataset

        assert self.traffic is not None
        data = Dataset.load(files)
        shape = data.episodes[0].obs.shape[1:]
        if shape != (self.algo.N, self.algo.layout.flat_dim):
            raise ConfigError(
                f"--replay: the recordings' observations are {list(shape)}; this swarm's are"
                f" [{self.algo.N}, {self.algo.layout.flat_dim}] (record with this config)"
            )
        if not any(e.per_agent for e in data.episodes):
            raise ConfigError("--replay needs schema-2 recordings (per-agent rewards): none here")
        stats = self.traffic.seed(data.episodes, self.version)
        self.updates += int(stats.get("updates", 0))
        log.info(
            "learner seeded from %d recording(s): %d episodes, %d steps trained on",
            len(files),
            len(data.episodes),
            self.counts.seeded,
        )

    def keep_decoding(self, actor: Path) -> None:
        """Decode every candidate as the starting actor ``actor`` (.npz) decodes (its
        ``meta.type_first`` and ``meta.skip_full``), so that the gate compares like with like and
        the promoted weights keep the shipped decoding."""
        if actor.is_file():
            with np.load(actor) as f:
                keys = ("meta.type_first", "meta.skip_full")
                self.decoding = {k: f[k] for k in keys if k in f.files}

    def export(self) -> dict[str, np.ndarray]:
        """The learner's actor as the UAVs would run it (with the starting actor's decoding)."""
        return {**self.algo.export_actor(), **self.decoding}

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

        candidate = self.export()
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

    def save_actor(self) -> None:
        """Write the weights the UAVs run to ``<out>/learner_actor.npz`` (atomically)."""
        tmp = self.out / (ACTOR + ".tmp")
        arrays: dict[str, Any] = self.current
        with tmp.open("wb") as f:
            np.savez(f, **arrays)
        tmp.replace(self.out / ACTOR)

    # ----------------------------------------------------------------------------- counts
    def stats(self) -> dict[str, Any]:
        pending = self.assembler.pending + (self.traffic.pending if self.traffic else 0)
        return {
            "mode": self.mode,
            "version": self.version,
            "updates": self.updates,
            "transitions": self.transitions,
            "samples": self.samples(),
            "promotions": self.promotions,
            "rejections": self.rejections,
            **self.counts.as_dict(pending),
            "updates_skipped": self.updates_skipped,
            "iterations_behind": len(self.seeds),
            **self.last_gate,
        }

    def samples(self) -> int:
        """Joint steps the learner learnt from: its own rollouts' (simulator) or the swarm's."""
        if self.mode == "simulator":
            return int(self.algo.total_env_steps) - self.start_env_steps
        return self.counts.used + self.counts.seeded

    def write_stats(self) -> None:
        tmp = self.out / (STATS + ".tmp")
        tmp.write_text(json.dumps(self.stats()) + "\n", encoding="utf-8")
        tmp.replace(self.out / STATS)

    def note_inbox(self, dropped: int) -> None:
        """The node's count of step records its full inbox dropped (received, never read)."""
        new = dropped - self.inbox_dropped
        if new > 0:
            self.counts.received += new
            self.counts.drop("inbox full", new)
            self.inbox_dropped = dropped

    # ----------------------------------------------------------------------------- checkpoints
    def resume(self) -> None:
        from learner.checkpoint import load_checkpoint

        payload = load_checkpoint(self.path)
        self.algo.load_state_dict(payload["state"])
        extra = payload["extra"]
        self.updates = int(extra["updates"])
        self.version = int(extra["version"])
        self.promotions = int(extra.get("promotions", 0))
        self.rejections = int(extra.get("rejections", 0))
        saved = json.loads(str(extra.get("counts", "{}")))
        self.counts = TrafficCounts.from_dict(saved)
        self.counts.drop("learner restart", int(saved.get("pending", 0)))  # held, then lost
        self.assembler.counts = self.counts
        if self.traffic is not None:
            self.traffic.counts = self.counts
        self.keep_decoding(self.out / ACTOR)
        self.current = self.export()
        if (self.out / ACTOR).is_file():  # what the UAVs run (the learner may have been ahead)
            with np.load(self.out / ACTOR) as f:
                self.current = {k: f[k] for k in f.files}
        log.info(
            "learner resumed from %s: %d updates, version %d", self.path, self.updates, self.version
        )

    def checkpoint(self) -> None:
        from learner.checkpoint import save_checkpoint

        pending = self.assembler.pending + (self.traffic.pending if self.traffic else 0)
        save_checkpoint(
            self.path,
            self.algo,
            self.cfg,
            {
                "updates": self.updates,
                "version": self.version,
                "promotions": self.promotions,
                "rejections": self.rejections,
                "counts": json.dumps(self.counts.as_dict(pending)),
            },
        )

    # ----------------------------------------------------------------------------- the steps
    def add(self, step: messages.Step) -> int:
        """Take one step record; return the transitions it adds to the log mode's buffer."""
        match self.mode:
            case "traffic":
                assert self.traffic is not None
                for episode in self.assembler.add(step):
                    self.traffic.add(episode)
                return 0
            case "simulator":  # only its seed counts (at the episode's end)
                self.counts.received += 1
                self.counts.drop("simulator mode")
                return 0
            case _:
                return self._add_log(step)

    def _add_log(self, step: messages.Step) -> int:
        self.counts.received += 1
        if step.obs.shape != (self.algo.N, self.algo.layout.flat_dim):
            self.counts.drop("malformed")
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
        elif not follows and prev is not None and not prev.done:
            self.counts.drop("no successor")  # the one before a gap: no next observation
        self.prev = step
        self.owed += added * self.cfg.train.updates_per_step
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
        self.counts.used += 1

    def finish(self) -> None:
        """At the stop: the traffic held (an open episode, cut) trained on in a last round."""
        if self.traffic is None:
            return
        for episode in self.assembler.flush():
            self.traffic.add(episode)
        self.train_traffic()

    # ----------------------------------------------------------------------------- training
    def train_traffic(self) -> int:
        """Traffic mode: one round on the episodes completed since the last; updates done."""
        assert self.traffic is not None
        stats = self.traffic.round(self.version)
        if not stats:
            return 0
        self.board.iteration(stats)
        done = int(stats["updates"])
        self.updates += done
        return done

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

    def train(self, n_new: int = 0, most: int = 8) -> int:
        """Log mode: up to ``most`` of the updates owed for the transitions in, once warm;
        updates owed beyond one episode's worth are skipped and counted (never a backlog)."""
        agent_steps = self.counts.used * self.cfg.env.n_uavs
        if self.owed == 0 or agent_steps < self.cfg.train.warmup_steps:
            self.owed = 0 if agent_steps < self.cfg.train.warmup_steps else self.owed
            return 0
        cap = self.cfg.env.horizon * self.cfg.train.updates_per_step
        if self.owed > cap:
            self.updates_skipped += self.owed - cap
            self.owed = cap
        n = min(self.owed, most)
        for _ in range(n):  # one at a time, so each update's losses reach TensorBoard
            self.board.iteration(self.algo.run_updates(1))  # the algorithm's update (Eqs. 19-20)
        self.owed -= n
        self.updates += n
        return n
