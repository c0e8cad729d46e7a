"""``train.value_features`` for the flat learners (MAPPO, MAAC): the actions' values as inputs.

The hybrids' extension (``learner.networks``, ``value_logits``) carried over to a flat actor: every
action's logit gains ``value_gain * slope[type] * f_a``, ``f_a`` the action's value in reward
units as the values' rule gives it (``sim.policies.value_rule``), the four slopes (standby,
execute, intra-, inter-group) learnt from 0, so the first policy is the plain one. MAPPO and MAAC
send no messages, so their values come from the agent's own observation row
(``train.value_source = "local"`` or ``"local_neutral"``, ``sim.values.local_values``) or from the
``dp_sends_all`` rule (``"rule"``, ``hamrl eval`` only); ``"reports"`` needs the leaders'
messages and is refused for them by the config. The same arithmetic runs in numpy in
``learner.runtime.flat.FlatActor``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from configs.train import TrainConfig
from learner.runtime.flat import action_types
from sim.values.value_sends import FEATURE_CLIP, encode_value

if TYPE_CHECKING:
    from sim.env import BatchEnv
    from sim.obs import Observation

N_TYPES = 4  # standby, execute, intra-group, inter-group (``learner.runtime.flat.action_types``)


class FlatValues(nn.Module):
    """The value slopes of a flat actor and the rule whose values it reads."""

    kind: torch.Tensor

    def __init__(self, tc: TrainConfig, sizes: tuple[int, ...]) -> None:
        super().__init__()
        from sim.policies import value_rule

        self.gain, self.clip = float(tc.value_gain), float(tc.value_clip)
        self.local = tc.value_source != "rule"
        self.neutral = tc.value_source == "local_neutral"
        self.slope = nn.Parameter(torch.zeros(N_TYPES))
        self.register_buffer("kind", torch.as_tensor(action_types(sizes)), persistent=False)
        self.rule = value_rule(self.clip, local=self.local, neutral=self.neutral)
        self.bound = float(encode_value(self.clip, self.clip, False))  # the largest value read

    def features(self, env: BatchEnv, obs: Observation) -> torch.Tensor:
        """``[B, N, N+1]`` the actions' values at ``obs`` (float32), as the actor reads them."""
        return torch.from_numpy(np.asarray(self.rule.features(env, obs), np.float32))

    def forward(self, vfeat: torch.Tensor) -> torch.Tensor:
        """``value_gain * slope[type] * vfeat`` ``[..., N, N+1]`` (absolute action order)."""
        return self.gain * self.slope[self.kind] * vfeat

    def export(self) -> dict[str, np.ndarray]:
        """The ``meta.value_*`` fields and ``p.value_slope`` of an exported flat actor."""
        from learner.export import value_meta

        return {
            **value_meta(self.gain, self.clip, self.local, self.neutral),
            "p.value_slope": self.slope.detach().numpy().astype(np.float32),
        }


VALUE_SUMMARY = 2
"""``train.value_features``: the value net also reads each agent's execute value and its best
send's value (``value_inputs``)."""


def value_inputs(
    flat: torch.Tensor, vfeat: torch.Tensor | None, bound: float = FEATURE_CLIP
) -> torch.Tensor:
    """The value net's input ``[..., N, D (+ 2)]``: the flat observation, and with the actions'
    values ``vfeat [..., N, N+1]`` the agent's execute value and its best send's value (over
    ``bound``, the largest encoded value: ``encode_value(train.value_clip)``)."""
    if vfeat is None:
        return flat
    N = vfeat.shape[-2]
    own = torch.diagonal(vfeat[..., 1:], dim1=-2, dim2=-1)  # [..., N] execute
    eye = torch.eye(N, dtype=torch.bool)
    send = torch.where(eye, -bound, vfeat[..., 1:]).amax(-1)
    return torch.cat([flat, torch.stack([own, send], -1) / bound], -1)


def flat_values(tc: TrainConfig, sizes: tuple[int, ...]) -> FlatValues | None:
    """``FlatValues`` where ``train.value_features`` is on, else None."""
    return FlatValues(tc, sizes) if tc.value_features else None
