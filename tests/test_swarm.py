"""The process swarm over real Zenoh on loopback: episodes, equality with the simulator, crashes.

Every test starts ``hamrl launch`` as a subprocess (router, world, UAV processes, learner and
recorder are real processes), watches the run through a Zenoh client session of its own on the
launcher's router, kills children with SIGKILL by their command line, and ends with Ctrl-C or the
world's last episode. Each has a hard timeout that fails it; no wall-clock time is asserted.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from swarm_helpers import CI, Swarm, actor_reference, children_of_run, find_pid

from agents.launch import STOP_GRACE_S
from agents.local_policy import as_policy, nntm_local
from bus import keys, messages
from configs.run import load_config
from learner.runtime.actor import NumpyActor
from sim.env import METRIC_NAMES
from sim.evaluate import run_episodes
from sim.obs import OwnField

LONG = ["--set", "env.horizon=40", "--episodes", "400", "--no-record"]
# The equality tests compare the swarm with the simulator action for action, so no phase may end
# at its deadline with a report or group message still on its way (the UAV would then act on a
# staler view, as it should in a live swarm). A phase ends as soon as its messages are in, so a
# long deadline costs nothing while they are on time; it only covers a machine loaded by the rest
# of the suite (100 ms, the default, was once missed there).
PATIENT = ["--set", "swarm.phase_deadline_ms=2000"]
STOPPING = re.compile(r"uav (\d+) stopping: (\{.*\})")


def uav_counters(run_dir: Path) -> dict[int, dict[str, int]]:
    """Each UAV's counters from the line its log ends with (``agents.uav.Uav.run``)."""
    found: dict[int, dict[str, int]] = {}
    for path in sorted((run_dir / "logs").glob("uav-*.log")):
        for line in path.read_text().splitlines():
            if m := STOPPING.search(line):
                found[int(m.group(1))] = json.loads(m.group(2).replace("'", '"'))
    return found


def assert_no_late_views(run_dir: Path, n_uavs: int) -> None:
    """Every UAV stopped cleanly and never acted with a mate's report or a group message
    missing at the phase deadline."""
    counters = uav_counters(run_dir)
    assert sorted(counters) == list(range(n_uavs)), f"stop lines of uavs {sorted(counters)}"
    for uav, got in counters.items():
        late = {k: got[k] for k in ("missed_reports", "missed_msgs") if got.get(k)}
        assert not late, f"uav {uav} acted on a late view: {late}"


def read_rows(path: Path) -> list[dict[str, float]]:
    with path.open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def assert_equal_to_inprocess(rows: list[dict[str, float]], ref: Any) -> None:
    assert len(rows) == len(ref)
    for row, (_, want) in zip(rows, ref.iterrows(), strict=True):
        assert int(row["seed"]) == int(want["seed"])
        for name in METRIC_NAMES:
            assert row[name] == float(want[name]), (name, row[name], want[name])


@pytest.fixture
def swarms() -> Any:
    started: list[Swarm] = []
    yield started
    for s in started:
        s.close()


@pytest.mark.timeout(120)
def test_nntm_swarm_runs_episodes_equal_to_inprocess(tmp_path: Path, swarms: list[Swarm]) -> None:
    s = Swarm(tmp_path / "run", ["--episodes", "3", "--no-record", "--policy", "nntm", *PATIENT])
    swarms.append(s)
    s.wait(100)
    cfg = load_config(s.config)
    assert (cfg.env.n_uavs, cfg.env.n_groups) == (6, 2)
    assert_no_late_views(s.run_dir, cfg.env.n_uavs)
    rows = read_rows(s.run_dir / "metrics.csv")
    assert [int(r["episode"]) for r in rows] == [0, 1, 2]
    assert all(r["missed_actions"] == 0 for r in rows)
    assert all(r["steps"] > 0 for r in rows)
    ref = run_episodes(cfg.env, cfg.risk, as_policy(nntm_local(cfg.env)), episodes=3, seed=0)
    assert_equal_to_inprocess(rows, ref)
    summary = (s.run_dir / "summary.json").read_text()
    assert '"episodes": 3' in summary and (s.run_dir / "episodes.png").exists()
    assert sorted(p.name for p in (s.run_dir / "logs").iterdir()) == sorted(
        [*(f"uav-{i}.log" for i in range(6)), "world.log"]
    )


@pytest.mark.timeout(150)
def test_actor_swarm_equals_inprocess_numpy_actor(tmp_path: Path, swarms: list[Swarm]) -> None:
    """The freshly initialised HAMRL actor, messages through the (unlimited) budget."""
    s = Swarm(
        tmp_path / "run",
        ["--episodes", "2", "--no-record", "--policy", "actor", "--no-learn", *PATIENT],
    )
    swarms.append(s)
    s.wait(140)
    cfg = load_config(s.config)
    assert_no_late_views(s.run_dir, cfg.env.n_uavs)
    actor = NumpyActor.load(s.run_dir / "initial_actor.npz")
    assert actor.algo == "hamrl"
    rows = read_rows(s.run_dir / "metrics.csv")
    assert all(r["missed_actions"] == 0 for r in rows)
    ref = run_episodes(cfg.env, cfg.risk, actor_reference(actor), episodes=2, seed=0, batch=1)
    assert_equal_to_inprocess(rows, ref)


@pytest.mark.timeout(150)
@pytest.mark.parametrize("source", ["local", "local_neutral", "reports"])
def test_local_values_actor_swarm_equals_inprocess(
    tmp_path: Path, swarms: list[Swarm], source: str
) -> None:
    """An actor reading the actions' local values (``train.value_source = "local"``, its slopes
    set away from 0 so the values move its actions): every UAV process computes them from the
    row it assembles from its mates' reports, action for action as in-process."""
    import torch

    from learner.export import export_actor
    from learner.hybrid_ppo import HybridPPO

    over = ["train.value_features=true", f"train.value_source={source}", "train.value_clip=100"]
    if source == "reports":  # valued on the reports closing the leaders' messages
        over += ["train.report_message=true", "budget.d_msg=17"]
    cfg = load_config(CI, over)
    algo = HybridPPO(cfg, "hamrl")
    path = export_actor(algo, tmp_path / "plain.npz")  # slopes 0: the values unread
    plain = NumpyActor.load(path)
    with torch.no_grad():
        algo.actor.value_slope.copy_(torch.tensor([0.5, 0.8, 0.6, 0.3]))
    path = export_actor(algo, tmp_path / "actor.npz")
    actor = NumpyActor.load(path)
    assert actor.value_features and actor.value_local
    assert actor.value_neutral == (source == "local_neutral")
    ref = run_episodes(cfg.env, cfg.risk, actor_reference(actor), episodes=2, seed=0, batch=1)
    unread = run_episodes(cfg.env, cfg.risk, actor_reference(plain), episodes=2, seed=0, batch=1)
    assert not np.array_equal(ref["reward"], unread["reward"]), "the values changed nothing"
    sets = [a for o in over for a in ("--set", o)]
    s = Swarm(
        tmp_path / "run",
        ["--episodes", "2", "--no-record", "--policy", "actor", "--no-learn",
         "--checkpoint", str(path), *sets, *PATIENT],
    )  # fmt: skip
    swarms.append(s)
    s.wait(140)
    assert_no_late_views(s.run_dir, cfg.env.n_uavs)
    rows = read_rows(s.run_dir / "metrics.csv")
    assert all(r["missed_actions"] == 0 for r in rows)
    assert_equal_to_inprocess(rows, ref)


@pytest.mark.timeout(150)
def test_sigkill_uav_is_lost_rescued_restarted_and_rejoins(
    tmp_path: Path, swarms: list[Swarm]
) -> None:
    s = Swarm(tmp_path / "run", [*LONG, "--policy", "nntm"])
    swarms.append(s)
    run = "demo"
    s.connect({keys.step(run): "step", keys.ctl(run, "episode"): "ctl"})
    victim: dict[str, Any] = {}

    def pick(tag: str, key: str, msg: Any) -> None:
        # a member (not a leader) with at least 2 tasks queued: it cannot empty its queue
        # before the world notices it is gone (missing actions are standby)
        if (
            victim
            or not isinstance(msg, messages.Step)
            or msg.episode < 1
            or msg.t < 4
            or msg.t > 20
        ):
            return
        own = msg.obs
        cand = [
            i
            for i in range(6)
            if own[i, Q + OwnField.ALIVE] > 0.5
            and own[i, Q + OwnField.IS_LEADER] < 0.5
            and qlen(own[i]) >= 2
        ]
        if cand:
            victim.update(uav=cand[0], episode=msg.episode, t=msg.t)

    Q = queue_obs(s)
    qmax = load_config(s.config).env.q_max

    def qlen(row: np.ndarray) -> int:
        return round(float(row[Q + OwnField.QUEUE_LENGTH]) * qmax)

    s.pump(pick, lambda: bool(victim), 60, "a member UAV with queued tasks")
    uav = victim["uav"]
    old = find_pid(s.config, "uav", uav)
    assert old is not None
    os.kill(old, signal.SIGKILL)

    def rejoined() -> bool:
        return (
            bool(s.episodes)
            and s.episodes[-1]["rejoins"] >= 1
            and s.episodes[-1]["episode"] > victim["episode"]
        )

    s.pump(lambda *_: None, rejoined, 90, "the killed UAV to rejoin")
    new = find_pid(s.config, "uav", uav)
    assert new is not None and new != old
    row = s.episodes[-1]
    assert row["lost_uavs"] >= 1 and row["rescued_tasks"] > 0 and row["rejoins"] >= 1
    # the episode of the kill went on to its end
    ended = [e for e in s.episodes if e["episode"] == victim["episode"]]
    assert ended and ended[0]["steps"] > victim["t"]
    s.interrupt()
    summary = (s.run_dir / "summary.json").read_text()
    assert f'"uav-{uav}": 1' in summary
    log = (s.run_dir / "logs" / "world.log").read_text()
    assert f"uav {uav} lost" in log


def queue_obs(s: Swarm) -> int:
    from sim.obs import ObsLayout

    return ObsLayout.from_config(load_config(s.config).env).queue_obs


@pytest.mark.timeout(180)
def test_sigkill_leader_a_new_leader_sends_the_group_message(
    tmp_path: Path, swarms: list[Swarm]
) -> None:
    s = Swarm(tmp_path / "run", [*LONG, "--policy", "actor", "--no-learn"])
    swarms.append(s)
    run = "demo"
    s.connect({keys.group_msg(run, 0): "msg"}, timeout_s=120)
    seen: list[messages.GroupMsg] = []
    kill: dict[str, Any] = {}

    def collect(tag: str, key: str, msg: Any) -> None:
        if isinstance(msg, messages.GroupMsg):
            seen.append(msg)
            if not kill and msg.episode >= 1 and 3 <= msg.t <= 10 and msg.n > 0:
                pid = find_pid(s.config, "uav", msg.leader)
                assert pid is not None
                os.kill(pid, signal.SIGKILL)
                kill.update(leader=msg.leader, episode=msg.episode, t=msg.t, pid=pid)

    s.pump(collect, lambda: bool(kill), 120, "a message of group 0")

    def after() -> list[messages.GroupMsg]:
        return [m for m in seen if m.episode == kill["episode"] and m.t > kill["t"]]

    def new_leader_sent() -> bool:
        got = [m for m in after() if m.leader != kill["leader"] and m.n > 0]
        return len(got) >= 5

    s.pump(collect, new_leader_sent, 60, "messages from a new leader of group 0")
    msgs = after()
    first_new = next(m for m in msgs if m.leader != kill["leader"])
    assert first_new.t - kill["t"] <= 4, "a new leader took more than a few steps"
    # from then on every step of the episode carries a message from the new leader
    later = [m for m in msgs if m.t >= first_new.t]
    ts = [m.t for m in later]
    assert ts == list(range(first_new.t, first_new.t + len(ts)))
    assert all(m.leader != kill["leader"] and m.n > 0 for m in later)
    s.interrupt()


@pytest.mark.timeout(200)
def test_sigkill_learner_uavs_keep_acting_and_learner_resumes(
    tmp_path: Path, swarms: list[Swarm]
) -> None:
    # every candidate promoted (the gate has its own tests): the learner publishes from its
    # first weights_every updates on
    gate_off = ["--set", "swarm.gate_episodes=0"]
    s = Swarm(
        tmp_path / "run",
        [*LONG, "--policy", "actor", "--set", "swarm.weights_every=5", *gate_off],
    )
    swarms.append(s)
    run = "demo"
    s.connect({keys.ctl(run, "episode"): "ctl"}, timeout_s=150)
    ckpt = s.run_dir / "learner.pt"

    def published() -> bool:
        try:
            stats = json.loads((s.run_dir / "learner.json").read_text())
        except (OSError, ValueError):
            return False
        return int(stats["version"]) >= 1 and int(stats["updates"]) > 0

    def loaded_weights() -> list[Path]:
        return [
            p
            for p in (s.run_dir / "logs").glob("uav-*.log")
            if "loaded actor weights version" in p.read_text(errors="replace")
        ]

    s.pump(
        lambda *_: None,
        lambda: ckpt.exists() and published() and bool(loaded_weights()),
        150,
        "the learner's first weights and checkpoint",
    )
    pid = find_pid(s.config, "learner")
    assert pid is not None
    n_before = len(s.episodes)
    os.kill(pid, signal.SIGKILL)
    log = s.run_dir / "logs" / "learner.log"

    def resumed_and_going() -> bool:
        return (
            "learner resumed from" in log.read_text(errors="replace")
            and len(s.episodes) >= n_before + 3
        )

    s.pump(lambda *_: None, resumed_and_going, 150, "the learner to resume")
    after = s.episodes[n_before:]
    # the UAVs kept acting while the learner was down and after its restart
    assert sum(int(e["missed_actions"]) for e in after) <= 3
    assert all(e["steps"] > 0 for e in after)
    new = find_pid(s.config, "learner")
    assert new is not None and new != pid
    s.interrupt()
    assert '"learner": 1' in (s.run_dir / "summary.json").read_text()
    text = log.read_text(errors="replace")
    assert "Traceback" not in text, text[-3000:]
    resumed = re.search(r"learner resumed from .*: (\d+) updates, version (\d+)", text)
    assert resumed is not None and int(resumed[1]) > 0 and int(resumed[2]) >= 1


@pytest.mark.timeout(120)
def test_ctrl_c_stops_everything_and_the_recording_is_complete(
    tmp_path: Path, swarms: list[Swarm]
) -> None:
    from replay.info import summarise

    s = Swarm(
        tmp_path / "run", ["--set", "env.horizon=40", "--episodes", "400", "--policy", "nntm"]
    )
    swarms.append(s)
    s.connect({keys.ctl("demo", "episode"): "ctl"})
    s.pump(lambda *_: None, lambda: len(s.episodes) >= 2, 60, "two episodes")
    children = children_of_run(s.config)
    assert len(children) == 8  # world, 6 UAVs, recorder
    # the launcher gives its children STOP_GRACE_S, then writes the summary (the references run
    # in-process on the episodes' seeds) and its plots: 4.4 s in all on the idle machine, over
    # 12 s once under the full suite's load, so the bound leaves room for that
    rc = s.interrupt(timeout_s=STOP_GRACE_S + 20.0)
    assert rc == 130
    # every child is gone once the launcher is (it waits at most 10 s for them)
    deadline = time.monotonic() + 2.0
    while children_of_run(s.config) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert children_of_run(s.config) == {}
    report = summarise(s.run_dir / "traffic.mcap")
    assert report["complete"], report["damage"]
    steps = [t for t in report["topics"] if t.endswith("/world/step")]
    assert steps and report["topics"][steps[0]]["count"] >= 2 * 40
    assert report["undecodable_steps"] == 0
    assert '"interrupted": true' in (s.run_dir / "summary.json").read_text()
