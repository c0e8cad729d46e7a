"""A UAV's one-row decision (``RowValues``, ``RowActor``) is the batched actor's, bit for bit.

The batched ``NumpyActor`` and ``LocalValues`` are what ``hamrl eval`` runs and what every figure
was measured with; ``agents.actor_adapter.ActorAdapter`` runs their one-row forms in the swarm.
On the rows of real episodes (``tests/uav_decisions.py``) every shipped actor must choose the
same action both ways, the values and logits must be the same floats, and the actions must be
the ones recorded in ``tests/data/uav_decisions.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from uav_decisions import (
    FIXTURE,
    actor_digest,
    episode_steps,
    shipped_actors,
    shipped_config,
    unpack,
)

from agents.actor_adapter import ActorAdapter
from configs.run import load_config
from learner.runtime.actor import NumpyActor
from learner.runtime.policy import load_shipped
from learner.runtime.row_actor import RowActor
from sim.env import BatchEnv
from sim.obs import OwnField
from sim.policies import make_policy
from sim.values.local_values import LocalValues, exact_reports
from sim.values.queue_dp import queue_values
from sim.values.row_values import RowValues, shared_risk_values

REWRITE = "rewrite it with `.venv/bin/python tests/uav_decisions.py` after a deliberate change"
BITWISE_EVERY = 5  # every 5th row also compares the values and the logits as floats


def _same_floats(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.slow
@pytest.mark.parametrize("folder", shipped_actors(), ids=lambda f: f.name)
def test_one_row_decisions_are_the_batched_actors(folder: Path) -> None:
    """Every row of the episodes: the adapter's action (the leader's message first, as a UAV
    sends it) is the batched actor's; every 5th row its values and logits are the one-row
    ``LocalValues.rows`` and ``NumpyActor.logits``' floats."""
    actor = load_shipped(folder).actor
    assert isinstance(actor, NumpyActor)
    cfg = shipped_config(folder)
    in_swarm = not actor.value_features or actor.value_local  # the rule's values: eval only
    adapter = ActorAdapter(cfg, str(folder / "actor.npz")) if in_swarm else None
    row_actor = RowActor(actor)
    leader_col = cfg.env.queue_obs + OwnField.IS_LEADER
    chosen, digests, compared = [], [], 0
    for step in episode_steps(folder):
        digests.append(step.digest())
        B, N = step.mask.shape[:2]
        for b in range(B):
            msgs, ages = step.msgs[b], step.ages[b]
            avail, held = ages >= 0, np.maximum(ages, 0)
            for i in range(N):
                row, mask = step.flat[b, i], step.mask[b, i]
                where = f"{folder.name}, episode {b}, t {len(digests) - 1}, uav {i}"
                if row[leader_col] > 0.5 and adapter is not None:
                    sent = adapter.message(row)
                    raw, _ = actor.leader_message(row)
                    assert _same_floats(sent, raw), f"{where}: the leader's message differs"
                vfeat = None if step.vfeat is None else step.vfeat[b, i]
                if adapter is not None:
                    action = adapter.act(row, i, msgs, ages, mask)
                else:
                    action = row_actor.act(row, mask, msgs, avail, held, vfeat)
                assert action == step.actions[b, i], (
                    f"{where}: the UAV's one-row decision chose {action}, the batched actor "
                    f"{step.actions[b, i]}: learner/runtime/row_actor.py or "
                    "sim/values/row_values.py no longer computes the batched floats"
                )
                chosen.append(action)
                if adapter is None or (b * N + i) % BITWISE_EVERY:
                    continue
                compared += 1
                if adapter.values is not None:
                    assert adapter.row_values is not None
                    rep = adapter.values.reports
                    ref = adapter.values.rows(
                        row[None], np.array([i]), mask[None],
                        msgs=msgs[None] if rep else None, avail=avail[None] if rep else None,
                    )[0]  # fmt: skip
                    vfeat = adapter.row_values(row, i, mask, msgs, avail)
                    assert _same_floats(vfeat, ref), f"{where}: RowValues != LocalValues.rows"
                logits, _ = row_actor.logits(row, mask, msgs, avail, held, vfeat)
                ref = actor.logits(row, mask, msgs, avail, held, vfeat)
                assert _same_floats(logits, ref), f"{where}: RowActor.logits != NumpyActor's"
    assert compared > 100
    fixture = json.loads(FIXTURE.read_text())["models"].get(folder.name)
    assert fixture is not None, f"{FIXTURE.name} has no actions of {folder.name}: {REWRITE}"
    assert fixture["actor"] == actor_digest(folder), (
        f"models/{folder.name}/actor.npz is not the actor {FIXTURE.name} recorded: {REWRITE}"
    )
    recorded = unpack(fixture["actions"])
    assert recorded.size == len(chosen) == fixture["rows"]
    differ = np.nonzero(recorded != np.asarray(chosen))[0]
    if differ.size:
        per_step = len(chosen) // len(digests)
        first = int(differ[0]) // per_step
        rows_same = digests[first] == fixture["steps"][first]
        raise AssertionError(
            f"{folder.name}: {differ.size} of {len(chosen)} actions differ from {FIXTURE.name}, "
            f"the first at step {first}, whose rows are "
            + ("the recorded ones: the actor's arithmetic changed" if rows_same else
               "not the recorded ones: the simulator (or an earlier action) changed")
            + f"; {REWRITE}"
        )  # fmt: skip


def test_fixture_covers_at_least_10000_rows_of_every_shipped_actor() -> None:
    models = json.loads(FIXTURE.read_text())["models"]
    names = {f.name for f in shipped_actors()}
    assert names <= set(models), f"{FIXTURE.name} lacks {sorted(names - set(models))}: {REWRITE}"
    assert sum(models[n]["rows"] for n in names) >= 10_000


@pytest.mark.parametrize(
    "options",
    [{}, {"reports": True}, {"neutral": True}, {"log": True, "clip": 3.0}],
    ids=["local", "reports", "local_neutral", "log"],
)
def test_row_values_are_local_values_rows(options: dict[str, object]) -> None:
    """configs/ci.toml, episodes of the dp_reports rule: every agent's ``RowValues`` are its
    one-row ``LocalValues.rows``, float for float, with the exact reports as its messages."""
    cfg = load_config("configs/ci.toml")
    env = BatchEnv(cfg.env, cfg.risk, batch=3, auto_reset=False)
    obs = env.reset([5, 6, 7])
    clip = float(options.pop("clip", 100.0))  # type: ignore[arg-type]
    values = LocalValues(cfg.env, cfg.risk, clip=clip, series=env.series, **options)  # type: ignore[arg-type]
    one = RowValues(values)
    rule = make_policy("dp_reports", 0)
    compared = 0
    for _ in range(cfg.env.horizon):
        rep, has = exact_reports(obs.flat, obs.leader, values.layout)
        msgs = rep.reshape(*rep.shape[:2], -1)
        for b, i in np.ndindex(*obs.action_mask.shape[:2]):
            row, mask = obs.flat[b, i], obs.action_mask[b, i]
            kw = {"msgs": msgs[b][None], "avail": has[b][None]} if values.reports else {}
            ref = values.rows(row[None], np.array([i]), mask[None], **kw)[0]
            got = one(row, i, mask, msgs[b], has[b])
            assert _same_floats(got, ref), f"episode {b}, uav {i}: {got} != {ref}"
            compared += int(np.isfinite(ref).sum())
        obs, _, done, _ = env.step(rule(env, obs))
        if done.all():
            break
    assert compared > 1000


@given(
    queues=st.integers(1, 12),
    steps=st.integers(1, 12),
    seed=st.integers(0, 2**32 - 1),
)
def test_shared_risk_dp_is_queue_values(queues: int, steps: int, seed: int) -> None:
    """``shared_risk_values`` is ``queue_values``' value now, a step on and execute gain, with
    empty queues, speed-limited heads, overloads and an infinite (past-horizon) last risk."""
    rng = np.random.default_rng(seed)
    lens = rng.integers(0, steps + 2, queues)
    works = np.where(
        np.arange(steps + 1)[None, :] < lens[:, None],
        np.round(rng.uniform(0.5, 8, (queues, steps + 1)), 1), 0.0,
    )  # fmt: skip
    works = np.sort(np.where(works > 0, works, np.inf), axis=1)
    works = np.where(np.isfinite(works), works, 0.0)
    load = works.sum(1) + rng.choice([0.0, 5.0, 30.0], queues)
    speed = rng.integers(1, 4, queues).astype(float)
    risk = rng.uniform(0, 1, steps)
    if steps > 1 and rng.random() < 0.3:
        risk[-1] = np.inf
    ref = queue_values(works, load, speed, np.broadcast_to(risk, (queues, steps)), 1.0, 0.5, 20.0)
    now, later, gain = shared_risk_values(works, load, speed, risk, 1.0, 0.5, 20.0)
    assert _same_floats(now, ref.value_from[:, 0])
    assert _same_floats(later, ref.value_from[:, 1])
    assert _same_floats(gain, ref.execute_gain)
