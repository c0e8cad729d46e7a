"""The group critic ``Q(o_i, a_i, M_i)`` of the MADDPG-style update (``train.update =
"maddpg"``) and the action features it reads (moved out of ``learner.networks``)."""

from __future__ import annotations

import math

import torch
from torch import nn

from learner.networks import ACTION_FEATURES, NetSpec, masked_softmax
from sim.obs import GroupField, MateField


def action_features(
    onehot: torch.Tensor,
    p: dict[str, torch.Tensor],
    uav_of_slot: torch.Tensor,
    slot_valid: torch.Tensor,
) -> torch.Tensor:
    """What an action does, ``[..., N, 8]``, differentiable in the one-hot ``[..., N, N+1]``.

    standby, execute, intra migrate, inter migrate, intra cost, inter cost, target's load and
    speed (own-group targets); ``uav_of_slot [M, G]`` (padding -> 0) with ``slot_valid``.
    """
    slots = onehot[..., 1:][..., uav_of_slot] * slot_valid  # [..., N, M, G]
    is_own = p["groups"][..., GroupField.IS_OWN]
    own = (slots * is_own[..., None]).sum(-2)  # [..., N, G]
    is_self = p["mates"][..., MateField.IS_SELF]
    per_group = slots.sum(-1) * (1 - is_own)  # [..., N, M]
    return torch.stack(
        [
            onehot[..., 0],
            (own * is_self).sum(-1),
            (own * (1 - is_self)).sum(-1),
            per_group.sum(-1),
            (own * p["mates"][..., MateField.INTRA_COST]).sum(-1),
            (per_group * p["groups"][..., GroupField.COST]).sum(-1),
            (own * (1 - is_self) * p["mates"][..., MateField.LOAD]).sum(-1),
            (own * (1 - is_self) * p["mates"][..., MateField.SPEED]).sum(-1),
        ],
        dim=-1,
    )


class GroupCritic(nn.Module):
    """``Q(o_i, a_i, M_i)`` with an attention summary of the mates' observations and actions."""

    def __init__(self, spec: NetSpec) -> None:
        super().__init__()
        H, F = spec.hidden, ACTION_FEATURES
        self.scale = 1.0 / math.sqrt(H)
        self.obs_enc = nn.Linear(spec.layout.flat_dim, H)
        self.self_in = nn.Linear(H + F, H)
        self.mate_in = nn.Linear(H + F, H)
        self.att_q = nn.Linear(H, H, bias=False)
        self.att_k = nn.Linear(H, H, bias=False)
        self.att_v = nn.Linear(H, H)
        self.out1 = nn.Linear(3 * H, H)
        self.out2 = nn.Linear(H, 1)

    def forward(
        self,
        flat: torch.Tensor,
        mates: torch.Tensor,
        mate_mask: torch.Tensor,
        mate_ids: torch.Tensor,
        own_af: torch.Tensor,
        mates_af: torch.Tensor,
        ctx: torch.Tensor,
    ) -> torch.Tensor:
        """Q ``[S, N]``: ``flat [S, N, D]``, action features ``[S, N, 8]`` (own, and those the
        mates' slots use), ``mate_ids [N, G]`` (padding -> 0), actor context ``ctx [S, N, H]``."""
        enc = torch.relu(self.obs_enc(flat))
        me = torch.relu(self.self_in(torch.cat([enc, own_af], -1)))
        # mate_in [enc_j, a_j] per agent j once, then gathered into each agent's mate slots
        H, w_in = enc.shape[-1], self.mate_in.weight
        per_agent = enc @ w_in[:, :H].T + mates_af @ w_in[:, H:].T + self.mate_in.bias
        x = torch.relu(per_agent[:, mate_ids])  # [S, N, G, H]
        valid = (mate_mask > 0.5) & (mates[..., MateField.IS_SELF] < 0.5)
        qk = me @ (self.att_q.weight.T @ self.att_k.weight)  # att_k(x) . att_q(me)
        a = masked_softmax((x * qk[..., None, :]).sum(-1) * self.scale, valid)
        pooled = (a[..., None, :] @ x).squeeze(-2)
        summary = pooled @ self.att_v.weight.T + a.sum(-1, keepdim=True) * self.att_v.bias
        hidden = torch.relu(self.out1(torch.cat([me, summary, ctx], -1)))
        return self.out2(hidden).squeeze(-1)
