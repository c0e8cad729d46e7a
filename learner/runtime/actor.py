"""Numpy-only forward pass of an exported HAMRL/HAMA actor: leader messages and actions (no torch).

UAV processes import only numpy and this module. Inputs are flat observations ``[..., D]`` in the
order of ``sim.obs`` (own, mates, mate_mask, groups, risk) of one agent or a batch; the agent's
group comes from its own observation (the ``is_own`` column of ``groups``). The arithmetic is the
torch network's (``learner.networks``) in float32; quantisation is ``bus.quant``'s, in float64.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

FORMAT = 1
ILLEGAL_LOGIT = np.float32(-1e10)
MASKED_SCORE = np.float32(-1e9)
AGE_CAP = 8.0
# the observation layout of ``sim.obs`` (``OWN_FIELDS``, ``MATE_FIELDS``, ``GROUP_FIELDS`` and the
# columns ``MateField.IS_SELF``, ``GroupField.COST``, ``GroupField.IS_OWN``), restated because this
# module imports only numpy; tests/test_learner_np_actor.py checks that they agree
MATE_FIELDS, GROUP_FIELDS, OWN_FIELDS = 6, 2, 6
MATE_IS_SELF, GROUP_COST, GROUP_IS_OWN = 5, 0, 1
REPORT_FIELDS, MATE_ALIVE = (0, 1, 2), 3  # ``learner.networks.REPORT_FIELDS``: speed, load, length
MATE_INTRA_COST = 4
MATE_QUEUE = REPORT_FIELDS[2]  # the queue length / Q_max column of a mate row and a report
FULL_QUEUE = np.float32(1.0 - 1.0 / 128)  # a reported queue length / Q_max read as full (Q_max)


def quantise_roundtrip(x: np.ndarray, bits: int | np.ndarray) -> np.ndarray:
    """What a receiver sees of ``x [..., d]`` sent at ``bits`` (the arithmetic of ``bus.quant``)."""
    values = np.asarray(x, dtype=np.float32)
    b = np.broadcast_to(np.asarray(bits, dtype=np.int64), values.shape[:-1])
    lo = values.min(axis=-1).astype(np.float64)
    hi = values.max(axis=-1).astype(np.float64)
    levels = np.exp2(np.minimum(b, 31).astype(np.float64)) - 1.0
    scale = (hi - lo) / levels
    safe = np.where(scale > 0, scale, 1.0)
    t = (values.astype(np.float64) - lo[..., None]) / safe[..., None]
    codes = np.clip(np.floor(t + 0.5), 0.0, levels[..., None])
    codes = np.where(scale[..., None] > 0, codes, 0.0)
    out = (lo[..., None] + codes * scale[..., None]).astype(np.float32)
    return np.where((b == 32)[..., None], values, out)


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, np.float32(0.0))


def _softmax(s: np.ndarray) -> np.ndarray:
    z = np.exp(s - s.max(axis=-1, keepdims=True))
    return z / z.sum(axis=-1, keepdims=True)


def _masked_softmax(s: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return _softmax(np.where(mask, s, MASKED_SCORE)) * mask.astype(np.float32)


def type_first_decode(logits: np.ndarray, kind: np.ndarray, temperature: float) -> np.ndarray:
    """``[...]`` the best action of the type (``kind [..., A]``, 0..3) that holds the most
    probability in ``softmax(logits [..., A] / temperature)``."""
    z = np.asarray(logits, np.float64) / temperature
    prob = np.exp(z - z.max(axis=-1, keepdims=True))
    kind = np.broadcast_to(kind, prob.shape)
    mass = np.stack([np.where(kind == k, prob, 0.0).sum(-1) for k in range(4)], -1)
    best = np.argmax(mass, axis=-1)[..., None]
    return np.argmax(np.where(kind == best, logits, -np.inf), axis=-1)


def value_settings(meta: dict[str, np.ndarray]) -> tuple[np.float32, float, bool, bool, bool, bool]:
    """``(value_gain, value_clip, value_log, value_local, value_neutral, value_reports)`` of an
    exported actor's ``meta.*`` (hybrid or flat; ``learner.export.value_meta`` writes them):
    ``train.value_gain``, ``value_clip``, ``value_log`` and where ``train.value_source`` reads."""
    return (
        np.float32(meta.get("value_gain", 4.0)),
        float(meta.get("value_clip", 10.0)),
        bool(int(meta.get("value_log", 0))),
        bool(int(meta.get("value_local", 0))),  # "local" (and "local_neutral", "reports")
        bool(int(meta.get("value_neutral", 0))),  # "local_neutral"
        bool(int(meta.get("value_reports", 0))),  # "reports"
    )


class NumpyActor:
    """An exported actor; ``leader_message`` and ``act`` are the two halves the swarm runs."""

    # export metadata (``meta.*`` of the ``.npz``): sizes, trained bits and architecture switches
    n_uavs: int
    n_groups: int
    max_group: int
    queue_obs: int
    risk_history: int
    hidden: int
    msg_dim: int
    bits: int
    temporal: bool
    leader_attention: bool
    quantise: bool
    per_group_values: bool
    reports: bool  # the members' reports close the message (``train.report_message``)
    type_first: float  # ``act``'s type-first decoding temperature; 0: the argmax

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        meta = {k[5:]: v for k, v in arrays.items() if k.startswith("meta.")}
        if int(meta.get("format", -1)) != FORMAT:
            raise ValueError(f"actor file format={meta.get('format')!r}; expected {FORMAT}")
        self.p = {k[2:]: np.asarray(v, np.float32) for k, v in arrays.items() if k.startswith("p.")}
        self.n_uavs = int(meta["n_uavs"])
        self.n_groups = int(meta["n_groups"])
        self.max_group = int(meta["max_group"])
        self.queue_obs = int(meta["queue_obs"])
        self.risk_history = int(meta["risk_history"])
        self.hidden = int(meta["hidden"])
        self.msg_dim = int(meta["msg_dim"])
        self.bits = int(meta["bits"])
        self.temporal = bool(int(meta["temporal"]))
        self.leader_attention = bool(int(meta["leader_attention"]))
        self.quantise = bool(int(meta["quantise"]))
        self.per_group_values = bool(int(meta["per_group_values"]))
        self.reports = "rep_key.weight" in self.p
        self.value_features = "value_slope" in self.p  # reads the actions' values (vfeat)
        (
            self.value_gain, self.value_clip, self.value_log,
            self.value_local, self.value_neutral, self.value_reports,
        ) = value_settings(meta)  # fmt: skip
        self.type_first = float(meta.get("type_first", 0.0))  # act's decoding (0: the argmax)
        self.skip_full = bool(int(meta.get("skip_full", 0)))  # no send to a reported-full queue
        self.algo = bytes(np.asarray(meta["algo"], np.uint8)).decode()
        sizes = np.asarray(meta["sizes"], np.int64)
        self.sizes: tuple[int, ...] = tuple(int(v) for v in sizes)
        G = self.max_group
        starts = np.r_[0, np.cumsum(sizes)[:-1]]
        table = np.where(np.arange(G)[None, :] < sizes[:, None], starts[:, None] + np.arange(G), -1)
        slot = np.empty(self.n_uavs, np.int64)
        m, g = np.nonzero(table >= 0)
        slot[table[m, g]] = m * G + g
        self.slot_of_uav = slot
        self.scale = np.float32(1.0 / math.sqrt(self.hidden))
        K, L, M = self.queue_obs, self.risk_history, self.n_groups
        self.widths = {
            "own": K + OWN_FIELDS,
            "mates": G * MATE_FIELDS,
            "mate_mask": G,
            "groups": M * GROUP_FIELDS,
            "risk": L,
        }
        self.obs_dim = sum(self.widths.values())

    @classmethod
    def load(cls, path: str | Path) -> NumpyActor:
        """Read an ``.npz`` written by ``learner.export.export_actor`` (no pickles allowed)."""
        with np.load(Path(path), allow_pickle=False) as data:
            return cls({k: data[k] for k in data.files})

    # ------------------------------------------------------------------ pieces
    def _lin(self, name: str, x: np.ndarray, bias: bool = True) -> np.ndarray:
        y = x @ self.p[f"{name}.weight"].T
        return y + self.p[f"{name}.bias"] if bias else y

    def split(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        """Structured float32 parts of flat observations ``[..., D]``."""
        x = np.asarray(flat, dtype=np.float32)
        if x.shape[-1] != self.obs_dim:
            raise ValueError(
                f"observation has {x.shape[-1]} values; this actor needs {self.obs_dim}"
            )
        lead, G, M = x.shape[:-1], self.max_group, self.n_groups
        shapes = {
            "own": (self.widths["own"],),
            "mates": (G, MATE_FIELDS),
            "mate_mask": (G,),
            "groups": (M, GROUP_FIELDS),
            "risk": (self.risk_history,),
        }
        out, start = {}, 0
        for name, width in self.widths.items():
            out[name] = x[..., start : start + width].reshape(*lead, *shapes[name])
            start += width
        return out

    def embed(self, p: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 13 embedding ``e [..., H]`` (with temporal risk attention) and mate rows."""
        if self.temporal:
            x = _relu(self._lin("risk_in", p["risk"][..., None]) + self.p["risk_pos"])
            q = self._lin("risk_q", x[..., -1, :], bias=False)
            s = (q[..., None, :] * self._lin("risk_k", x, bias=False)).sum(-1) * self.scale
            z = (_softmax(s)[..., None] * self._lin("risk_v", x)).sum(-2)
        else:
            z = p["risk"]
        lead = p["own"].shape[:-1]
        parts = [
            p["own"],
            p["mates"].reshape(*lead, -1),
            p["mate_mask"],
            p["groups"].reshape(*lead, -1),
            z,
        ]
        e = _relu(self._lin("embed", np.concatenate(parts, axis=-1)))
        return e, _relu(self._lin("mate_enc", p["mates"]))

    def _group_of(self, p: dict[str, np.ndarray]) -> np.ndarray:
        return np.argmax(p["groups"][..., GROUP_IS_OWN], axis=-1)

    def own_summary(self, p: dict[str, np.ndarray], e: np.ndarray, m: np.ndarray) -> np.ndarray:
        """``W_p V^m sum_j alpha_j m_j`` (Eqs. 14-15, 17) before quantisation."""
        valid = p["mate_mask"] > 0.5
        if self.leader_attention:
            q = self._lin("group_q", e, bias=False)
            s = (q[..., None, :] * self._lin("group_k", m, bias=False)).sum(-1) * self.scale
            w = _masked_softmax(s, valid)
        else:
            w = valid.astype(np.float32) / np.maximum(valid.sum(-1, keepdims=True), 1)
        pooled = (w[..., None] * m).sum(-2)
        group = self._group_of(p) if self.per_group_values else np.zeros(pooled.shape[:-1], int)
        values = self.p["values"][group]  # [..., H, H]
        out = self._lin("proj", np.einsum("...h,...jh->...j", pooled, values))
        if "slot_in.weight" in self.p:  # the member-aware message (train.slot_message)
            lead = p["mates"].shape[:-2]
            out = out + self._lin("slot_in", p["mates"].reshape(*lead, -1), bias=False)
        if self.reports:  # the members' reports close the message (train.report_message)
            rep = p["mates"][..., list(REPORT_FIELDS)]
            out = np.concatenate([out, rep.reshape(*rep.shape[:-2], -1)], -1)
        return out

    def report_fields(self, msgs: np.ndarray) -> np.ndarray:
        """``[..., M, G, 3]`` the members' reports closing each group's message ``[..., M, d]``."""
        G, k = self.max_group, len(REPORT_FIELDS)
        return msgs[..., self.msg_dim - G * k :].reshape(*msgs.shape[:-1], G, k)

    def report_rows(self, msgs: np.ndarray) -> np.ndarray:
        """``relu(W_m row) [..., M, G, H]`` of each group's members from the reports closing
        its message ``[..., M, d]``, as mate rows (alive, no intra-group cost, not self)."""
        rep = self.report_fields(msgs)
        w, b = self.p["mate_enc.weight"], self.p["mate_enc.bias"]
        return _relu(rep @ w[:, list(REPORT_FIELDS)].T + (w[:, MATE_ALIVE] + b))

    # ------------------------------------------------------------------ the two halves
    def leader_message(
        self, leader_obs: np.ndarray, bits: int | np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(raw, as received) group message ``M^_m`` (Eq. 15) ``[..., d]`` from the leader's
        observation ``[..., D]``.

        "As received" is the raw message quantised at ``bits`` (default: the trained bits) for
        HAMRL; HAMA's messages are raw. Send the raw one through ``bus.quant`` (same values).
        """
        p = self.split(leader_obs)
        e, m = self.embed(p)
        raw = self.own_summary(p, e, m).astype(np.float32)
        if not self.quantise:
            return raw, raw
        return raw, quantise_roundtrip(raw, self.bits if bits is None else bits)

    def logits(
        self,
        obs: np.ndarray,
        action_mask: np.ndarray,
        messages: np.ndarray,
        avail: np.ndarray,
        ages: np.ndarray | None = None,
        vfeat: np.ndarray | None = None,
    ) -> np.ndarray:
        """Masked logits ``[..., N+1]`` of agents ``obs [..., D]`` (Eqs. 16-18).

        ``messages [..., M, d]`` as received from each group's leader (the own group's row is
        ignored), ``avail [..., M]`` whether one was ever received this episode, ``ages [..., M]``
        steps since the one held was delivered (0 = fresh; default all fresh); ``vfeat
        [..., N+1]`` the actions' values (``sim.values.value_sends.ValueSends.features``), needed
        by an
        actor trained with ``train.value_features`` (``value_features``).
        """
        p = self.split(obs)
        e, m = self.embed(p)
        own = self.own_summary(p, e, m)
        is_own = p["groups"][..., GROUP_IS_OWN]
        msgs = np.broadcast_to(
            np.asarray(messages, np.float32), (*own.shape[:-1], self.n_groups, self.msg_dim)
        )
        have = np.broadcast_to(np.asarray(avail) > 0.5, is_own.shape)
        msgs = np.where(have[..., None], msgs, np.float32(0.0))
        tok_msg = np.where(is_own[..., None] > 0.5, own[..., None, :], msgs)
        age_in = (
            np.zeros(is_own.shape, np.float32) if ages is None else np.asarray(ages, np.float32)
        )
        age = np.broadcast_to(np.minimum(age_in, AGE_CAP), is_own.shape) / np.float32(AGE_CAP)
        age = np.where(is_own > 0.5, np.float32(0.0), age).astype(np.float32)
        tok = np.concatenate(
            [tok_msg, p["groups"][..., GROUP_COST, None], age[..., None], is_own[..., None]], -1
        )
        u = _relu(self._lin("tok_enc", tok))
        seen = have | (is_own > 0.5)
        qx = self._lin("inter_q", e, bias=False)
        s = (qx[..., None, :] * self._lin("inter_k", u, bias=False)).sum(-1) * self.scale
        ctx = (_masked_softmax(s, seen)[..., None] * self._lin("inter_v", u)).sum(-2)
        h = _relu(self._lin("head", np.concatenate([e, ctx], -1)))
        q = self._lin("act_q", h, bias=False)
        own_slot = (q[..., None, :] * self._lin("key_own", m, bias=False)).sum(-1) * self.scale
        grp = (q[..., None, :] * self._lin("key_group", u, bias=False)).sum(-1) * self.scale
        slot = (q @ self.p["slot_emb"].T) * self.scale
        other = grp[..., :, None] + slot[..., None, :]
        if "slot_dec.weight" in self.p:  # slot keys decoded from each group's message
            G, H = self.max_group, self.hidden
            dec = self.p["slot_dec.weight"].reshape(G, H, self.msg_dim)
            qd = np.einsum("...h,ghd->...gd", q, dec)
            other = other + np.einsum("...gd,...md->...mg", qd, msgs) * self.scale
        if self.reports:  # + q . W_r relu(W_m [report_mj, 1, 0, 0]), scored as a mate
            qr = q @ self.p["rep_key.weight"]
            other = other + np.einsum("...h,...mgh->...mg", qr, self.report_rows(msgs)) * self.scale
        slots = np.where(is_own[..., None] > 0.5, own_slot[..., None, :], other)
        if "pair_o.weight" in self.p:  # + the pair score (train.pair_score, learner.pair_score)
            slots = slots + self.pair_scores(p, h, msgs, is_own > 0.5)
        lead = slots.shape[:-2]
        targets = slots.reshape(*lead, -1)[..., self.slot_of_uav]
        out = np.concatenate([self._lin("standby", h), targets], -1).astype(np.float32)
        kind = self.action_kinds(p)
        if "type_bias" in self.p:  # actors exported before the type prior have none
            out = out + self.type_prior(p, action_mask, kind)
        if self.value_features:  # + value_gain slope_type f_a (train.value_features)
            if vfeat is None:
                raise ValueError("this actor reads the actions' values (train.value_features)")
            slope = self.p["value_slope"][kind]
            gain = self.value_gain * slope
            out = out + (gain * np.asarray(vfeat, np.float32)).astype(np.float32)
        legal = np.asarray(action_mask, bool)
        if self.skip_full:
            legal = legal & ~self.full_sends(p, msgs, kind)
        return np.where(legal, out, ILLEGAL_LOGIT)

    def full_sends(self, p: dict[str, np.ndarray], msgs: np.ndarray, kind: np.ndarray
                   ) -> np.ndarray:  # fmt: skip
        """``[..., N+1]`` the sends to a UAV whose queue holds ``Q_max`` tasks as the agent knows
        it (its mate row; another group's member from the report closing its leader's message,
        with ``reports``): they fail, the task stays and the cost is paid (MODEL.md, "Migrate").
        ``meta.skip_full`` (a decoding, like ``type_first``) makes them illegal in ``logits``."""
        is_own = p["groups"][..., GROUP_IS_OWN] > 0.5  # [..., M]
        mate_q = p["mates"][..., MATE_QUEUE]  # [..., G]
        other_q = (
            self.report_fields(msgs)[..., REPORT_FIELDS.index(MATE_QUEUE)]
            if self.reports
            else np.zeros(is_own.shape + mate_q.shape[-1:], np.float32)
        )  # [..., M, G]; unknown (no report): not full
        q = np.where(is_own[..., None], mate_q[..., None, :], other_q)
        full = (q >= FULL_QUEUE).reshape(*q.shape[:-2], -1)[..., self.slot_of_uav]
        sends = np.concatenate([np.zeros_like(full[..., :1]), full], -1)
        return sends & (kind >= 2)

    def pair_scores(
        self, p: dict[str, np.ndarray], h: np.ndarray, msgs: np.ndarray, is_own: np.ndarray
    ) -> np.ndarray:
        """``[..., N, M, G]`` ``w_o . relu(W_h h_i + W_x x_ij)``, as ``learner.pair_score``: the
        receiver's speed, load, queue length (mate rows in the own group, the reports closing
        the messages ``[..., N, M, d]`` elsewhere), the migration cost, own group, self."""
        rep = self.report_fields(msgs)
        mates = p["mates"]
        own = is_own[..., None, None]
        fields = np.where(own, mates[..., None, :, list(REPORT_FIELDS)], rep)
        intra = mates[..., None, :, MATE_INTRA_COST]
        cost = np.where(is_own[..., None], intra, p["groups"][..., GROUP_COST, None])
        flag = np.broadcast_to(is_own[..., None], cost.shape).astype(np.float32)
        me = mates[..., None, :, MATE_IS_SELF] * flag
        x = np.concatenate([fields, cost[..., None], flag[..., None], me[..., None]], -1)
        z = _relu(self._lin("pair_h", h)[..., None, None, :] + x @ self.p["pair_x.weight"].T)
        return (z @ self.p["pair_o.weight"].T)[..., 0]

    def action_kinds(self, p: dict[str, np.ndarray]) -> np.ndarray:
        """``[..., N+1]`` type of each action: 0 standby, 1 execute, 2 intra-, 3 inter-group."""
        is_own = p["groups"][..., GROUP_IS_OWN] > 0.5
        is_self = p["mates"][..., MATE_IS_SELF] > 0.5
        grid_own = np.broadcast_to(is_own[..., :, None], (*is_own.shape, self.max_group))
        execute = grid_own & is_self[..., None, :]
        kind = (3 - grid_own.astype(np.int64) - execute).reshape(*is_own.shape[:-1], -1)
        kind = kind[..., self.slot_of_uav]
        return np.concatenate([np.zeros_like(kind[..., :1]), kind], -1)

    def type_prior(
        self, p: dict[str, np.ndarray], action_mask: np.ndarray, kind: np.ndarray | None = None
    ) -> np.ndarray:
        """``-log(#legal actions of the type) + b_type`` per action (0 standby, 1 execute,
        2 intra-group, 3 inter-group migrate), as ``HybridActor.type_prior`` (``kind``:
        ``action_kinds(p)`` where the caller has it)."""
        kind = self.action_kinds(p) if kind is None else kind
        mask = np.broadcast_to(np.asarray(action_mask, bool), kind.shape)
        onehot = (kind[..., None] == np.arange(4)) & mask[..., None]
        counts = np.maximum(onehot.sum(-2), 1).astype(np.float32)
        prior = -np.log(np.take_along_axis(counts, kind, -1))
        return (prior + self.p["type_bias"][kind]).astype(np.float32)

    def act(
        self,
        obs: np.ndarray,
        action_mask: np.ndarray,
        messages: np.ndarray,
        avail: np.ndarray,
        ages: np.ndarray | None = None,
        vfeat: np.ndarray | None = None,
    ) -> np.ndarray:
        """Greedy legal actions ``[...]`` (0 standby, j + 1 execute/migrate to UAV j).

        With ``type_first = T > 0`` (``meta.type_first`` of the file) the greedy decoding of a
        type-then-target policy: the action type (standby / execute / intra / inter) with the
        most probability in ``softmax(logits / T)``, then that type's best action; a send's
        probability spread over several targets then counts whole. ``T = 0``: the argmax.
        """
        logits = self.logits(obs, action_mask, messages, avail, ages, vfeat)
        if self.type_first <= 0:
            return np.argmax(logits, axis=-1)
        return type_first_decode(logits, self.action_kinds(self.split(obs)), self.type_first)
