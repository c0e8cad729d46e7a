"""Hybrid-attention actor (HAMRL Eqs. 13-18, HAMA, ablations) and the group-summary critic.

Shapes: leading dims ``[..., K]`` where K indexes agents (``N``) or groups' leaders (``M``); a
structured observation is the dict of ``sim.obs.ObsLayout.split`` as float32 tensors. Parameters
are shared across agents; only the value matrices ``V^m`` of Eq. 15 are per group.

Actor, per agent i (e_i is Eq. 13, the rest of the naming follows the paper):
- temporal attention over the risk history: tokens ``x_l = relu(w_t v_l + P_l)``, query from the
  latest token, ``z = sum_l softmax(q . k_l / sqrt(H)) W_tv x_l`` (``temporal=False``: raw history);
- ``e_i = relu(W_e [own, mates, mate_mask, groups, z])`` (Eq. 13), mate rows ``m_j = relu(W_m
  row_j)``;
- pooling ``p = V^m sum_j alpha_j m_j``, ``alpha = softmax_j(W_q e . W_k m_j / sqrt(H))`` over the
  real members (Eqs. 14-15; ``leader_attention=False``: mean pooling);
- the leader's message ``M^_m = quant_b(W_p p_leader)`` (Eq. 15, projected to d_msg values and
  quantised with a straight-through estimator); the agent's own summary ``c_i = W_p p_i`` (Eq. 17);
- inter-group tokens ``u_m = relu(W_u [msg_m, cost_im, age_m, is_own])`` with ``msg_own = c_i``;
  ``M_i = sum_m softmax(W_qx e_i . W_kx u_m / sqrt(H)) W_vx u_m`` over the delivered ones (Eqs.
  16, 18);
- ``h = relu(W_h [e_i, M_i])``; logits: standby ``w_s . h``; a target in the own group
  ``q . W_ko m_j / sqrt(H)`` (the self slot is execute); a target in group m, slot j
  ``(q . W_kg u_m + q . s_j) / sqrt(H)``, ``q = W_qa h``; illegal actions get -1e10.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
from torch import nn

from learner.quant_ste import quantise_ste
from sim.obs import MATE_FIELDS, ObsLayout, member_table

ILLEGAL_LOGIT = -1e10
MASKED_SCORE = -1e9
AGE_CAP = 8.0
ACTION_FEATURES = 8


@dataclasses.dataclass(frozen=True, kw_only=True)
class NetSpec:
    """Sizes and switches of one hybrid-attention network."""

    n_uavs: int
    n_groups: int
    max_group: int
    queue_obs: int
    risk_history: int
    sizes: tuple[int, ...]
    hidden: int
    msg_dim: int
    temporal: bool = True
    leader_attention: bool = True
    quantise: bool = True
    per_group_values: bool = True

    @property
    def layout(self) -> ObsLayout:
        return ObsLayout(
            self.n_uavs, self.n_groups, self.max_group, self.queue_obs, self.risk_history
        )

    def slot_of_uav(self) -> np.ndarray:
        """[N] index of each UAV in the flattened [M * G] member-slot grid."""
        table = member_table(np.asarray(self.sizes))
        out = np.empty(self.n_uavs, dtype=np.int64)
        m, g = np.nonzero(table >= 0)
        out[table[m, g]] = m * self.max_group + g
        return out

    def group_of(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_groups), np.asarray(self.sizes))


def masked_softmax(scores: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Softmax over the last axis where ``mask``; all-masked rows give zeros."""
    w = torch.softmax(torch.where(mask, scores, torch.full_like(scores, MASKED_SCORE)), dim=-1)
    return w * mask.to(w.dtype)


def apply_values(pooled: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """``V^k p`` for ``pooled [..., K, H]`` and ``values [K, H, H]`` (no [.., H, H] broadcast)."""
    lead = pooled.shape[:-2]
    flat = pooled.reshape(-1, *pooled.shape[-2:])
    return torch.einsum("pkh,kjh->pkj", flat, values).reshape(*lead, *pooled.shape[-2:])


class HybridActor(nn.Module):
    """The actor and message networks (the part exported to the swarm)."""

    def __init__(self, spec: NetSpec) -> None:
        super().__init__()
        self.spec = spec
        lay, H = spec.layout, spec.hidden
        G, M, L = spec.max_group, spec.n_groups, spec.risk_history
        self.scale = 1.0 / math.sqrt(H)
        if spec.temporal:
            self.risk_in = nn.Linear(1, H)
            self.risk_pos = nn.Parameter(torch.randn(L, H) * 0.1)
            self.risk_q = nn.Linear(H, H, bias=False)
            self.risk_k = nn.Linear(H, H, bias=False)
            self.risk_v = nn.Linear(H, H)
        z_dim = H if spec.temporal else L
        in_dim = lay.own_dim + G * MATE_FIELDS + G + M * 2 + z_dim
        self.embed = nn.Linear(in_dim, H)
        self.mate_enc = nn.Linear(MATE_FIELDS, H)
        self.group_q = nn.Linear(H, H, bias=False)
        self.group_k = nn.Linear(H, H, bias=False)
        n_values = M if spec.per_group_values else 1
        self.values = nn.Parameter(
            torch.eye(H).repeat(n_values, 1, 1) + 0.1 * torch.randn(n_values, H, H) / math.sqrt(H)
        )
        self.proj = nn.Linear(H, spec.msg_dim)
        self.tok_enc = nn.Linear(spec.msg_dim + 3, H)
        self.inter_q = nn.Linear(H, H, bias=False)
        self.inter_k = nn.Linear(H, H, bias=False)
        self.inter_v = nn.Linear(H, H)
        self.head = nn.Linear(2 * H, H)
        self.standby = nn.Linear(H, 1)
        self.act_q = nn.Linear(H, H, bias=False)
        self.key_own = nn.Linear(H, H, bias=False)
        self.key_group = nn.Linear(H, H, bias=False)
        self.slot_emb = nn.Parameter(torch.randn(G, H) * 0.1)
        self.register_buffer("slot_of_uav", torch.as_tensor(spec.slot_of_uav()), persistent=False)
        self.register_buffer("group_of", torch.as_tensor(spec.group_of()), persistent=False)

    # ------------------------------------------------------------------ embedding (Eq. 13)
    def embed_obs(self, p: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """``e [..., H]`` of the observation and ``m [..., G, H]`` of its mate rows."""
        if self.spec.temporal:
            x = torch.relu(self.risk_in(p["risk"][..., None]) + self.risk_pos)  # [..., L, H]
            q = self.risk_q(x[..., -1, :])
            s = (q[..., None, :] * self.risk_k(x)).sum(-1) * self.scale
            z = (torch.softmax(s, dim=-1)[..., None] * self.risk_v(x)).sum(-2)
        else:
            z = p["risk"]
        parts = [p["own"], p["mates"].flatten(-2), p["mate_mask"], p["groups"].flatten(-2), z]
        e = torch.relu(self.embed(torch.cat(parts, dim=-1)))
        m = torch.relu(self.mate_enc(p["mates"]))
        return e, m

    def pool(
        self, e: torch.Tensor, m: torch.Tensor, mask: torch.Tensor, values: torch.Tensor
    ) -> torch.Tensor:
        """``V^k sum_j alpha_j m_j`` (Eqs. 14-15); ``values [K, H, H]`` for lead dim K."""
        valid = mask > 0.5
        if self.spec.leader_attention:
            s = (self.group_q(e)[..., None, :] * self.group_k(m)).sum(-1) * self.scale
            w = masked_softmax(s, valid)
        else:
            w = valid.to(m.dtype) / valid.sum(-1, keepdim=True).clamp(min=1).to(m.dtype)
        return apply_values((w[..., None] * m).sum(-2), values)

    def _values_for(self, groups: torch.Tensor) -> torch.Tensor:
        return (
            self.values[groups]
            if self.spec.per_group_values
            else self.values[[0]].expand(len(groups), -1, -1)
        )

    # ------------------------------------------------------------------ leader message (Eq. 15)
    def message(
        self, leader_obs: dict[str, torch.Tensor], bits: torch.Tensor | int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Leaders' messages ``[..., M]``: (raw projection, as received), each ``[..., M, d]``."""
        e, m = self.embed_obs(leader_obs)
        groups = torch.arange(self.spec.n_groups, device=e.device)
        raw = self.proj(self.pool(e, m, leader_obs["mate_mask"], self._values_for(groups)))
        sent = quantise_ste(raw, bits) if self.spec.quantise else raw
        return raw, sent

    # ------------------------------------------------------------------ policy (Eqs. 16-18)
    def forward(
        self,
        p: dict[str, torch.Tensor],
        msgs: torch.Tensor,
        avail: torch.Tensor,
        ages: torch.Tensor,
        action_mask: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Masked logits ``[..., N, N+1]`` and context ``M_i [..., N, H]`` of agents ``[..., N]``.

        ``msgs [..., M, d]`` are the messages as received (the own group's is ignored),
        ``avail [..., M]`` whether one was ever delivered, ``ages [..., M]`` steps since.
        """
        e, m = self.embed_obs(p)
        own_sum = self.proj(self.pool(e, m, p["mate_mask"], self._values_for(self.group_of)))
        is_own = p["groups"][..., 1]  # [..., N, M]
        recv = msgs[..., None, :, :].expand(*own_sum.shape[:-1], *msgs.shape[-2:])
        have = avail[..., None, :].expand_as(is_own) > 0.5  # never delivered: zeros, masked
        recv = torch.where(have[..., None], recv, torch.zeros_like(recv))
        tok_msg = torch.where(is_own[..., None] > 0.5, own_sum[..., None, :], recv)
        age = torch.clamp(ages, max=AGE_CAP)[..., None, :].expand_as(is_own) / AGE_CAP
        age = torch.where(is_own > 0.5, torch.zeros_like(age), age)
        tok = torch.cat([tok_msg, p["groups"][..., :1], age[..., None], is_own[..., None]], -1)
        u = torch.relu(self.tok_enc(tok))  # [..., N, M, H]
        seen = have | (is_own > 0.5)
        s = (self.inter_q(e)[..., None, :] * self.inter_k(u)).sum(-1) * self.scale
        ctx = (masked_softmax(s, seen)[..., None] * self.inter_v(u)).sum(-2)
        h = torch.relu(self.head(torch.cat([e, ctx], dim=-1)))
        q = self.act_q(h)
        own_slot = (q[..., None, :] * self.key_own(m)).sum(-1) * self.scale  # [..., N, G]
        grp = (q[..., None, :] * self.key_group(u)).sum(-1) * self.scale  # [..., N, M]
        slot = (q @ self.slot_emb.T) * self.scale  # [..., N, G]
        other = grp[..., :, None] + slot[..., None, :]
        slots = torch.where(is_own[..., None] > 0.5, own_slot[..., None, :], other)
        targets = slots.flatten(-2)[..., self.slot_of_uav]
        logits = torch.cat([self.standby(h), targets], dim=-1)
        return torch.where(action_mask, logits, torch.full_like(logits, ILLEGAL_LOGIT)), ctx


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
    is_own = p["groups"][..., 1]
    own = (slots * is_own[..., None]).sum(-2)  # [..., N, G]
    is_self = p["mates"][..., 5]
    per_group = slots.sum(-1) * (1 - is_own)  # [..., N, M]
    return torch.stack(
        [
            onehot[..., 0],
            (own * is_self).sum(-1),
            (own * (1 - is_self)).sum(-1),
            per_group.sum(-1),
            (own * p["mates"][..., 4]).sum(-1),
            (per_group * p["groups"][..., 0]).sum(-1),
            (own * (1 - is_self) * p["mates"][..., 1]).sum(-1),
            (own * (1 - is_self) * p["mates"][..., 0]).sum(-1),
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
        mate_x = torch.cat([enc[:, mate_ids], mates_af[:, mate_ids]], -1)  # [S, N, G, H + F]
        x = torch.relu(self.mate_in(mate_x))
        valid = (mate_mask > 0.5) & (mates[..., 5] < 0.5)
        s = (self.att_q(me)[..., None, :] * self.att_k(x)).sum(-1) * self.scale
        summary = (masked_softmax(s, valid)[..., None] * self.att_v(x)).sum(-2)
        hidden = torch.relu(self.out1(torch.cat([me, summary, ctx], -1)))
        return self.out2(hidden).squeeze(-1)
