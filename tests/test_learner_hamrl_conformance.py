"""HAMRL, HAMA and the ablations pass the shared learner conformance checks."""

from __future__ import annotations

import pytest
from learner_conformance import check_eval_masks, check_resume, check_training_masks

from agents.config import load_config, replace
from learner.hamrl import VARIANTS, HybridAC

CFG = replace(load_config("configs/ci.toml"), train={"n_envs": 2, "warmup_steps": 40})


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_masks(variant: str) -> None:
    check_training_masks(HybridAC(CFG, variant), iterations=2)
    check_eval_masks(HybridAC(CFG, variant), CFG)


@pytest.mark.parametrize("variant", ["hamrl", "hama"])
def test_resume(variant: str) -> None:
    check_resume(lambda: HybridAC(CFG, variant), before=2, after=1)
