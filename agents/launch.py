"""The launcher and supervisor: router, recorder, world, learner and N UAV processes; a run folder.

Every child is a fresh interpreter (``python -m agents.cli proc ...``, spawn semantics) in its own
session, logging to ``<run>/logs/<name>.log``. The supervisor restarts a crashed UAV or learner by
policy, shows live progress, and on Ctrl-C (or when the world is done) stops every process within
10 s, the recorder last so the MCAP file is complete.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from agents import preflight
from bus import keys, messages
from bus.node import Node
from bus.session import free_port
from bus.tls import scheme
from configs.run import RunConfig, uav_samples
from configs.schema import dump_toml

log = logging.getLogger(__name__)

STOP_GRACE_S = 10.0
# A UAV process exchanges a few small messages per step: one worker thread per Zenoh pool (and
# the receive, accept and network pools handed over to the application pool) instead of Zenoh's
# defaults, which start several threads per pool in each of the N processes.
UAV_ZENOH_RUNTIME = os.environ.get(
    "HAMRL_UAV_ZENOH_RUNTIME",
    "(rx: (handover: app), net: (handover: app), acc: (handover: app), "
    "app: (worker_threads: 1), tx: (worker_threads: 1))",
)


@dataclasses.dataclass
class Child:
    """A supervised process."""

    name: str
    argv: list[str]
    restartable: bool
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    log_file: IO[bytes] | None = None
    zenoh_runtime: str = ""  # ZENOH_RUNTIME for the child (thread pools), unless the user set one

    def start(self, log_dir: Path) -> None:
        self.log_file = open(log_dir / f"{self.name}.log", "ab")  # noqa: SIM115 - kept open
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        if self.zenoh_runtime and "ZENOH_RUNTIME" not in os.environ:
            env["ZENOH_RUNTIME"] = self.zenoh_runtime
        self.proc = subprocess.Popen(
            self.argv,
            stdout=self.log_file,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=env,
        )

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            assert self.proc is not None
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, sig)


class TrafficMeter:
    """Bytes/s per link class and skipped messages, from the processes' published stats."""

    def __init__(self) -> None:
        self.last: dict[str, tuple[float, dict[str, int]]] = {}
        self.rate: dict[str, dict[str, float]] = {}

    def update(self, msg: messages.Stats) -> None:
        totals = {"intra": 0, "inter": 0, "skipped": 0}
        for key, counters in msg.per_key.items():
            link = keys.link_class(key)
            if link in ("intra", "inter"):
                totals[link] += int(counters.get("sent_bytes", 0))
                totals["skipped"] += int(counters.get("skipped", 0))
        now = time.monotonic()
        before = self.last.get(msg.process)
        if before is not None and now > before[0]:
            dt = now - before[0]
            self.rate[msg.process] = {
                k: (v - before[1][k]) / dt for k, v in totals.items() if k != "skipped"
            }
        self.last[msg.process] = (now, totals)

    def rates(self) -> dict[str, float]:
        """Swarm-wide intra/inter bytes/s and skipped messages so far."""
        out = {"intra_bytes_per_s": 0.0, "inter_bytes_per_s": 0.0}
        for r in self.rate.values():
            out["intra_bytes_per_s"] += r.get("intra", 0.0)
            out["inter_bytes_per_s"] += r.get("inter", 0.0)
        out["skipped_msgs"] = float(sum(t[1]["skipped"] for t in self.last.values()))
        return out


@dataclasses.dataclass
class LaunchResult:
    """What a launch produced."""

    run_dir: Path
    episodes: list[dict[str, Any]]
    restarts: dict[str, int]
    interrupted: bool
    recording: Path


def _proc_argv(role: str, config: Path, *extra: str) -> list[str]:
    # the launcher wrote ``config`` itself: its children need no check against the live run
    join = ["--no-join-check"] if role in ("uav", "learner") else []
    return [
        sys.executable,
        "-m",
        "agents.cli",
        "proc",
        role,
        "--config",
        str(config),
        *join,
        *extra,
    ]


class Launcher:
    """Starts and supervises one swarm run."""

    def __init__(
        self,
        cfg: RunConfig,
        run_dir: Path,
        policy: str = "nntm",
        weights: str | None = None,
        record: bool = True,
        learner_init: str | None = None,
        learner_replay: list[str] | None = None,
        on_episode: Callable[[dict[str, Any]], None] | None = None,
        view_port: int | None = None,
    ) -> None:
        self.run_dir = run_dir
        self.view_port = view_port  # None: no viewer; else `hamrl view` on this port (0 = free)
        self.log_dir = run_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        port = cfg.bus.router_port or free_port()
        self.endpoint = f"{scheme(cfg.bus)}/127.0.0.1:{port}"  # tls/ when bus.tls_ca is set
        # the router also listens on every bus.listen and connects to every bus.connect endpoint
        # (--listen, --connect), so a watcher, recorder or router elsewhere can attach
        router_bus = dataclasses.replace(
            cfg.bus, mode="router", listen=(self.endpoint, *cfg.bus.listen), connect=cfg.bus.connect
        )
        self.router_cfg = router_bus
        child_bus = dataclasses.replace(cfg.bus, mode="client", connect=(self.endpoint,), listen=())
        self.cfg = dataclasses.replace(cfg, bus=child_bus)
        self.config_path = run_dir / "config.toml"
        self.config_path.write_text(dump_toml(self.cfg))
        self.policy, self.weights, self.record = policy, weights, record
        self.learner_init = learner_init
        self.learner_replay = list(learner_replay or [])  # recordings the learner seeds from
        self.on_episode = on_episode
        self.children: dict[str, Child] = {}
        self.episodes: list[dict[str, Any]] = []
        self.recording = run_dir / "traffic.mcap"
        self.traffic = TrafficMeter()

    def _children(self) -> None:
        cfgp = self.config_path
        if self.record:
            from replay.process import behaviour_of, recorder_command

            ready = self.run_dir / ".recorder-ready"
            said = behaviour_of(self.policy, self.weights)
            if self.policy == "actor" and uav_samples(self.cfg):
                said["behaviour"] = "sample"  # drawn from the softmax of changing weights
            tell = [a for k, v in said.items() for a in ("--behaviour", f"{k}={v}")]
            argv = recorder_command(self.recording, config=cfgp, ready_file=ready, extra=tell)
            self.children["recorder"] = Child("recorder", argv, restartable=False)
        extra = ["--policy", self.policy] + (["--weights", self.weights] if self.weights else [])
        for i in range(self.cfg.env.n_uavs):
            self.children[f"uav-{i}"] = Child(
                f"uav-{i}",
                _proc_argv("uav", cfgp, "--uav", str(i), *extra),
                restartable=True,
                zenoh_runtime=UAV_ZENOH_RUNTIME,
            )
        if self.cfg.swarm.learn:
            init = ["--init", self.learner_init] if self.learner_init else []
            if self.learner_replay:
                init += ["--replay", *self.learner_replay]
            self.children["learner"] = Child(
                "learner",
                _proc_argv("learner", cfgp, "--out", str(self.run_dir), *init),
                restartable=True,
            )
        self.children["world"] = Child("world", _proc_argv("world", cfgp), restartable=False)
        if self.view_port is not None:
            from agents.view import READY_FILE, view_command

            argv = view_command(cfgp, self.view_port, self.run_dir / READY_FILE)
            self.children["view"] = Child("view", argv, restartable=False)

    def _wait_recorder(self, timeout_s: float = 30.0) -> None:
        ready = self.run_dir / ".recorder-ready"
        deadline = time.monotonic() + timeout_s
        while not ready.exists() and time.monotonic() < deadline:
            if not self.children["recorder"].alive():
                raise RuntimeError("the recorder exited at start; see logs/recorder.log")
            time.sleep(0.05)

    def run(self) -> LaunchResult:
        interrupted = False
        with Node(self.router_cfg, "launcher") as node:
            preflight.RunInfoServer(node.session, self.cfg)  # ends with the session
            run = self.cfg.bus.run
            node.subscribe(keys.ctl(run, "episode"), "ctl")
            node.subscribe(keys.all_stats(run), "stats")
            node.prepare(keys.ctl(run, "stop"), "ctl", 0.0)
            self._children()
            try:
                if "recorder" in self.children:
                    self.children["recorder"].start(self.log_dir)
                    self._wait_recorder()
                if "view" in self.children:  # before the world, so the first steps are seen
                    from agents.view import READY_FILE, wait_ready

                    self.children["view"].start(self.log_dir)
                    wait_ready(self.run_dir / READY_FILE, self.children["view"].alive)
                for child in self.children.values():
                    if child.proc is None:
                        child.start(self.log_dir)
                self._supervise(node)
            except KeyboardInterrupt:
                interrupted = True
                log.warning("interrupted: stopping every process")
            finally:
                self._stop_all(node)
        summary = {c.name: c.restarts for c in self.children.values() if c.restarts}
        return LaunchResult(self.run_dir, self.episodes, summary, interrupted, self.recording)

    def _supervise(self, node: Node) -> None:
        world = self.children["world"]
        while True:
            item = node.next(0.2)
            if item is not None:
                msg = node.decode(item[1], item[2])
                if isinstance(msg, messages.Stats):
                    self.traffic.update(msg)
                elif isinstance(msg, messages.Ctl) and msg.command == "episode_end":
                    row = {**msg.args, **self.traffic.rates(), "restarts": self.restarts}
                    self.episodes.append(row)
                    if self.on_episode:
                        self.on_episode(row)
            if not world.alive():
                return
            for child in self.children.values():
                crashed = child.proc is not None and not child.alive() and child.proc.returncode
                if not (child.restartable and crashed):
                    continue
                if (
                    self.cfg.swarm.restart == "always"
                    and child.restarts < self.cfg.swarm.max_restarts
                ):
                    child.restarts += 1
                    log.warning(
                        "%s exited (%s): restart %d",
                        child.name,
                        child.proc.returncode if child.proc else "?",
                        child.restarts,
                    )
                    child.start(self.log_dir)

    @property
    def restarts(self) -> int:
        """Restarts of supervised processes so far."""
        return sum(c.restarts for c in self.children.values())

    def _stop_all(self, node: Node) -> None:
        """Stop everything within STOP_GRACE_S: ask, then SIGTERM, then SIGKILL; recorder last."""
        deadline = time.monotonic() + STOP_GRACE_S
        with contextlib.suppress(Exception):  # the session may be closing; signals follow anyway
            node.publish(keys.ctl(self.cfg.bus.run, "stop"), messages.Ctl(command="stop", args={}))
        others = [c for c in self.children.values() if c.name != "recorder"]
        _wait_exit(others, min(deadline, time.monotonic() + 2.0))
        for c in others:
            c.signal(signal.SIGTERM)
        _wait_exit(others, deadline - 3.0)
        for c in others:
            c.signal(signal.SIGKILL)
        rec = self.children.get("recorder")
        if rec is not None:
            rec.signal(signal.SIGINT)
            _wait_exit([rec], deadline)
            rec.signal(signal.SIGKILL)
        for c in self.children.values():
            if c.proc is not None:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    c.proc.wait(timeout=1.0)
            if c.log_file:
                c.log_file.close()


def _wait_exit(children: list[Child], deadline: float) -> None:
    while time.monotonic() < deadline and any(c.alive() for c in children):
        time.sleep(0.05)


def write_summary(result: LaunchResult, extra: dict[str, Any]) -> Path:
    """``summary.json`` of the run folder."""
    eps = result.episodes

    def mean(name: str) -> float | None:
        vals = [float(e[name]) for e in eps if name in e]
        return sum(vals) / len(vals) if vals else None

    summary = {
        "run_dir": str(result.run_dir),
        "episodes": len(eps),
        "interrupted": result.interrupted,
        "restarts": result.restarts,
        "mean_reward": mean("reward"),
        "mean_completion_rate": mean("completion_rate"),
        "mean_steps_per_s": mean("steps_per_s"),
        "missed_actions": sum(int(e.get("missed_actions", 0)) for e in eps),
        "recording": str(result.recording),
        **extra,
    }
    path = result.run_dir / "summary.json"
    path.write_text(json.dumps(summary, indent=2))
    return path
