"""The reference policies a user runs (``POLICIES``: NNTM, the "pays" rules, the horizon rule,
risk threshold, always-execute, random and the full-information planner) and ``make_policy``,
which builds them and the research rules (``sim.policies.research.RESEARCH_POLICIES``); the
bounds are in ``sim.policies.bound``."""

from __future__ import annotations

from collections.abc import Callable

from sim.errors import SimError
from sim.evaluate import Policy
from sim.policies.research import RESEARCH_POLICIES, nntm_groups, standby, value_rule
from sim.policies.rules import (
    HORIZON_FRAC,
    RandomLegal,
    always_execute,
    exec_if_pays,
    execution_pays,
    group_offers,
    horizon_room,
    nntm,
    nntm_horizon,
    nntm_horizon_targets,
    nntm_pays,
    nntm_targets,
    risk_threshold,
)

__all__ = [
    "HORIZON_FRAC",
    "POLICIES",
    "RESEARCH_POLICIES",
    "RandomLegal",
    "always_execute",
    "exec_if_pays",
    "execution_pays",
    "group_offers",
    "horizon_room",
    "make_policy",
    "nntm",
    "nntm_groups",
    "nntm_horizon",
    "nntm_horizon_targets",
    "nntm_pays",
    "nntm_targets",
    "risk_threshold",
    "standby",
    "value_rule",
]


def _planner(seed: int) -> Policy:
    from sim.policies.planner_reward import RewardPlanner

    return RewardPlanner()


POLICIES: dict[str, Callable[[int], Policy]] = {
    "nntm": lambda seed: nntm,
    "exec_if_pays": lambda seed: exec_if_pays,
    "nntm_pays": lambda seed: nntm_pays,
    "nntm_horizon": lambda seed: nntm_horizon,
    "risk_threshold": lambda seed: risk_threshold,
    "always_execute": lambda seed: always_execute,
    "random": RandomLegal,
    "planner": _planner,
}
"""name -> factory(seed) of each reference policy (``configs.run.POLICY_NAMES``, in this order);
the planner is centralised."""


def make_policy(name: str, seed: int = 0) -> Policy:
    """The policy called ``name`` (a reference or a research rule); an unknown name is a
    one-line error listing the allowed ones."""
    factory = POLICIES.get(name) or RESEARCH_POLICIES.get(name)
    if factory is None:
        raise SimError(
            f"unknown policy {name!r}: allowed {', '.join(POLICIES)} (research rules:"
            f" {', '.join(RESEARCH_POLICIES)})"
        )
    return factory(seed)
