"""The learner process's loop: drain the inbox, train one unit, gate, publish; stop cleanly.

Every unit of training (a traffic round, a PPO iteration, a few log-mode updates) starts only
after the whole inbox has been read, so the step records never queue behind training (the
node's bounded inbox would otherwise fill and drop them) and a stop is seen within one unit.
On the stop the learner reads what is left, trains on what it holds and writes its counts; a
SIGTERM (the launcher's, 2 s after the stop) ends it the same way once the unit in hand is done
(no gate is run then), a second one at once, through the same checkpoint-and-stats path.
"""

from __future__ import annotations

import logging
import signal
from collections.abc import Sequence
from pathlib import Path

from agents.learner_proc import OnlineLearner
from bus import keys, messages
from bus.node import Node
from configs.run import RunConfig

log = logging.getLogger(__name__)


def main(cfg: RunConfig, out: str, init: str | None = None, replay: Sequence[str] = ()) -> int:
    """Run the learner until the world says stop (``init``: an actor .npz or a checkpoint.pt;
    ``replay``: recordings a first traffic round trains on)."""
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    learner = OnlineLearner(cfg, out_dir, Path(init) if init else None, replay)
    learner.save_actor()
    learner.write_stats()
    run_id = cfg.bus.run
    step_key = keys.step(run_id)

    terminated: list[int] = []  # SIGTERM: finish the unit in hand, read the rest, train, stop

    def on_term(signum: int, frame: object) -> None:
        if terminated:  # a second one: stop now (the finally still writes the counts)
            raise SystemExit(0)
        terminated.append(signum)

    signal.signal(signal.SIGTERM, on_term)
    pending = learner.seeds  # simulator mode: episode seeds, one entry per PPO iteration to do
    try:
        with Node(cfg.bus, "learner") as node:
            node.subscribe(step_key, "step")
            node.subscribe(keys.ctl(run_id, "stop"), "ctl")
            node.prepare(keys.weights(run_id), "weights", 0.0)  # known to the UAVs by the first put
            node.token(keys.alive(run_id, "learner", "0"))
            last_pub = learner.updates
            stop = False

            def handle(item: tuple[str, str, bytes]) -> bool:
                """One inbox item; whether it says stop."""
                tag, key, payload = item
                msg = node.decode(key, payload)
                if tag == "step" and not isinstance(msg, messages.Step):
                    learner.counts.received += 1
                    learner.counts.drop("malformed")  # undecodable: node.decode logged why
                    return False
                if isinstance(msg, messages.Ctl):
                    return msg.command == "stop"
                if isinstance(msg, messages.Step):
                    learner.add(msg)
                    if msg.done and learner.simulator:
                        pending.extend([int(msg.seed)] * cfg.swarm.online_iters)
                    extra = board_counts(learner) if msg.done else None
                    learner.board.step(msg, learner.version, learner.transitions, extra)
                return False

            while not stop and not terminated:
                item = node.next(0.0)
                while item is not None and not stop:  # drain everything that has arrived
                    stop = handle(item)
                    item = node.next(0.0) if not stop else None
                learner.note_inbox(node.stats.get(step_key).dropped)
                if stop:
                    break
                trained = 0
                if learner.mode == "traffic":
                    trained = learner.train_traffic()
                    if trained:
                        learner.checkpoint()
                        learner.write_stats()
                elif learner.mode == "simulator" and pending:
                    trained = learner.train_episode(pending.pop(0), iterations=1)
                elif learner.mode == "log":
                    trained = learner.train()
                if not trained and not (learner.mode == "simulator" and pending):
                    item = node.next(0.5)  # nothing to train on: wait for the traffic
                    if item is not None:
                        stop = handle(item)
                if not terminated and learner.updates - last_pub >= cfg.swarm.weights_every:
                    last_pub = learner.updates
                    if learner.gate():
                        learner.version += 1
                        publish_weights(node, cfg, learner.current, learner.version)
                        learner.save_actor()
                    learner.checkpoint()  # before the stats file says so: a kill resumes here
                    learner.write_stats()
            item = node.next(0.0)
            while item is not None:  # what arrived with the stop: trained on in the last round
                handle(item)
                item = node.next(0.0)
            learner.finish()
    finally:
        learner.write_stats()
        learner.checkpoint()
        learner.board.close()
        s = learner.stats()
        log.info(
            "learner stopping (%s): %d received, %d used, dropped %s, %d updates, version %d,"
            " %d promoted, %d rejected",
            s["mode"],
            s["received"],
            s["used"],
            s["dropped"],
            s["updates"],
            s["version"],
            s["promotions"],
            s["rejections"],
        )
    return 0


def board_counts(learner: OnlineLearner) -> dict[str, float]:
    """The learner's step counts as TensorBoard scalars (``learner/*``)."""
    c = learner.counts
    out = {
        "learner/received": float(c.received),
        "learner/used": float(c.used),
        "learner/dropped": float(sum(c.dropped.values())),
    }
    for q, name in ((0.5, "lag_p50"), (0.99, "lag_p99")):
        if (v := c.lag_quantile(q)) is not None:
            out[f"learner/{name}"] = float(v)
    return out


def publish_weights(node: Node, cfg: RunConfig, arrays: dict, version: int) -> None:
    """Sign (with the key in ``bus.hmac_key_env``, when it is set) and publish actor weights."""
    from bus.security import hmac_key_from_env, sign_weights

    msg = messages.Weights(version=version, arrays=arrays)
    key = hmac_key_from_env(cfg.bus.hmac_key_env)
    if key is not None:
        msg = sign_weights(msg, key)
    node.publish(keys.weights(cfg.bus.run), msg)
