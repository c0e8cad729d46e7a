"""Helpers of the swarm tests: a `hamrl launch` subprocess, its children, and a bus probe.

Everything is real: the launcher is a subprocess hosting a Zenoh router on loopback, its children
are found by their command line in /proc, and the probe is a Zenoh client session of our own
connected to the launcher's router (read from the run folder's ``config.toml``).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.launch import STOP_GRACE_S
from bus import messages
from bus.node import ALIVE, Node
from configs.bus import BusConfig
from sim.env import BatchEnv
from sim.obs import Observation

ROOT = Path(__file__).resolve().parent.parent
CI = ROOT / "configs" / "ci.toml"


def proc_cmdlines() -> Iterator[tuple[int, list[str]]]:
    """(pid, argv) of every process we can read."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            raw = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        if raw:
            yield int(entry), [a.decode(errors="replace") for a in raw.split(b"\0") if a]


def children_of_run(config: Path) -> dict[int, list[str]]:
    """Processes whose command line names the run's ``config.toml`` (every swarm child does)."""
    needle = str(config)
    return {pid: argv for pid, argv in proc_cmdlines() if needle in argv and _running(pid)}


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def find_pid(config: Path, role: str, uav: int | None = None) -> int | None:
    """Pid of the live ``proc <role>`` child of the run (``--uav uav`` for a UAV)."""
    for pid, argv in children_of_run(config).items():
        if "proc" not in argv or role not in argv:
            continue
        if uav is not None and (argv[argv.index("--uav") + 1] if "--uav" in argv else "") != str(
            uav
        ):
            continue
        return pid
    return None


class Swarm:
    """A ``hamrl launch`` subprocess on a run folder, plus a probe session on its router."""

    def __init__(self, run_dir: Path, args: Sequence[str], config: Path = CI) -> None:
        self.run_dir = run_dir
        self.config = run_dir / "config.toml"
        run_dir.mkdir(parents=True, exist_ok=True)
        argv = [
            sys.executable,
            "-m",
            "agents.cli",
            "launch",
            str(config),
            "--out",
            str(run_dir),
            *args,
        ]
        self.out = open(run_dir.parent / f"{run_dir.name}.launch.log", "wb")  # noqa: SIM115
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            argv, cwd=ROOT, stdout=self.out, stderr=subprocess.STDOUT, env=env
        )
        self.node: Node | None = None
        self.episodes: list[dict[str, Any]] = []

    # -------------------------------------------------------------- setup
    def connect(
        self, subscriptions: dict[str, str], timeout_s: float = 60.0, alive: str | None = None
    ) -> Node:
        """Wait for the children to start, then open a client session on the launcher's router."""
        deadline = time.monotonic() + timeout_s
        world_log = self.run_dir / "logs" / "world.log"
        while not world_log.exists():
            self.check_running()
            assert time.monotonic() < deadline, "the launcher did not start its children"
            time.sleep(0.05)
        bus = tomllib.loads(self.config.read_text())["bus"]
        cfg = BusConfig(mode="client", connect=tuple(bus["connect"]), run=bus["run"])
        self.run_id = bus["run"]
        self.node = Node(cfg, "test-probe")
        for key, tag in subscriptions.items():
            self.node.subscribe(key, tag)
        if alive:
            self.node.watch_alive(alive)
        return self.node

    def check_running(self) -> None:
        if self.proc.poll() is not None:
            raise AssertionError(
                f"hamrl launch exited early with {self.proc.returncode}:\n" + self.launch_log()
            )

    def launch_log(self) -> str:
        self.out.flush()
        return (self.run_dir.parent / f"{self.run_dir.name}.launch.log").read_text(
            errors="replace"
        )[-4000:]

    # -------------------------------------------------------------- reading the bus
    def pump(
        self,
        handle: Callable[[str, str, Any], None],
        until: Callable[[], bool],
        timeout_s: float,
        what: str,
    ) -> None:
        """Feed probe messages to ``handle`` until ``until()``; fail after ``timeout_s``."""
        assert self.node is not None
        deadline = time.monotonic() + timeout_s
        while not until():
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"timed out waiting for {what}; episodes so far: "
                    f"{self.episodes}\n{self.launch_log()}"
                )
            self.check_running()
            item = self.node.next(0.2)
            if item is None:
                continue
            tag, key, payload = item
            msg = payload if tag == ALIVE else self.node.decode(key, payload)
            if isinstance(msg, messages.Ctl) and msg.command == "episode_end":
                self.episodes.append(dict(msg.args))
            handle(tag, key, msg)

    # -------------------------------------------------------------- stopping
    def interrupt(self, timeout_s: float = STOP_GRACE_S + 20.0) -> int:
        """Ctrl-C the launcher; it must exit (after stopping every child) within ``timeout_s``:
        the children's grace, then the summary (the references run in-process, then the plots:
        4.4 s idle, over 12 s under the suite's load with training jobs beside it)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            raise AssertionError(f"hamrl launch did not exit {timeout_s} s after SIGINT") from exc

    def wait(self, timeout_s: float) -> int:
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            raise AssertionError(f"hamrl launch did not finish:\n{self.launch_log()}") from exc
        assert rc == 0, f"hamrl launch exited with {rc}:\n{self.launch_log()}"
        return rc

    def close(self) -> None:
        """Tear everything down, whatever happened (kills leftovers of this run only)."""
        if self.node is not None:
            self.node.close()
            self.node = None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=12)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for pid in children_of_run(self.config):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)
        self.out.close()


def actor_reference(actor: Any) -> Callable[[BatchEnv, Observation], np.ndarray]:
    """In-process policy of an exported numpy actor, as the swarm runs it with unlimited budget.

    Each group's leader computes its message from its own observation and every receiver gets
    it, quantised at the actor's bits, in the same step (age 0); a group without a leader sends
    nothing and receivers keep the last message they got, with its age.
    """
    bits = actor.bits if actor.quantise else 32
    state: dict[str, Any] = {}
    values = None
    if actor.value_features:  # train.value_source = "local": each UAV's values from its row
        from sim.values.local_values import LocalRule

        assert actor.value_local, "the swarm computes the local values only"
        values = LocalRule(actor.value_clip, actor.value_log, actor.value_neutral,
                           actor.value_reports)  # fmt: skip

    def policy(env: BatchEnv, obs: Observation) -> np.ndarray:
        B, M = env.B, env.M
        assert env.state is not None
        t = np.asarray(env.state.t, np.int64)  # [B] steps taken, 0 right after reset
        if "held" not in state or np.any(t == 0):
            state["held"] = np.zeros((B, M, actor.msg_dim), np.float32)
            state["last"] = np.full((B, M), -1, np.int64)
        leader = np.asarray(obs.leader)
        flat = np.asarray(obs.flat, np.float32)
        for b in range(B):
            for m in range(M):
                if leader[b, m] >= 0:
                    _, sent = actor.leader_message(flat[b, leader[b, m]], bits)
                    state["held"][b, m] = sent
                    state["last"][b, m] = t[b]
        avail = state["last"] >= 0
        ages = np.where(avail, t[:, None] - state["last"], 0).astype(np.float32)
        more = {"msgs": state["held"], "avail": avail} if actor.value_reports else {}
        vfeat = None if values is None else values.features(env, obs, **more)
        held = state["held"][:, None]
        return np.asarray(
            actor.act(flat, obs.action_mask, held, avail[:, None], ages[:, None], vfeat), np.int64
        )

    return policy
