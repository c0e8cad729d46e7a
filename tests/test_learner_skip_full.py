"""``meta.skip_full``: a shipped actor sends no task to a UAV whose queue, as it knows it, is full.

Episode 5,000,002 of the paper setting starts UAV 45 with 104 tasks (``Q_max`` = 64): every send
to it fails (the task stays, the cost is paid). The report-values ``models/paper-hamrl-values``
reads that UAV's load (17x ``H_cap``, far outside what it was trained on) as a receiver and sends
to it all episode long.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from configs.run import load_config
from learner.runtime.policy import NumpyPolicy, load_shipped
from sim.env import BatchEnv
from sim.evaluate import run_episodes

FOLDER = "models/paper-hamrl-values"
SEED, FULL_UAV = 5_000_002, 45


def first_step(skip: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(actions [N], logits [N, N+1], full sends [N, N+1], queue lengths [N]) at t = 0."""
    shipped = load_shipped(FOLDER)
    shipped.actor.skip_full = skip
    cfg = load_config(f"{FOLDER}/config.toml")
    policy = NumpyPolicy(shipped.actor, cfg.budget)
    env = BatchEnv(cfg.env, cfg.risk, batch=1)
    obs = env.reset([SEED])
    assert env.state is not None
    owner = env.state.owner[0]
    qlen = np.bincount(owner[owner >= 0], minlength=env.N)
    actor = shipped.actor
    args = policy.inputs(env, obs)
    logits = actor.logits(*args)[0]
    p = actor.split(obs.flat)
    msgs = np.broadcast_to(args[2], (1, env.N, *args[2].shape[2:]))  # each agent's received
    full = actor.full_sends(p, msgs, actor.action_kinds(p))[0]
    return np.asarray(actor.act(*args))[0], logits, full, qlen


def test_full_sends_are_the_sends_to_a_queue_of_q_max_and_only_they_are_masked() -> None:
    cfg = load_config(f"{FOLDER}/config.toml")
    plain, logits, full, qlen = first_step(False)
    skip, logits_skip, full_skip, _ = first_step(True)
    assert qlen[FULL_UAV] > cfg.env.q_max and (qlen > cfg.env.q_max).sum() == 1
    N = len(qlen)
    # every agent that knows UAV 45's queue (its mates; the others from its leader's report)
    # marks the send to it as full, and nothing else
    np.testing.assert_array_equal(full, full_skip)
    want = np.zeros((N, N + 1), bool)
    want[:, FULL_UAV + 1] = True
    want[FULL_UAV, FULL_UAV + 1] = False  # its own "execute"
    np.testing.assert_array_equal(full, want)
    assert (plain == FULL_UAV + 1).sum() >= 5, "the case this guards against is gone"
    assert not (skip == FULL_UAV + 1).any()
    np.testing.assert_array_equal(logits[~full], logits_skip[~full])  # the rest untouched
    assert (logits_skip[full] < -1e9).all()


@pytest.mark.parametrize(("skip", "failed_at_most"), [(False, None), (True, 0)])
def test_the_episode_keeps_its_reward_when_sends_to_full_queues_are_skipped(
    skip: bool, failed_at_most: int | None
) -> None:
    shipped = load_shipped(FOLDER)
    shipped.actor.skip_full = skip
    cfg = load_config(f"{FOLDER}/config.toml")
    ep = run_episodes(cfg.env, cfg.risk, NumpyPolicy(shipped.actor, cfg.budget), 1, SEED)
    failed, reward = float(ep["migrations_failed"].iloc[0]), float(ep["reward"].iloc[0])
    if failed_at_most is None:  # without: hundreds of failed sends, a negative reward
        assert failed > 300 and reward < 0
    else:
        assert failed <= failed_at_most and reward > 500


def test_eval_skip_full_overrides_the_file_and_is_refused_for_a_flat_actor(capsys) -> None:
    """``hamrl eval --skip-full off|on`` decodes the shipped actor with or without the rule (its
    file says on); MAAC's actor has no reports to read: a one-line error."""
    from agents.cli import main as hamrl

    assert load_shipped(FOLDER).actor.skip_full, "the shipped paper-hamrl-values skips full queues"
    rewards = {}
    for flag in ("off", "on"):
        rc = hamrl(["eval", "--checkpoint", FOLDER, "--episodes", "1", "--seed", str(SEED),
                    "--skip-full", flag, "--json", "--no-progress"])  # fmt: skip
        assert rc == 0
        last = capsys.readouterr().out.strip().splitlines()[-1]
        rewards[flag] = float(json.loads(last)["reward"])
    assert rewards["off"] < 0 < 500 < rewards["on"]
    rc = hamrl(["eval", "--checkpoint", "models/paper-maac", "--episodes", "1", "--skip-full",
                "on", "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and "--skip-full" in err[0] and "maac" in err[0]
