"""``train.value_features`` for MAPPO and MAAC (``learner.flat_values``): the same value inputs as
the hybrids, trained, exported and run by numpy alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from learner_conformance import check_resume, check_same_actions

from configs.errors import ConfigError
from configs.run import RunConfig, load_config, replace
from learner.base import Algorithm
from learner.export import export_actor
from learner.maac import Maac
from learner.mappo import Mappo
from learner.policy_ops import masked_logits
from learner.runtime.flat import FlatActor
from learner.runtime.policy import NumpyPolicy, load_actor
from sim.env import BatchEnv
from sim.policies import value_rule

VALUES = {"value_features": True, "value_source": "local", "value_gain": 16.0, "value_clip": 100.0}
CFG = replace(load_config("configs/ci.toml"), train={"n_envs": 4, "warmup_steps": 0, **VALUES})
SLOPES = torch.tensor([0.02, 0.05, 0.03, 0.01])  # off zero, so that the values move the argmax


def learner(name: str, cfg: RunConfig = CFG) -> Mappo | Maac:
    return Mappo(cfg) if name == "mappo" else Maac(replace(cfg, maac={"n_step": 1}))


def slopes_of(algo: Mappo | Maac) -> list[torch.Tensor]:
    """Every copy of the value slopes a learner holds (MAAC: policy and target)."""
    if isinstance(algo, Mappo):
        assert algo.values is not None
        return [algo.values.slope]
    nets = (algo.policy, algo.target_policy)
    return [net.values.slope for net in nets if net.values is not None]


@pytest.mark.parametrize("name", ["mappo", "maac"])
def test_slopes_are_learnt_and_the_export_reads_them(name: str, tmp_path: Path) -> None:
    algo = learner(name)
    assert all(torch.equal(s, torch.zeros(4)) for s in slopes_of(algo))
    algo.iterate()
    assert slopes_of(algo)[0].abs().sum() > 0, "the policy's slopes did not move"
    with torch.no_grad():
        for s in slopes_of(algo):
            s.copy_(SLOPES)
    actor = load_actor(export_actor(algo, tmp_path / "actor.npz"))
    assert isinstance(actor, FlatActor) and actor.value_features and actor.value_local
    np.testing.assert_allclose(actor.p["value_slope"], SLOPES.numpy())
    assert actor.value_gain == 16.0 and actor.value_clip == 100.0
    check_same_actions(algo, NumpyPolicy(actor, CFG.budget), CFG, 7)


@pytest.mark.parametrize("name", ["mappo", "maac"])
def test_value_logits_are_gain_slope_value(name: str, tmp_path: Path) -> None:
    """The numpy logits equal torch's, and differ from the value-blind ones by exactly
    ``gain * slope[type] * value``."""
    algo = learner(name)
    with torch.no_grad():
        for s in slopes_of(algo):
            s.copy_(SLOPES)
    actor = load_actor(export_actor(algo, tmp_path / "actor.npz"))
    assert isinstance(actor, FlatActor)
    env = BatchEnv(CFG.env, CFG.risk, batch=3, auto_reset=False)
    obs = env.reset([4, 5, 6])
    for _ in range(3):
        obs, *_ = env.step(algo.act(env, obs))
    vfeat = value_rule(100.0, False, local=True).features(env, obs)
    assert (np.abs(vfeat) > 0).any()
    flat, legal = obs.flat, obs.action_mask
    x, m = torch.from_numpy(flat), torch.from_numpy(np.ascontiguousarray(legal))
    v = torch.from_numpy(vfeat.astype(np.float32))
    with torch.no_grad():
        if isinstance(algo, Mappo):
            want = masked_logits(algo.policy_logits(x, v), m).numpy()
        else:
            want = algo.policy_logits(x, m, v).numpy()
    got = actor.logits(flat, legal, vfeat=vfeat)
    assert np.abs(np.where(legal, got - want, 0.0)).max() < 1e-3
    blind = actor.logits(flat, legal, vfeat=np.zeros_like(vfeat))
    expected = 16.0 * SLOPES.numpy()[actor.action_type] * vfeat
    assert np.abs(np.where(legal, got - blind - expected, 0.0)).max() < 1e-3
    with pytest.raises(ValueError, match="reads the actions' values"):
        actor.logits(flat, legal)


def test_maac_replay_holds_the_values_at_both_observations() -> None:
    """Every stored next observation that is not terminal carries the values that the same
    observation has where it is stored as a transition's first."""
    algo = learner("maac")
    algo.iterate()
    data, n = algo.buffer.data, algo.buffer.size
    first = {data["obs"][k].tobytes(): data["vfeat"][k] for k in range(n)}
    checked = 0
    for k in range(n):
        if data["discount"][k] == 0:
            continue
        key = data["next_obs"][k].tobytes()
        if key in first:
            np.testing.assert_array_equal(data["next_vfeat"][k], first[key])
            checked += 1
    assert checked > n // 2
    assert np.abs(data["vfeat"][:n]).max() > 0


@pytest.mark.parametrize("name", ["mappo", "maac"])
def test_state_dict_round_trip_resumes_identically(name: str) -> None:
    check_resume(lambda: learner(name), before=1, after=1)


@pytest.mark.parametrize("algo", ["mappo", "maac"])
def test_flat_learners_refuse_report_values(algo: str) -> None:
    with pytest.raises(ConfigError, match=r"train.value_source.*mappo or maac"):
        replace(CFG, train={"algo": algo, "value_source": "reports", "report_message": True})


def test_a_flat_actor_without_values_is_unchanged(tmp_path: Path) -> None:
    plain: Algorithm = Mappo(replace(CFG, train={"value_features": False}))
    actor = load_actor(export_actor(plain, tmp_path / "a.npz"))
    assert isinstance(actor, FlatActor) and not actor.value_features
    with np.load(tmp_path / "a.npz") as data:
        assert not any(k.startswith("meta.value") or k == "p.value_slope" for k in data.files)
