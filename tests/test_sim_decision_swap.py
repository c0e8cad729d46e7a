"""``sim.policies.decision_swap`` and ``hamrl eval --gap-to``: a policy with one kind of its
disagreements with a teacher swapped for the teacher's actions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents.cli import main as hamrl
from configs.env import EnvConfig, RiskConfig
from sim.errors import SimError
from sim.evaluate import run_episodes
from sim.policies import make_policy
from sim.policies.decision_swap import KINDS, SwapPolicy, disagreements

SMALL = EnvConfig(n_uavs=9, n_groups=3, n_tasks=90, horizon=15)


def test_the_kinds_split_every_disagreement() -> None:
    # actions: 0 standby, i + 1 agent i executes, any other j + 1 a migration to UAV j
    mine = np.array([[1, 0, 3, 5, 2, 6]])
    theirs = np.array([[3, 4, 0, 1, 5, 6]])
    got = disagreements(mine, theirs)
    assert got["under"].tolist() == [[True, True, False, False, False, False]]
    assert got["over"].tolist() == [[False, False, False, False, True, False]]
    assert got["receiver"].tolist() == [[False, False, False, True, False, False]]
    assert got["timing"].tolist() == [[False, False, True, False, False, False]]
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = rng.integers(0, 7, size=(2, 4, 6))
        masks = np.stack([m for m in disagreements(a, b).values()])
        assert (masks.sum(0) <= 1).all()  # disjoint
        np.testing.assert_array_equal(masks.any(0), a != b)  # and they cover every one


@pytest.mark.parametrize("kinds", [(), KINDS])
def test_swapping_no_kind_is_the_policy_and_every_kind_the_teacher(kinds: tuple[str, ...]) -> None:
    risk = RiskConfig()
    swap = SwapPolicy(make_policy("nntm"), make_policy("dp_sends_all"), kinds)
    got = run_episodes(SMALL, risk, swap, 3, 11)
    want = run_episodes(SMALL, risk, make_policy("dp_sends_all" if kinds else "nntm"), 3, 11)
    np.testing.assert_allclose(got["reward"], want["reward"])
    assert (swap.swapped > 0) == bool(kinds)


def test_one_kind_swaps_only_that_kind() -> None:
    risk = RiskConfig()
    rewards = {}
    for kind in KINDS:
        swap = SwapPolicy(make_policy("nntm"), make_policy("dp_sends_all"), [kind])
        rewards[kind] = run_episodes(SMALL, risk, swap, 2, 11)["reward"].mean()
        assert swap.swapped > 0
    assert len(set(rewards.values())) == len(KINDS)
    with pytest.raises(SimError, match="under | over"):
        SwapPolicy(make_policy("nntm"), make_policy("nntm"), ["sends"])


def test_eval_gap_to_prints_each_kind(capsys) -> None:
    rc = hamrl(["eval", "--checkpoint", "models/demo-hamrl", "--episodes", "2", "--seed",
                "2000000", "--gap-to", "dp_sends_all", "--json", "--no-progress"])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(out[-1])
    gap = figures["gap_to"]
    assert gap["teacher"] == "dp_sends_all"
    for kind in KINDS:
        assert gap[kind]["recovered"] == pytest.approx(gap[kind]["reward"] - figures["reward"])
        assert any(f"with its {kind} decisions from dp_sends_all" in line for line in out)
    rc = hamrl(["eval", "--checkpoint", "models/demo-hamrl", "--gap-to", "nosuch", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and "nosuch" in err[0]
