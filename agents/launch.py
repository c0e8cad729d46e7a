"""The launcher and supervisor: router, recorder, world, learner and N UAV processes, one run folder.

Every child is a fresh interpreter (``python -m agents.cli proc ...``, spawn semantics) in its own
session, logging to ``<run>/logs/<name>.log``. The supervisor restarts a crashed UAV or learner by
policy, shows live progress, and on Ctrl-C (or when the world is done) stops every process within
10 s, the recorder last so the MCAP file is complete.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from agents.config import RunConfig
from agents.node import Node
from bus import codec, keys
from sim.config import dump_toml

log = logging.getLogger(__name__)

STOP_GRACE_S = 10.0


def free_port() -> int:
    """A free TCP port on loopback."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclasses.dataclass
class Child:
    """A supervised process."""

    name: str
    argv: list[str]
    restartable: bool
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    log_file: IO[bytes] | None = None

    def start(self, log_dir: Path) -> None:
        self.log_file = open(log_dir / f"{self.name}.log", "ab")  # noqa: SIM115 - kept open
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        self.proc = subprocess.Popen(self.argv, stdout=self.log_file, stderr=subprocess.STDOUT,
                                     start_new_session=True, env=env)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            assert self.proc is not None
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass


@dataclasses.dataclass
class LaunchResult:
    """What a launch produced."""

    run_dir: Path
    episodes: list[dict[str, Any]]
    restarts: dict[str, int]
    interrupted: bool
    recording: Path


def _proc_argv(role: str, config: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "agents.cli", "proc", role, "--config", str(config), *extra]


class Launcher:
    """Starts and supervises one swarm run."""

    def __init__(self, cfg: RunConfig, run_dir: Path, policy: str = "nntm",
                 weights: str | None = None, record: bool = True,
                 on_episode: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.run_dir = run_dir
        self.log_dir = run_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        port = cfg.bus.router_port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        router_bus = dataclasses.replace(cfg.bus, mode="router", listen=(self.endpoint,),
                                         connect=())
        self.router_cfg = router_bus
        child_bus = dataclasses.replace(cfg.bus, mode="client", connect=(self.endpoint,),
                                        listen=())
        self.cfg = dataclasses.replace(cfg, bus=child_bus)
        self.config_path = run_dir / "config.toml"
        self.config_path.write_text(dump_toml(self.cfg))
        self.policy, self.weights, self.record = policy, weights, record
        self.on_episode = on_episode
        self.children: dict[str, Child] = {}
        self.episodes: list[dict[str, Any]] = []
        self.recording = run_dir / "traffic.mcap"

    def _children(self) -> None:
        cfgp = self.config_path
        if self.record:
            from replay.process import recorder_command

            ready = self.run_dir / ".recorder-ready"
            argv = recorder_command(self.recording, config=cfgp, ready_file=ready)
            self.children["recorder"] = Child("recorder", argv, restartable=False)
        extra = ["--policy", self.policy] + (["--weights", self.weights] if self.weights else [])
        for i in range(self.cfg.env.n_uavs):
            self.children[f"uav-{i}"] = Child(
                f"uav-{i}", _proc_argv("uav", cfgp, "--uav", str(i), *extra), restartable=True
            )
        if self.cfg.swarm.learn:
            self.children["learner"] = Child(
                "learner", _proc_argv("learner", cfgp, "--out", str(self.run_dir)), restartable=True
            )
        self.children["world"] = Child(
            "world", _proc_argv("world", cfgp, "--out", str(self.run_dir)), restartable=False
        )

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
            run = self.cfg.bus.run
            node.subscribe(keys.ctl(run, "episode"), "ctl")
            self._children()
            try:
                if "recorder" in self.children:
                    self.children["recorder"].start(self.log_dir)
                    self._wait_recorder()
                for child in self.children.values():
                    if child.name != "recorder":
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
                if isinstance(msg, codec.Ctl) and msg.command == "episode_end":
                    self.episodes.append(dict(msg.args))
                    if self.on_episode:
                        self.on_episode(dict(msg.args))
            if not world.alive():
                return
            for child in self.children.values():
                if child.restartable and not child.alive() and child.proc is not None \
                        and child.proc.returncode != 0:
                    if self.cfg.swarm.restart == "always" and \
                            child.restarts < self.cfg.swarm.max_restarts:
                        child.restarts += 1
                        log.warning("%s exited (%s): restart %d", child.name,
                                    child.proc.returncode if child.proc else "?", child.restarts)
                        child.start(self.log_dir)

    def _stop_all(self, node: Node) -> None:
        """Stop everything within STOP_GRACE_S: ask, then SIGTERM, then SIGKILL; recorder last."""
        deadline = time.monotonic() + STOP_GRACE_S
        try:
            node.publish(keys.ctl(self.cfg.bus.run, "stop"), codec.Ctl(command="stop", args={}))
        except Exception:  # noqa: BLE001 - the session may be closing; signals follow anyway
            pass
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
                try:
                    c.proc.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    pass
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
