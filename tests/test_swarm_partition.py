"""A real network partition: two network namespaces joined by a veth pair, one router in each.

Namespace A holds router A, the world, recorder A and group 0's UAVs; namespace B holds router B
(which connects to A across the veth), recorder B and group 1's UAVs, every process started by
hand with ``hamrl proc|record|bus router`` as on two hosts. The UAVs run the exported HAMRL actor,
so leaders send group messages across the link. Once the swarm runs in lock step the link is cut
(``ip link set ... down``) for ten phase deadlines, less than the lease, and healed while the run
goes on. What must hold: the world finishes every episode; the actions missing during the cut are
standby and counted, step by step; group 1's message ages on side A and group 0's UAVs count the
messages they missed; both recordings are complete, re-simulate exactly and hold every step (the
link's TCP resends what the cut held back, so nothing is lost, least of all after the heal); side
B's recording reports the gap; the swarm is back in lock step within the lease after the heal.

Needs root (``ip netns add``); skipped with the reason otherwise. Namespaces and the veth pair are
named after the test's pid and always removed.
"""

from __future__ import annotations

import ast
import csv
import dataclasses
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bus import codec, keys, messages
from configs.run import RunConfig, load_config
from replay.info import render, summarise
from replay.reader import McapLog
from replay.verify import verify

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "ci.toml"
RUN = "partition"
EPISODES = 20
OVERRIDES = [f"swarm.episodes={EPISODES}", "swarm.learn=false"]
PORT = 7447  # each namespace has its own ports: nothing else listens there
CUT_PHASES = 10
"""The link stays down for this many phase deadlines (the world waits 3 per step)."""
MISSED = re.compile(r"episode (\d+) t=(\d+): no action from uav\(s\) ([\d ]+) within the deadline")
COUNTERS = re.compile(r"uav (\d+) stopping: (\{.*\})")


# ---------------------------------------------------------------------------------- the network
@dataclasses.dataclass(frozen=True)
class Net:
    """Two namespaces, each with one end of the veth pair and an address on it."""

    ns_a: str
    ns_b: str
    dev_a: str
    dev_b: str
    addr_a: str
    addr_b: str


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if check and done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)} failed: {done.stderr.strip()}")
    return done


@pytest.fixture
def net() -> Iterator[Net]:
    """Namespaces A and B joined by a veth pair (10.213.x.1/24 in A, .2 in B), lo up in both."""
    if shutil.which("ip") is None:
        pytest.skip("needs iproute2's `ip` to make network namespaces")
    if os.geteuid() != 0:
        pytest.skip("needs root to make network namespaces (ip netns add)")
    pid = os.getpid()
    subnet = f"10.213.{pid % 250 + 1}"
    n = Net(
        f"hamrl-part-a-{pid}", f"hamrl-part-b-{pid}", f"hpa{pid}", f"hpb{pid}",
        f"{subnet}.1", f"{subnet}.2",
    )  # fmt: skip
    made = _ip("netns", "add", n.ns_a, check=False)
    if made.returncode != 0:
        pytest.skip(f"cannot make a network namespace (ip netns add): {made.stderr.strip()}")
    try:
        _ip("netns", "add", n.ns_b)
        veth = _ip("link", "add", n.dev_a, "type", "veth", "peer", "name", n.dev_b, check=False)
        if veth.returncode != 0:
            pytest.skip(f"cannot make a veth pair (ip link add type veth): {veth.stderr.strip()}")
        for ns, dev, addr in ((n.ns_a, n.dev_a, n.addr_a), (n.ns_b, n.dev_b, n.addr_b)):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")
        yield n
    finally:
        _ip("link", "del", n.dev_a, check=False)  # still here only if the setup failed early
        for ns in (n.ns_a, n.ns_b):
            _ip("netns", "del", ns, check=False)  # takes the veth end inside with it
        left = _ip("netns", "list", check=False).stdout
        assert n.ns_a not in left and n.ns_b not in left, f"namespaces left behind: {left}"


# ---------------------------------------------------------------------------------- processes
class Procs:
    """Processes started in a namespace, each in its own session, logging to ``logs/<name>``."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        logs.mkdir(parents=True, exist_ok=True)
        self.started: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, ns: str, name: str, argv: list[str]) -> subprocess.Popen[bytes]:
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
        with (self.logs / f"{name}.log").open("wb") as out:
            proc = subprocess.Popen(
                ["ip", "netns", "exec", ns, sys.executable, "-m", "agents.cli", *argv],
                cwd=ROOT,
                stdout=out,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )
        self.started[name] = proc
        return proc

    def text(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text(errors="replace")

    def wait_for(self, name: str, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in self.text(name):
            assert self.started[name].poll() is None, f"{name} exited:\n{self.text(name)}"
            assert time.monotonic() < deadline, f"no {text!r} in {name}'s log:\n{self.text(name)}"
            time.sleep(0.05)

    def stop(self, name: str, timeout_s: float = 15.0) -> int:
        """SIGINT ``name`` and wait for it (SIGKILL if it hangs); its exit status."""
        proc = self.started[name]
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            return proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            raise AssertionError(f"{name} ignored SIGINT:\n{self.text(name)}") from None

    def kill_all(self) -> None:
        for proc in self.started.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        for proc in self.started.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def _groups(cfg: RunConfig) -> list[int]:
    """The group of each UAV."""
    return [g for g, size in enumerate(cfg.env.sizes) for _ in range(size)]


def _common(cfg_args: list[str]) -> list[str]:
    return [*cfg_args, "--run", RUN, "--connect", f"tcp/127.0.0.1:{PORT}"]


def _start_swarm(procs: Procs, n: Net, cfg: RunConfig, weights: Path, out: Path) -> None:
    """Routers, recorders (ready before anything publishes), UAVs and the world, by hand."""
    cfg_args = ["--config", str(CONFIG), *(a for o in OVERRIDES for a in ("--set", o))]
    router = ["bus", "router", "--port", str(PORT), "--host", "0.0.0.0", *cfg_args, "--run", RUN]
    procs.start(n.ns_a, "router-a", router)
    procs.wait_for("router-a", "router listening", 30)
    procs.start(n.ns_b, "router-b", [*router, "--connect", f"tcp/{n.addr_a}:{PORT}"])
    procs.wait_for("router-b", "router listening", 30)
    for side, ns in (("a", n.ns_a), ("b", n.ns_b)):
        ready = out / f"recorder-{side}.ready"
        rec = ["record", "-o", str(out / f"{side}.mcap"), "--ready-file", str(ready)]
        procs.start(ns, f"recorder-{side}", [*rec, *_common(cfg_args)])
        deadline = time.monotonic() + 30
        while not ready.exists():
            assert procs.started[f"recorder-{side}"].poll() is None, procs.text(f"recorder-{side}")
            assert time.monotonic() < deadline, f"recorder {side} never got ready"
            time.sleep(0.05)
    group_of = _groups(cfg)
    assert set(group_of) == {0, 1}, "the test splits two groups over two namespaces"
    for uav, group in enumerate(group_of):
        argv = ["proc", "uav", "--uav", str(uav), "--policy", "actor", "--weights", str(weights)]
        procs.start(n.ns_a if group == 0 else n.ns_b, f"uav-{uav}", [*argv, *_common(cfg_args)])
    world = ["proc", "world", "--out", str(out), *_common(cfg_args)]
    procs.start(n.ns_a, "world", world)


# ---------------------------------------------------------------------------------- reading back
@dataclasses.dataclass(frozen=True)
class Recorded:
    """One step record as a recorder received it (times in ns since the epoch)."""

    step: messages.Step
    published_ns: int
    received_ns: int


def _steps(path: Path) -> dict[tuple[int, int], Recorded]:
    out = {}
    for m in McapLog(path).messages(topics=keys.is_step):
        step = codec.decode(m.data, key=m.topic)
        assert isinstance(step, messages.Step)
        assert (step.episode, step.t) not in out, f"{path.name}: step recorded twice"
        out[step.episode, step.t] = Recorded(step, m.publish_time, m.log_time)
    return out


# ---------------------------------------------------------------------------------- the test
@pytest.mark.timeout(180)
def test_partition_heals_in_lock_step(tmp_path: Path, net: Net) -> None:
    """Cut the link for ten phase deadlines mid-run, heal it: the swarm goes on and re-locks."""
    from agents.run_swarm import initial_actor  # torch: only once the namespaces exist

    cfg = load_config(CONFIG, OVERRIDES)
    phase_s = cfg.swarm.phase_deadline_ms / 1000
    lease_s = cfg.bus.lease_ms / 1000
    cut_s = CUT_PHASES * phase_s
    # longer than the world's whole wait (3 phases), well inside the lease (the link survives)
    assert 3 * phase_s < cut_s <= lease_s / 2, (phase_s, cut_s, lease_s)
    weights = initial_actor(cfg, tmp_path / "actor.npz")
    out = tmp_path / "run"
    procs = Procs(tmp_path / "logs")
    try:
        _start_swarm(procs, net, cfg, weights, out)
        world = procs.started["world"]
        procs.wait_for("world", "episode 1:", 120)  # two episodes in lock step before the cut
        # wall-clock times (not monotonic): they are compared with the recorded timestamps
        cut_ns = time.time_ns()
        _ip("-n", net.ns_a, "link", "set", net.dev_a, "down")
        cut_done_ns = time.time_ns()
        time.sleep(cut_s)
        assert world.poll() is None, "the run ended during the cut: raise EPISODES"
        heal_ns = time.time_ns()
        _ip("-n", net.ns_a, "link", "set", net.dev_a, "up")
        try:
            rc = world.wait(timeout=120)
        except subprocess.TimeoutExpired:
            raise AssertionError(procs.text("world")) from None
        assert rc == 0, procs.text("world")
        uavs = [name for name in procs.started if name.startswith("uav-")]
        for name in uavs:  # the world's stop reached side B across the healed link
            assert procs.started[name].wait(timeout=30) == 0, procs.text(name)
        time.sleep(1.0)  # the last records' way to both recorders
        for side in "ab":
            assert procs.stop(f"recorder-{side}") == 0, procs.text(f"recorder-{side}")
    finally:
        procs.kill_all()

    # -- the world went on and counted every missing action, step by step
    with (out / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["episode"]) for r in rows] == list(range(EPISODES))
    assert all(int(float(r["steps"])) == cfg.env.horizon for r in rows)
    missed_total = sum(int(r["missed_actions"]) for r in rows)
    missing: dict[tuple[int, int], set[int]] = {}
    for ep, t, who in MISSED.findall(procs.text("world")):
        missing[int(ep), int(t)] = {int(u) for u in who.split()}
    assert missed_total > 0, "no action went missing while the link was down"
    assert sum(len(u) for u in missing.values()) == missed_total, (missing, missed_total)
    group_b = {u for u, g in enumerate(_groups(cfg)) if g == 1}
    assert set().union(*missing.values()) <= group_b, f"side A's UAVs missed steps: {missing}"
    assert group_b in missing.values(), "no step went without all of side B"

    steps_a, steps_b = _steps(out / "a.mcap"), _steps(out / "b.mcap")
    every = {(ep, t) for ep in range(EPISODES) for t in range(cfg.env.horizon)}
    assert set(steps_a) == every, "side A's recording misses step records"
    order = sorted(every)
    lease_ns = int(lease_s * 1e9)
    for key in missing:
        rec = steps_a[key]
        assert cut_ns <= rec.published_ns <= heal_ns + lease_ns, f"{key} missed outside the cut"
        assert all(rec.step.action[u] == 0 for u in missing[key]), f"{key}: not standby"
    during = [r for r in steps_a.values() if cut_done_ns <= r.published_ns <= heal_ns]
    assert len(during) >= 2, "the world did not go on stepping while the link was down"

    # -- back in lock step within the lease, and it stays so
    first_missed = min(order.index(key) for key in missing)
    last_missed = max(order.index(key) for key in missing)
    assert last_missed + cfg.env.horizon < len(order), "few steps after the heal: raise EPISODES"
    relock = steps_a[order[last_missed + 1]]
    relock_s = (relock.published_ns - heal_ns) / 1e9
    assert relock_s < lease_s, f"back in lock step {relock_s:.3f} s after the heal, lease {lease_s}"

    # -- group 1's message aged on side A, and side A's UAVs counted the messages they missed
    stretch = [steps_a[key].step for key in order[first_missed : last_missed + 1]]
    max_age = max(int(step.msg_age[1]) for step in stretch)
    if max_age < 0:
        # -1: none delivered yet this episode, which happens only when the cut began at the
        # episode's first step (a new episode forgets the old messages; CI drew this once)
        assert stretch[0].t <= 1, f"group 1's message never arrived before step {stretch[0].t}"
    else:
        assert max_age >= 2, f"group 1's message did not age during the cut (max age {max_age})"
    counters = {}
    for uav, text in COUNTERS.findall("".join(procs.text(name) for name in uavs)):
        counters[int(uav)] = ast.literal_eval(text)
    assert sorted(counters) == list(range(cfg.env.n_uavs)), counters
    for uav, got in counters.items():
        if uav not in group_b:
            assert got["missed_msgs"] > 0, f"uav {uav} counted no missing group message: {got}"

    # -- both recordings valid and complete; side B's shows the gap, and lost nothing
    assert set(steps_b) == every, "side B's recording lost step records"
    assert all(steps_b[k].published_ns == steps_a[k].published_ns for k in every), "not the same"
    reports = {side: summarise(out / f"{side}.mcap") for side in "ab"}
    for side, report in reports.items():
        assert report["complete"], f"recording {side}: {report['damage']}"
        assert report["sequence_gaps"] == 0, f"recording {side} has sequence gaps"
        checked = verify([out / f"{side}.mcap"])
        assert checked.ok and checked.episodes == EPISODES, f"recording {side}: {checked.line()}"
        assert checked.unverifiable_episodes == 0, checked.line()
    margin_ns = int(phase_s * 1e9)
    in_cut_b = [k for k, r in steps_b.items() if cut_done_ns + margin_ns <= r.received_ns < heal_ns]
    assert not in_cut_b, f"side B received step records while cut off: {in_cut_b}"
    gap_b, gap_a = reports["b"]["step_silence"], reports["a"]["step_silence"]
    assert gap_b["from_ns"] <= cut_done_ns + margin_ns and gap_b["to_ns"] >= heal_ns, gap_b
    assert gap_a["longest_s"] < cut_s, f"side A's recording paused like side B's: {gap_a}"
    assert "step records: longest silence" in render(reports["b"])
    late = int(rows[-1]["late_actions"])
    log.info(
        "partition of %.3f s: %d missed actions over %d steps (max group-1 message age %d), "
        "%d late actions, lock step again %.3f s after the heal (lease %.1f s); side B's "
        "recording silent for %.3f s, side A's longest pause %.3f s",
        (heal_ns - cut_ns) / 1e9, missed_total, len(missing), max_age, late, relock_s, lease_s,
        gap_b["longest_s"], gap_a["longest_s"],
    )  # fmt: skip
