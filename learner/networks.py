"""Hybrid-attention actor (HAMRL Eqs. 13-18, HAMA, ablations); the group-summary critic of the
MADDPG-style update is in ``learner.group_critic``.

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
  ``(q . W_kg u_m + q . s_j) / sqrt(H)`` (``report_message``, an extension: the message closes
  with the members' speed, load and queue length, and ``q . W_r relu(W_m [report_mj, 1, 0, 0])``
  is added, the member scored from its report as a mate is), ``q = W_qa h``; plus the
  type-balanced prior ``-log(#legal actions of the type) + b_type`` (types standby / execute /
  intra / inter, ``type_prior``); with ``value_features`` (an extension) plus ``value_gain
  slope_type . f_a``, ``f_a`` the action's value in reward units (``p["vfeat"]``,
  ``sim.values.value_sends.ValueSends.features``) and the four slopes learnt from 0; illegal
  actions get -1e10.

Computed factorised (same values as the formulas, far fewer flops): a score ``(W_q a) . (W_k b)``
is ``a . (W_q^T W_k b)`` with the keys never materialised; an attention-weighted value ``sum_l
w_l (W_v x_l + b)`` is ``W_v (sum_l w_l x_l) + b sum_l w_l``; the token encoder's linear part
is computed per piece (messages once per group, the own summary once per agent, the per-agent
cost as one fused multiply-add); the temporal attention runs once per episode when all its
agents share one risk history (``risk.group_lag = 0``); the leaders' messages are the leaders' rows
of the agents' own summaries (``HybridActor.summaries`` / ``leader_messages``), one embedding pass.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from configs.errors import ConfigError
from learner.quant_ste import quantise_ste
from sim.obs import GROUP_FIELDS, MATE_FIELDS, GroupField, MateField, ObsLayout, member_table

ILLEGAL_LOGIT = -1e10
MASKED_SCORE = -1e9
AGE_CAP = 8.0
ACTION_FEATURES = 8
N_TYPES = 4  # action types: standby, execute, intra-group migrate, inter-group migrate
REPORT_FIELDS = (MateField.SPEED, MateField.LOAD, MateField.QUEUE_LENGTH)
"""The columns of a mate row a leader passes on per member with ``report_message``."""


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
    slot_message: bool = False
    report_message: bool = False
    value_features: bool = False
    value_gain: float = 4.0  # value_features: logit += value_gain * slope_type * value
    value_clip: float = 10.0  # value_features: the values' clip (value_sends.encode_value)
    value_local: bool = False  # value_features: from each agent's row (sim.values.local_values)
    value_neutral: bool = False  # value_local: another group's member reads 0, not -clip
    value_reports: bool = False  # value_local: another group's member from its leader's report

    @property
    def learned_dim(self) -> int:
        """Values of the message the network computes: all of them, or with
        ``report_message`` the ones before the ``REPORT_FIELDS * max_group`` reports."""
        return self.msg_dim - (len(REPORT_FIELDS) * self.max_group if self.report_message else 0)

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

    slot_of_uav: torch.Tensor  # buffers (``register_buffer``), declared for the type checker
    group_of: torch.Tensor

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
        in_dim = lay.own_dim + G * MATE_FIELDS + G + M * GROUP_FIELDS + z_dim
        self.embed = nn.Linear(in_dim, H)
        self.mate_enc = nn.Linear(MATE_FIELDS, H)
        self.group_q = nn.Linear(H, H, bias=False)
        self.group_k = nn.Linear(H, H, bias=False)
        n_values = M if spec.per_group_values else 1
        self.values = nn.Parameter(
            torch.eye(H).repeat(n_values, 1, 1) + 0.1 * torch.randn(n_values, H, H) / math.sqrt(H)
        )
        if spec.learned_dim < 0:
            raise ConfigError(
                f"train.report_message needs budget.d_msg >= {len(REPORT_FIELDS)} x the largest"
                f" group = {spec.msg_dim - spec.learned_dim}; got budget.d_msg = {spec.msg_dim}"
            )
        with warnings.catch_warnings():  # reports only: a projection of width 0
            warnings.filterwarnings("ignore", "Initializing zero-element tensors")
            self.proj = nn.Linear(H, spec.learned_dim)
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
        self.type_bias = nn.Parameter(torch.zeros(N_TYPES))
        if spec.slot_message:  # the member-aware message (train.slot_message, an extension)
            self.slot_in = nn.Linear(G * MATE_FIELDS, spec.learned_dim, bias=False)
            self.slot_dec = nn.Linear(spec.msg_dim, G * H, bias=False)
            nn.init.normal_(self.slot_in.weight, std=0.1)
            nn.init.normal_(self.slot_dec.weight, std=0.1)
        if spec.report_message:  # the members' reports in the message (an extension)
            self.rep_key = nn.Linear(H, H, bias=False)
        if spec.value_features:  # slopes of the actions' values (an extension), learnt from 0
            self.value_slope = nn.Parameter(torch.zeros(N_TYPES))
        self.register_buffer("slot_of_uav", torch.as_tensor(spec.slot_of_uav()), persistent=False)
        self.register_buffer("group_of", torch.as_tensor(spec.group_of()), persistent=False)
        self._equal_groups = all(s == G for s in spec.sizes)

    # ------------------------------------------------------------------ embedding (Eq. 13)
    def embed_obs(self, p: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """``e [..., H]`` of the observation and ``m [..., G, H]`` of its mate rows.

        The temporal attention is factorised: ``q . W_k x_l = (W_k^T q) . x_l`` and, softmax
        weights summing to one, ``sum_l a_l (W_v x_l + b) = W_v (sum_l a_l x_l) + b``; no
        ``[..., L, H] x [H, H]`` product is formed.
        """
        if self.spec.temporal:
            risk = p["risk"]
            first = risk[..., :1, :]
            shared = risk.dim() > 2 and not risk.requires_grad
            if shared and torch.equal(risk, first.expand_as(risk)):
                # every agent of an episode sees the same history (group_lag = 0): attend once
                z = self.temporal(first).expand(*risk.shape[:-1], -1)
            else:
                z = self.temporal(risk)
        else:
            z = p["risk"]
        parts = [p["own"], p["mates"].flatten(-2), p["mate_mask"], p["groups"].flatten(-2), z]
        e = torch.relu(self.embed(torch.cat(parts, dim=-1)))
        m = torch.relu(self.mate_enc(p["mates"]))
        return e, m

    def temporal(self, risk: torch.Tensor) -> torch.Tensor:
        """``z [..., H]`` of risk histories ``[..., L]``: ``sum_l softmax_l(q . k_l) W_v x_l``."""
        w_in = self.risk_in.weight[:, 0]
        x = torch.relu(risk[..., None] * w_in + (self.risk_in.bias + self.risk_pos))  # [.., L, H]
        qk = x[..., -1, :] @ (self.risk_q.weight.T @ self.risk_k.weight)  # [..., H]
        s = (x @ qk[..., None]).squeeze(-1) * self.scale  # [..., L]
        out: torch.Tensor = self.risk_v((torch.softmax(s, dim=-1)[..., None, :] @ x).squeeze(-2))
        return out

    def pool(
        self, e: torch.Tensor, m: torch.Tensor, mask: torch.Tensor, values: torch.Tensor | None
    ) -> torch.Tensor:
        """``V^k sum_j alpha_j m_j`` (Eqs. 14-15); ``values [K, H, H]`` for lead dim K.

        Scores ``W_q e . W_k m_j = (W_k^T W_q e) . m_j`` (keys never materialised)."""
        valid = mask > 0.5
        if self.spec.leader_attention:
            qk = e @ (self.group_q.weight.T @ self.group_k.weight)
            s = (m * qk[..., None, :]).sum(-1) * self.scale
            w = masked_softmax(s, valid)
        else:
            w = valid.to(m.dtype) / valid.sum(-1, keepdim=True).clamp(min=1).to(m.dtype)
        pooled = (w[..., None, :] @ m).squeeze(-2)
        return pooled if values is None else apply_values(pooled, values)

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
        raw = self.with_reports(raw + self.slot_code(leader_obs), leader_obs)
        sent = quantise_ste(raw, bits) if self.spec.quantise else raw
        return raw, sent

    # ------------------------------------------------------------------ policy (Eqs. 16-18)
    def summaries(
        self, p: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(e, m, c)`` of agents ``[..., N]``: Eq. 13 embedding, mate rows, own summary ``c_i``
        (Eq. 17, before quantisation). A leader's ``c_i`` is its group's raw message (Eq. 15)."""
        e, m = self.embed_obs(p)
        pooled = self.pool(e, m, p["mate_mask"], None)
        if self.spec.per_group_values and self._equal_groups:  # [.., M, G, H] x V^m per group
            lead, M, G, H = pooled.shape[:-2], self.spec.n_groups, self.spec.max_group, e.shape[-1]
            grouped = pooled.reshape(-1, M, G, H).transpose(0, 1).reshape(M, -1, H)
            out = (grouped @ self.values.transpose(-1, -2)).reshape(M, -1, G, H).transpose(0, 1)
            pooled = out.reshape(*lead, -1, H)
        else:
            pooled = apply_values(pooled, self._values_for(self.group_of))
        return e, m, self.with_reports(self.proj(pooled) + self.slot_code(p), p)

    def with_reports(self, learned: torch.Tensor, p: dict[str, torch.Tensor]) -> torch.Tensor:
        """The summary ``[..., d]``: the learned values, then with ``report_message`` the
        reports (speed, load, queue length) of the mate rows, slot by slot."""
        if not self.spec.report_message:
            return learned
        reports = p["mates"][..., list(REPORT_FIELDS)].flatten(-2)
        return torch.cat([learned, reports.to(learned.dtype)], dim=-1)

    def slot_code(self, p: dict[str, torch.Tensor]) -> torch.Tensor | float:
        """The member-aware part of the summary, ``W_r [mate rows]`` (``slot_message``; 0
        without it): the leader's message can then say which of its slots has room."""
        if not self.spec.slot_message:
            return 0.0
        out: torch.Tensor = self.slot_in(p["mates"].flatten(-2))
        return out

    def leader_messages(
        self, own_sum: torch.Tensor, leader: torch.Tensor, bits: torch.Tensor | int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``message`` from the agents' summaries ``[S, N, d]`` at the leaders ``[S, M]`` (-1 ->
        agent 0, never delivered): the leaders' embedding pass is the agents' one."""
        rows = torch.arange(own_sum.shape[0], device=own_sum.device)[:, None]
        raw = own_sum[rows, leader.clamp(min=0)]
        return raw, quantise_ste(raw, bits) if self.spec.quantise else raw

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
        return self.policy(p, *self.summaries(p), msgs, avail, ages, action_mask)

    def policy(
        self,
        p: dict[str, torch.Tensor],
        e: torch.Tensor,
        m: torch.Tensor,
        own_sum: torch.Tensor,
        msgs: torch.Tensor,
        avail: torch.Tensor,
        ages: torch.Tensor,
        action_mask: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward`` given ``summaries(p)``."""
        is_own = p["groups"][..., GroupField.IS_OWN] > 0.5  # [..., N, M]
        have = avail > 0.5  # [..., M] never delivered: zeros, masked
        # u_m = relu(W_u [msg_m, cost_im, age_m, is_own] + b), linear part per piece: received
        # messages once per group [..., M, H], the own summary once per agent [..., N, H]; the
        # [..., N, M, H] tokens are then one fused multiply-add (the per-agent cost) and a relu
        d, w_tok, b_tok = self.spec.msg_dim, self.tok_enc.weight, self.tok_enc.bias
        w_msg, w_cost, w_age, w_own = w_tok[:, :d], w_tok[:, d], w_tok[:, d + 1], w_tok[:, d + 2]
        seen = torch.where(have[..., None], msgs, torch.zeros_like(msgs))  # delivered, else 0
        recv = seen @ w_msg.T
        other = recv + (torch.clamp(ages, max=AGE_CAP) / AGE_CAP)[..., None] * w_age + b_tok
        cost = p["groups"][..., GroupField.COST, None]  # [..., N, M, 1]
        u = torch.relu(torch.addcmul(other[..., None, :, :], cost, w_cost))  # [..., N, M, H]
        own_cost = (cost[..., 0] * is_own).sum(-1, keepdim=True)  # [..., N, 1]
        u_own = torch.relu(own_sum @ w_msg.T + own_cost * w_cost + (w_own + b_tok))  # [..., N, H]
        # scores (W_q e) . (W_k u_m) = (W_q^T W_k e) . u_m, the own group's from u_own;
        # sum_m a_m (W_v u_m + b) = W_v (sum_m a_m u_m) + b sum_m a_m
        qk = e @ (self.inter_q.weight.T @ self.inter_k.weight)
        s_other = (u @ qk[..., None]).squeeze(-1)  # [..., N, M]
        s = torch.where(is_own, (u_own * qk).sum(-1, keepdim=True), s_other) * self.scale
        a = masked_softmax(s, have[..., None, :] | is_own)
        a_own = (a * is_own).sum(-1, keepdim=True)
        pooled = (torch.where(is_own, 0.0, a)[..., None, :] @ u).squeeze(-2) + a_own * u_own
        ctx = pooled @ self.inter_v.weight.T + a.sum(-1, keepdim=True) * self.inter_v.bias
        h = torch.relu(self.head(torch.cat([e, ctx], dim=-1)))
        q = self.act_q(h)
        own_slot = (m * (q @ self.key_own.weight)[..., None, :]).sum(-1)  # [..., N, G]
        grp = (u @ (q @ self.key_group.weight)[..., None]).squeeze(-1)  # [..., N, M]
        slot = q @ self.slot_emb.T  # [..., N, G]
        other_slot = grp[..., :, None] + slot[..., None, :]
        if self.spec.slot_message:  # + q . D(msg_m)_j: slot keys decoded from the message
            G, H = self.spec.max_group, q.shape[-1]
            dec = self.slot_dec.weight.reshape(G, H, d)
            qd = torch.einsum("...nh,ghd->...ngd", q, dec)
            other_slot = other_slot + torch.einsum("...ngd,...md->...nmg", qd, seen)
        if self.spec.report_message:  # + q . W_r relu(W_m [report_mj, 1, 0, 0]): as a mate
            other_slot = other_slot + torch.einsum(
                "...nh,...mgh->...nmg",
                q @ self.rep_key.weight,
                self.report_rows(seen),
            )
        slots = torch.where(is_own[..., None], own_slot[..., None, :], other_slot) * self.scale
        targets = slots.flatten(-2)[..., self.slot_of_uav]
        kind = self.action_types(p)
        logits = torch.cat([self.standby(h), targets], dim=-1)
        logits = logits + self.type_prior(p, action_mask, kind=kind)
        if self.spec.value_features:
            logits = logits + self.value_logits(p, kind)
        return torch.where(action_mask, logits, torch.full_like(logits, ILLEGAL_LOGIT)), ctx

    def exploration_prior(
        self, p: dict[str, torch.Tensor], action_mask: torch.Tensor
    ) -> torch.Tensor:
        """The logits the PPO bonus ``-KL(pi || prior)`` pulls towards: the type-balanced prior
        without the learnt type biases."""
        return self.type_prior(p, action_mask, learnt=False)

    def value_logits(self, p: dict[str, torch.Tensor], kind: torch.Tensor) -> torch.Tensor:
        """``value_gain * slope[kind] * f_a [..., N, N+1]`` of the actions' values ``f``
        (``p["vfeat"]``, ``sim.values.value_sends.ValueSends.features``; ``train.value_features``),
        ``kind`` the actions' types (``action_types``)."""
        if "vfeat" not in p:
            raise ValueError("this actor reads the actions' values: pass parts['vfeat']")
        return self.spec.value_gain * self.value_slope[kind] * p["vfeat"]

    def report_fields(self, msgs: torch.Tensor) -> torch.Tensor:
        """``[..., M, G, 3]`` the members' reports closing each group's message ``[..., M, d]``."""
        G, k = self.spec.max_group, len(REPORT_FIELDS)
        return msgs[..., self.spec.learned_dim :].reshape(*msgs.shape[:-1], G, k)

    def report_rows(self, msgs: torch.Tensor) -> torch.Tensor:
        """``relu(W_m row) [..., M, G, H]`` of each group's members from the reports that close
        its message ``[..., M, d]``, as mate rows (alive, no intra-group cost, not self)."""
        rep = self.report_fields(msgs)
        w, b = self.mate_enc.weight, self.mate_enc.bias
        lin = rep @ w[:, list(REPORT_FIELDS)].T + (w[:, MateField.ALIVE] + b)
        return torch.relu(lin)

    def action_types(self, p: dict[str, torch.Tensor]) -> torch.Tensor:
        """``[..., N, N+1]`` type of each action: 0 standby, 1 execute, 2 intra, 3 inter."""
        is_own = p["groups"][..., GroupField.IS_OWN] > 0.5  # [..., N, M]
        is_self = p["mates"][..., MateField.IS_SELF] > 0.5  # [..., N, G]
        grid_own = is_own[..., :, None].expand(*is_own.shape, self.spec.max_group)
        execute = grid_own & is_self[..., None, :]
        kind = (3 - grid_own.long() - execute.long()).flatten(-2)[..., self.slot_of_uav]
        return torch.cat([torch.zeros_like(kind[..., :1]), kind], dim=-1)

    def type_prior(
        self,
        p: dict[str, torch.Tensor],
        action_mask: torch.Tensor,
        learnt: bool = True,
        kind: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Type-balanced action prior ``[..., N, N+1]``: ``-log(#legal actions of the type) +
        b_type`` so that every legal type starts with the same probability mass (``kind``:
        ``action_types(p)`` where the caller has it)."""
        kind = self.action_types(p) if kind is None else kind
        onehot = F.one_hot(kind, N_TYPES) * action_mask[..., None]
        counts = onehot.sum(-2).clamp(min=1).to(self.type_bias.dtype)  # [..., N, 4]
        prior = -torch.log(counts).gather(-1, kind)
        return prior + self.type_bias[kind] if learnt else prior
