"""Conformance checks any ``learner.base.Algorithm`` can run: masks, exact resume, learning."""

from __future__ import annotations

import copy
import dataclasses
import io
from collections.abc import Callable

import numpy as np
import torch

from configs.run import RunConfig
from learner.base import Algorithm
from sim.env import BatchEnv
from sim.evaluate import Policy, run_episodes
from sim.policies import make_policy

HELD_OUT_EPISODES = 32


def assert_legal(actions: np.ndarray, mask: np.ndarray, where: str) -> None:
    """Every action is in range and allowed by ``mask``; the message names the first offender."""
    assert actions.shape == mask.shape[:2], f"{where}: actions {actions.shape} vs mask {mask.shape}"
    assert actions.dtype.kind == "i", f"{where}: actions have dtype {actions.dtype}, need integers"
    ok = np.take_along_axis(mask, actions[..., None].clip(0, mask.shape[2] - 1), 2)[..., 0]
    ok &= (actions >= 0) & (actions < mask.shape[2])
    if not ok.all():
        b, i = np.argwhere(~ok)[0]
        raise AssertionError(
            f"{where}: episode {b} agent {i} chose action {actions[b, i]}, which its mask forbids "
            "(masked logits must be -1e10 before argmax and before sampling)"
        )


def check_training_masks(algo: Algorithm, iterations: int) -> None:
    """Wrap the algorithm's own training env so every action it steps is checked."""
    env = getattr(algo, "env", None)
    assert env is not None, "the algorithm must keep its training BatchEnv as .env"
    step = env.step

    def checked_step(actions: np.ndarray):  # type: ignore[no-untyped-def]
        assert_legal(np.asarray(actions), env.action_mask(), "training")
        return step(actions)

    env.step = checked_step  # type: ignore[method-assign]
    try:
        for _ in range(iterations):
            algo.iterate()
    finally:
        del env.step


def check_eval_masks(algo: Algorithm, cfg: RunConfig, seed: int = 7) -> None:
    """Deterministic and stochastic actions respect random, very restrictive masks."""
    from sim.env import BatchEnv

    env = BatchEnv(cfg.env, cfg.risk, batch=8)
    obs = env.reset(seed)
    rng = np.random.default_rng(seed)
    for keep in (0.0, 0.1, 0.5):
        mask = rng.random(obs.action_mask.shape) < keep
        mask[..., 0] = True
        restricted = dataclasses.replace(obs, action_mask=mask)
        for deterministic in (True, False):
            actions = algo.act(env, restricted, deterministic=deterministic)
            assert_legal(actions, mask, f"act(deterministic={deterministic}, keep={keep})")


def roundtrip(state: dict) -> dict:
    """Through torch.save / torch.load(weights_only=True): a checkpoint holds only plain data."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


def check_resume(make: Callable[[], Algorithm], before: int, after: int) -> None:
    """Save after ``before`` iterations; a fresh algorithm loading it continues identically."""
    original = make()
    for _ in range(before):
        original.iterate()
    state = roundtrip(copy.deepcopy(original.state_dict()))
    expected = [original.iterate() for _ in range(after)]
    resumed = make()
    resumed.load_state_dict(state)
    got = [resumed.iterate() for _ in range(after)]
    assert got == expected, f"resumed statistics differ:\n{got}\nvs\n{expected}"
    for (name, a), (_, b) in zip(
        _tensors(original.state_dict()), _tensors(resumed.state_dict()), strict=True
    ):
        assert torch.equal(a, b), f"after resuming, {name} differs"


def _tensors(state: object, prefix: str = "") -> list[tuple[str, torch.Tensor]]:
    if isinstance(state, torch.Tensor):
        return [(prefix, state)]
    if isinstance(state, dict):
        return [t for k, v in state.items() for t in _tensors(v, f"{prefix}.{k}")]
    if isinstance(state, list | tuple):
        return [t for k, v in enumerate(state) for t in _tensors(v, f"{prefix}[{k}]")]
    return []


def held_out_reward(cfg: RunConfig, policy: Callable) -> float:  # type: ignore[type-arg]
    """Mean episode reward over the held-out evaluation seeds."""
    df = run_episodes(cfg.env, cfg.risk, policy, HELD_OUT_EPISODES, cfg.train.eval_seed)
    return float(df["reward"].mean())


def random_reward(cfg: RunConfig) -> float:
    return held_out_reward(cfg, make_policy("random", seed=0))


def check_same_actions(algo: Algorithm, policy: Policy, cfg: RunConfig, seed: int) -> None:
    """``policy`` (e.g. the exported numpy actor) takes ``algo``'s greedy actions at every step of
    6 episodes from ``seed``, each on its own copy of the environment."""
    env_t, env_n = (BatchEnv(cfg.env, cfg.risk, batch=6) for _ in range(2))
    obs_t, obs_n = env_t.reset(seed), env_n.reset(seed)
    assert env_t.state is not None
    for _ in range(cfg.env.horizon):
        a_t = algo.act(env_t, obs_t, deterministic=True)
        a_n = policy(env_n, obs_n)
        np.testing.assert_array_equal(a_t, a_n)
        obs_t, *_ = env_t.step(a_t)
        obs_n, *_ = env_n.step(a_n)
        if env_t.state.done.all():
            break
