"""The shipped-actor policy (numpy, messages under the budget) equals the torch learner's argmax."""

from __future__ import annotations

from pathlib import Path

import pytest
from learner_conformance import check_same_actions

from configs.errors import ConfigError
from configs.run import load_config, replace
from learner.export import export_actor
from learner.hybrid_ppo import HybridPPO
from learner.runtime.actor import NumpyActor
from learner.runtime.policy import NumpyPolicy


@pytest.mark.parametrize(
    ("variant", "budget"),
    [
        ("hamrl", {}),
        ("hamrl", {"inter_bytes_per_s": 300.0, "policy": "skip"}),
        ("hamrl", {"inter_bytes_per_s": 300.0, "policy": "degrade"}),
        ("hama", {}),
        ("hamrl_nomsg", {}),
    ],
)
def test_numpy_policy_equals_torch_actor(tmp_path: Path, variant: str, budget: dict) -> None:
    cfg = replace(load_config("configs/ci.toml"), train={"n_envs": 4}, budget=budget)
    algo = HybridPPO(cfg, variant)
    algo.iterate()  # move the weights off their initial values
    policy = NumpyPolicy(NumpyActor.load(export_actor(algo, tmp_path / "a.npz")), cfg.budget)
    check_same_actions(algo, policy, cfg, 11)


def test_wrong_shape_is_one_line(tmp_path: Path) -> None:
    cfg = replace(load_config("configs/ci.toml"), train={"n_envs": 2})
    policy = NumpyPolicy(
        NumpyActor.load(export_actor(HybridPPO(cfg, "hamrl"), tmp_path / "a.npz")), cfg.budget
    )
    with pytest.raises(ConfigError, match=r"trained for 6 UAVs in 2 groups .* this config has 50"):
        policy.check(50, 10, (5,) * 10)
