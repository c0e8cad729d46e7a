"""``NumpyActor`` on one agent's row at a time: what a UAV process runs per step (numpy only).

``learner.runtime.actor.NumpyActor`` is written for batches: every call looks its weights up by
name, splits and broadcasts its inputs, and recomputes what depends only on the agent's place in
the swarm (the type of each action, its own group). A UAV decides for one row per step: ``RowActor``
holds the weights' views, the row's slices and, per agent, the action types and their masks; the
leader's embedding, computed for its message, is reused for its action on the same row. Every
float is ``NumpyActor``'s: the same numpy operations on the same shapes in the same order (a matrix
product of a row with a weight's transposed view, each reduction over the same axis), so the
actions are its own (``tests/test_uav_decision.py`` compares the two bit for bit).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from learner.runtime.actor import (
    AGE_CAP,
    FULL_QUEUE,
    GROUP_COST,
    GROUP_IS_OWN,
    ILLEGAL_LOGIT,
    MASKED_SCORE,
    MATE_ALIVE,
    MATE_IS_SELF,
    MATE_QUEUE,
    REPORT_FIELDS,
    NumpyActor,
    quantise_roundtrip,
)

F32_ZERO = np.float32(0.0)
_sum, _max = np.add.reduce, np.maximum.reduce  # ``ndarray.sum`` and ``max`` without the wrapper


class Kinds(NamedTuple):
    """What depends on an agent's place alone: each action's type (0 standby, 1 execute, 2
    intra-, 3 inter-group) [N + 1], one row per type of whether an action has it [4, N + 1],
    whether each is a send [N + 1], the own group's mask [M], each action's ``value_gain *
    slope`` [N + 1] (``train.value_features``), and the type prior per count of legal actions
    of each type."""

    kind: np.ndarray
    onehot: np.ndarray
    send: np.ndarray
    own_group: np.ndarray
    value_gain: np.ndarray | None
    priors: dict[tuple[int, ...], np.ndarray]


class Embedded(NamedTuple):
    """A row's parts and what its actor computes before the messages: the float32 row [D], its
    mates [G, F], groups [M, 2], the embedding ``e`` [H], the mate encodings ``m`` [G, H] and
    the raw own-group message [d]."""

    x: np.ndarray
    mates: np.ndarray
    groups: np.ndarray
    e: np.ndarray
    m: np.ndarray
    own: np.ndarray


class Attended(NamedTuple):
    """The inter-group attention's outputs: the row's action types, the messages as read [M, d]
    (zero where none arrived), the group tokens ``u`` [M, H] and the context ``ctx`` [H]."""

    kinds: Kinds
    msgs: np.ndarray
    u: np.ndarray
    ctx: np.ndarray


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, F32_ZERO, out=x)


def _softmax(s: np.ndarray) -> np.ndarray:
    z = np.exp(s - _max(s, axis=-1, keepdims=True))
    return z / _sum(z, axis=-1, keepdims=True)


class RowActor:
    """``NumpyActor.leader_message`` (``message``) and ``act`` for one agent's row."""

    def __init__(self, actor: NumpyActor) -> None:
        self.actor = a = actor
        p = a.p
        self.w = {k[: -len(".weight")]: v.T for k, v in p.items() if k.endswith(".weight")}
        self.b = {k[: -len(".bias")]: v for k, v in p.items() if k.endswith(".bias")}
        G, M, L = a.max_group, a.n_groups, a.risk_history
        widths = a.widths
        start = 0
        self.cols: dict[str, slice] = {}
        for name, width in widths.items():
            self.cols[name] = slice(start, start + width)
            start += width
        self.G, self.M, self.L = G, M, L
        self.before_risk = slice(0, a.obs_dim - L)  # own, mates, mate_mask, groups: flat order
        self.rep_cols = list(REPORT_FIELDS)
        self.reports_at = a.msg_dim - G * len(REPORT_FIELDS)
        if a.reports:
            w = p["mate_enc.weight"]
            self.rep_w = w[:, self.rep_cols].T
            self.rep_b = w[:, MATE_ALIVE] + p["mate_enc.bias"]
        self._kinds: dict[bytes, Kinds] = {}
        self._held: tuple[np.ndarray, Embedded] | None = None  # a leader's row, for its action

    # ------------------------------------------------------------------ pieces
    def _lin(self, name: str, x: np.ndarray) -> np.ndarray:
        return x @ self.w[name] + self.b[name]

    def kinds(self, mates: np.ndarray, groups: np.ndarray) -> Kinds:
        """``NumpyActor.action_kinds`` of a row, kept per (own group, own slot)."""
        is_own = groups[:, GROUP_IS_OWN] > 0.5
        is_self = mates[:, MATE_IS_SELF] > 0.5
        key = is_own.tobytes() + is_self.tobytes()
        got = self._kinds.get(key)
        if got is None:
            a = self.actor
            kind = a.action_kinds({"groups": groups, "mates": mates})
            onehot = kind[None, :] == np.arange(4)[:, None]
            gain = a.value_gain * a.p["value_slope"][kind] if a.value_features else None
            got = Kinds(kind, onehot, kind >= 2, is_own, gain, {})
            self._kinds[key] = got
        return got

    def embed(self, row: np.ndarray) -> Embedded:
        """``NumpyActor.embed`` and ``own_summary`` of one row (the raw message closes it)."""
        a, w, b, cols = self.actor, self.w, self.b, self.cols
        x = np.asarray(row, dtype=np.float32)
        if x.shape != (a.obs_dim,):
            raise ValueError(f"observation has shape {x.shape}; this actor needs ({a.obs_dim},)")
        mates = x[cols["mates"]].reshape(self.G, -1)
        groups = x[cols["groups"]].reshape(self.M, -1)
        risk = x[cols["risk"]]
        if a.temporal:
            r = _relu(risk[:, None] @ w["risk_in"] + b["risk_in"] + a.p["risk_pos"])
            q = r[-1] @ w["risk_q"]
            s = _sum(q[None, :] * (r @ w["risk_k"]), -1) * a.scale
            z = _sum(_softmax(s)[:, None] * self._lin("risk_v", r), -2)
        else:
            z = risk
        e = _relu(self._lin("embed", np.concatenate([x[self.before_risk], z])))
        m = _relu(self._lin("mate_enc", mates))
        valid = x[cols["mate_mask"]] > 0.5
        if a.leader_attention:
            q = e @ w["group_q"]
            s = _sum(q[None, :] * (m @ w["group_k"]), -1) * a.scale
            wt = _softmax(np.where(valid, s, MASKED_SCORE)) * valid.astype(np.float32)
        else:
            wt = valid.astype(np.float32) / np.maximum(valid.sum(-1, keepdims=True), 1)
        pooled = _sum(wt[:, None] * m, -2)
        group = np.argmax(groups[:, GROUP_IS_OWN]) if a.per_group_values else 0
        own = self._lin("proj", np.einsum("...h,...jh->...j", pooled, a.p["values"][group]))
        if "slot_in" in w:
            own = own + mates.reshape(-1) @ w["slot_in"]
        if a.reports:
            own = np.concatenate([own, mates[:, self.rep_cols].reshape(-1)])
        return Embedded(x, mates, groups, e, m, own)

    def _embedded(self, row: np.ndarray) -> Embedded:
        """``embed(row)``, or the one ``message`` computed from this row (a leader acts on the
        row it sent its message from)."""
        held, self._held = self._held, None
        if held is not None and np.array_equal(held[0], row):
            return held[1]
        return self.embed(row)

    # ------------------------------------------------------------------ the two halves
    def message(self, row: np.ndarray, bits: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(raw, as received) group message [d] from the leader's row (``leader_message``)."""
        emb = self.embed(row)
        self._held = (emb.x.copy(), emb)
        raw = emb.own.astype(np.float32)
        if not self.actor.quantise:
            return raw, raw
        return raw, quantise_roundtrip(raw, self.actor.bits if bits is None else bits)

    def attend(self, emb: Embedded, messages: np.ndarray, avail: np.ndarray,
               ages: np.ndarray | None = None) -> Attended:  # fmt: skip
        """The group tokens and the inter-group attention (Eq. 16) of an embedded row, from the
        messages [M, d] as received, whether each ever arrived [M] and their ages [M]."""
        a, w = self.actor, self.w
        k = self.kinds(emb.mates, emb.groups)
        is_own = emb.groups[:, GROUP_IS_OWN]
        own_group = k.own_group
        have = np.asarray(avail) > 0.5
        msgs = np.where(have[:, None], np.asarray(messages, np.float32), F32_ZERO)
        tok_msg = np.where(own_group[:, None], emb.own[None, :], msgs)
        if ages is None:
            age = np.zeros(self.M, np.float32) / np.float32(AGE_CAP)
        else:
            age = np.minimum(np.asarray(ages, np.float32), AGE_CAP) / np.float32(AGE_CAP)
        age = np.where(own_group, F32_ZERO, age).astype(np.float32)
        cost = emb.groups[:, GROUP_COST, None]
        tok = np.concatenate([tok_msg, cost, age[:, None], is_own[:, None]], -1)
        u = _relu(self._lin("tok_enc", tok))
        seen = have | own_group
        qx = emb.e @ w["inter_q"]
        s = _sum(qx[None, :] * (u @ w["inter_k"]), -1) * a.scale
        attn = _softmax(np.where(seen, s, MASKED_SCORE)) * seen.astype(np.float32)
        ctx = _sum(attn[:, None] * self._lin("inter_v", u), -2)
        return Attended(k, msgs, u, ctx)

    def head(self, emb: Embedded, att: Attended) -> tuple[np.ndarray, np.ndarray]:
        """(``h`` [H], each action's score [N + 1]) of the head (Eqs. 17-18), before the type
        prior, the values and the mask."""
        a, w = self.actor, self.w
        own_group, msgs, u = att.kinds.own_group, att.msgs, att.u
        h = _relu(self._lin("head", np.concatenate([emb.e, att.ctx], -1)))
        q = h @ w["act_q"]
        own_slot = _sum(q[None, :] * (emb.m @ w["key_own"]), -1) * a.scale
        grp = _sum(q[None, :] * (u @ w["key_group"]), -1) * a.scale
        slot = (q @ a.p["slot_emb"].T) * a.scale
        other = grp[:, None] + slot[None, :]
        if "slot_dec" in w:  # slot keys decoded from each group's message
            dec = a.p["slot_dec.weight"].reshape(self.G, a.hidden, a.msg_dim)
            qd = np.einsum("...h,ghd->...gd", q, dec)
            other = other + np.einsum("...gd,...md->...mg", qd, msgs) * a.scale
        if a.reports:  # + q . W_r relu(W_m [report_mj, 1, 0, 0]), scored as a mate
            qr = q @ a.p["rep_key.weight"]
            rep = msgs[:, self.reports_at :].reshape(self.M, self.G, -1)
            rows = _relu(rep @ self.rep_w + self.rep_b)
            other = other + np.einsum("...h,...mgh->...mg", qr, rows) * a.scale
        slots = np.where(own_group[:, None], own_slot[None, :], other)
        if "pair_o" in w:  # + the pair score (train.pair_score)
            parts = {"mates": emb.mates, "groups": emb.groups}
            slots = slots + a.pair_scores(parts, h, msgs, own_group)
        targets = slots.reshape(-1)[a.slot_of_uav]
        return h, np.concatenate([self._lin("standby", h), targets], -1).astype(np.float32)

    def masked(self, emb: Embedded, att: Attended, score: np.ndarray, action_mask: np.ndarray,
               vfeat: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """``NumpyActor.logits`` [N + 1] from the head's scores: + the type prior, + the values
        ``vfeat`` [N + 1] (an actor with ``train.value_features``), the illegal actions and,
        with ``skip_full``, the sends to a reported-full queue at ``ILLEGAL_LOGIT``."""
        a, k = self.actor, att.kinds
        out = score
        legal = np.asarray(action_mask, bool)
        if "type_bias" in a.p:
            counts = _sum(k.onehot & legal[None, :], -1)
            key = tuple(counts.tolist())
            prior = k.priors.get(key)
            if prior is None:  # -log(#legal actions of the type) + b_type
                legal_of_type = np.maximum(counts, 1).astype(np.float32)
                prior = (-np.log(legal_of_type[k.kind]) + a.p["type_bias"][k.kind]).astype(
                    np.float32
                )
                k.priors[key] = prior
            out = out + prior
        if k.value_gain is not None:  # + value_gain slope_type f_a (train.value_features)
            if vfeat is None:
                raise ValueError("this actor reads the actions' values (train.value_features)")
            out = out + (k.value_gain * np.asarray(vfeat, np.float32)).astype(np.float32)
        if a.skip_full:
            legal = legal & ~self.full_sends(emb.mates, att.msgs, k)
        return np.where(legal, out, ILLEGAL_LOGIT)

    def decode(self, logits: np.ndarray, k: Kinds) -> int:
        """``NumpyActor.act``'s choice from the logits: the most probable type's best action at
        the file's ``type_first`` temperature (``type_first_decode``), else the argmax."""
        temperature = self.actor.type_first
        if temperature <= 0:
            return int(np.argmax(logits))
        z = np.asarray(logits, np.float64) / temperature
        prob = np.exp(z - z.max())
        mass = _sum(np.where(k.onehot, prob[None, :], 0.0), -1)
        best = np.argmax(mass)
        return int(np.argmax(np.where(k.onehot[best], logits, -np.inf)))

    def logits(self, row: np.ndarray, action_mask: np.ndarray, messages: np.ndarray,
               avail: np.ndarray, ages: np.ndarray | None = None,
               vfeat: np.ndarray | None = None) -> tuple[np.ndarray, Kinds]:  # fmt: skip
        """(``NumpyActor.logits`` [N + 1] of one row, the row's action types); ``messages``
        [M, d], ``avail`` [M], ``ages`` [M] and ``vfeat`` [N + 1] as there."""
        emb = self._embedded(row)
        att = self.attend(emb, messages, avail, ages)
        _, score = self.head(emb, att)
        return self.masked(emb, att, score, action_mask, vfeat), att.kinds

    def full_sends(self, mates: np.ndarray, msgs: np.ndarray, k: Kinds) -> np.ndarray:
        """``NumpyActor.full_sends`` of one row [N + 1]."""
        a = self.actor
        mate_q = mates[:, MATE_QUEUE]
        if a.reports:
            rep = msgs[:, self.reports_at :].reshape(self.M, self.G, -1)
            other_q = rep[:, :, REPORT_FIELDS.index(MATE_QUEUE)]
        else:
            other_q = np.zeros((self.M, self.G), np.float32)
        q = np.where(k.own_group[:, None], mate_q[None, :], other_q)
        full = (q >= FULL_QUEUE).reshape(-1)[a.slot_of_uav]
        return np.concatenate([[False], full]) & k.send

    def act(self, row: np.ndarray, action_mask: np.ndarray, messages: np.ndarray,
            avail: np.ndarray, ages: np.ndarray | None = None,
            vfeat: np.ndarray | None = None) -> int:  # fmt: skip
        """``NumpyActor.act`` of one row: the greedy legal action (``decode``)."""
        return self.decode(*self.logits(row, action_mask, messages, avail, ages, vfeat))
