"""Observations of ``../shared/spec/MODEL.md`` (eight local parts), structured for attention models
and flat for MLPs.

Per agent i (all values scaled to about [0, 1]):
- ``own`` [K + 6]: the K smallest remaining workloads / workload_max, H_i / H_cap,
  queue length / Q_max, s_i / speed_max, alive, is_leader, t / T;
- ``mates`` [G, 6], one row per member of i's group (i included, padded to the largest group G):
  s_j / speed_max, H_j / H_cap, queue length / Q_max, alive, intra migration cost l_ij, is_self;
  the first four are what UAV j broadcasts in its report (``REPORT_FIELDS``);
- ``mate_mask`` [G]: real member (True) or padding;
- ``groups`` [M, 2]: inter-group migration cost to group m (0 for its own), is_own_group;
- ``risk`` [L]: v of its region at steps t-L+1 .. t (the last column is v_t).
``flat`` concatenates own, mates, mate_mask, groups and risk in that order. The columns of
``own``, ``mates`` and ``groups`` are named once, here (``OwnField``, ``MateField``,
``GroupField``): every reader indexes them by name.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any, Protocol

import numpy as np

from configs.env import EnvConfig


class EnvView(Protocol):
    """What the observation functions read of a ``sim.env.BatchEnv`` (a protocol, so that this
    module does not import the environment that imports it)."""

    @property
    def B(self) -> int: ...
    @property
    def N(self) -> int: ...
    @property
    def M(self) -> int: ...
    @property
    def K(self) -> int: ...
    @property
    def L(self) -> int: ...
    @property
    def T(self) -> int: ...
    @property
    def cfg(self) -> EnvConfig: ...
    @property
    def state(self) -> Any: ...  # sim.env.EpisodeState
    @property
    def derived(self) -> Any: ...  # sim.env.Derived
    @property
    def group_of(self) -> np.ndarray: ...
    @property
    def layout(self) -> ObsLayout: ...
    @property
    def static_obs(self) -> Any: ...
    @property
    def obs_plan(self) -> Any: ...  # ObsPlan


class OwnField(enum.IntEnum):
    """Columns of ``own`` after its K queue values: ``own[..., K + OwnField.LOAD]``."""

    LOAD = 0  # H_i / H_cap
    QUEUE_LENGTH = 1  # queue length / Q_max
    SPEED = 2  # s_i / speed_max
    ALIVE = 3
    IS_LEADER = 4
    TIME = 5  # t / T


class MateField(enum.IntEnum):
    """Columns of a ``mates`` row: ``mates[..., MateField.INTRA_COST]``."""

    SPEED = 0  # s_j / speed_max
    LOAD = 1  # H_j / H_cap
    QUEUE_LENGTH = 2  # queue length / Q_max
    ALIVE = 3
    INTRA_COST = 4  # l_ij
    IS_SELF = 5


class GroupField(enum.IntEnum):
    """Columns of a ``groups`` row: ``groups[..., GroupField.IS_OWN]``."""

    COST = 0  # inter-group migration cost to the group (0 for its own)
    IS_OWN = 1


OWN_FIELDS = len(OwnField)  # plus K queue values
MATE_FIELDS = len(MateField)
GROUP_FIELDS = len(GroupField)
# what UAV j broadcasts in its report: the first REPORT_FIELDS columns of its mate row, read
# from these columns of its own part (after the K queue values)
REPORT_FROM_OWN = (OwnField.SPEED, OwnField.LOAD, OwnField.QUEUE_LENGTH, OwnField.ALIVE)
REPORT_FIELDS = len(REPORT_FROM_OWN)


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """Sizes of the observation parts, and their slices in the flat vector."""

    n_uavs: int
    n_groups: int
    max_group: int
    queue_obs: int
    risk_history: int

    @classmethod
    def from_config(cls, env: EnvConfig) -> ObsLayout:
        return cls(env.n_uavs, env.n_groups, max(env.sizes), env.queue_obs, env.risk_history)

    @property
    def own_dim(self) -> int:
        return self.queue_obs + OWN_FIELDS

    @property
    def sizes(self) -> dict[str, int]:
        """Flat width of each part, in flat order."""
        G, M = self.max_group, self.n_groups
        return {
            "own": self.own_dim,
            "mates": G * MATE_FIELDS,
            "mate_mask": G,
            "groups": M * GROUP_FIELDS,
            "risk": self.risk_history,
        }

    @property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        """Shape of each part of one agent's observation, in flat order."""
        return {
            "own": (self.own_dim,),
            "mates": (self.max_group, MATE_FIELDS),
            "mate_mask": (self.max_group,),
            "groups": (self.n_groups, GROUP_FIELDS),
            "risk": (self.risk_history,),
        }

    @property
    def flat_dim(self) -> int:
        return sum(self.sizes.values())

    def own_col(self, field: OwnField) -> int:
        """Column of ``field`` in ``own`` (and in the flat vector, which starts with ``own``)."""
        return self.queue_obs + field

    def split(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        """Structured parts from flat vectors ``[..., flat_dim]`` (inverse of the concatenation)."""
        out: dict[str, np.ndarray] = {}
        start = 0
        lead = flat.shape[:-1]
        shapes = self.shapes
        for name, width in self.sizes.items():
            out[name] = flat[..., start : start + width].reshape(*lead, *shapes[name])
            start += width
        out["mate_mask"] = out["mate_mask"] > 0.5
        return out


@dataclasses.dataclass(frozen=True)
class Observation:
    """Observations of all agents of a batch: every array has leading dims [B, N]."""

    own: np.ndarray  # [B, N, K + 6]
    mates: np.ndarray  # [B, N, G, 6]
    mate_mask: np.ndarray  # [B, N, G] bool
    groups: np.ndarray  # [B, N, M, 2]
    risk: np.ndarray  # [B, N, L]
    action_mask: np.ndarray  # [B, N, N + 1] bool
    mate_ids: np.ndarray  # [N, G] global index of each mate slot (-1 padding)
    group_of: np.ndarray  # [N] group of each agent
    leader: np.ndarray  # [B, M] leader of each group (-1 if none alive)

    @property
    def flat(self) -> np.ndarray:
        """[B, N, D] float32: own, mates, mate_mask, groups, risk concatenated.

        A fresh array on every access. When the parts are views into one float64 buffer (as
        ``build_observation`` makes them), that buffer already is the concatenation.
        """
        buf = self.__dict__.get("_flat64")
        if buf is not None:
            return np.asarray(buf.astype(np.float32))
        B, N = self.own.shape[:2]
        return np.concatenate(
            [
                self.own,
                self.mates.reshape(B, N, -1),
                self.mate_mask.astype(np.float64),
                self.groups.reshape(B, N, -1),
                self.risk,
            ],
            axis=-1,
        ).astype(np.float32)


def member_table(sizes: np.ndarray) -> np.ndarray:
    """[M, G] global UAV index of each member slot of each group, -1 as padding."""
    G = int(sizes.max())
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    slots = np.arange(G)[None, :]
    return np.where(slots < sizes[:, None], starts[:, None] + slots, -1)


def static_parts(sizes: np.ndarray, group_of: np.ndarray) -> tuple[np.ndarray, ...]:
    """Parts fixed by the group sizes: mate ids, validity, safe ids, is_self, own group."""
    mate_ids = member_table(sizes)[group_of]  # [N, G]
    valid = mate_ids >= 0
    safe = np.where(valid, mate_ids, 0)
    is_self = (mate_ids == np.arange(len(group_of))[:, None]).astype(float)
    own_group = (np.arange(len(sizes))[None, :] == group_of[:, None]).astype(float)
    return mate_ids, valid, safe, is_self, own_group


@dataclasses.dataclass(frozen=True)
class ObsPlan:
    """How ``build_observation`` lays out one step: a per-episode source row, then one gather.

    The source row of episode b holds, in this order: the K smallest workloads of every agent
    (agent-major), five per-agent rows (H, queue length, s, alive, is_leader: ``OwnField.LOAD ..
    OwnField.IS_LEADER``), t / T, the intra costs of every mate slot, the group cost matrix, the
    risk window of every group, 0 and 1.
    ``index`` maps each flat observation entry of every agent to its source column.
    """

    B: int
    N: int
    M: int
    L: int
    K: int
    width: int  # flat_dim
    src_width: int
    o_rows: int  # start of the five per-agent rows
    o_t: int
    o_intra: int
    o_gcost: int
    o_risk: int
    o_zero: int
    index: np.ndarray  # [N * D] source column of each flat entry
    offsets: dict[str, int]  # start column of each part in the flat vector
    intra_idx: np.ndarray  # [N * G] i * N + mate: intra migration cost in a cost row
    risk_idx: np.ndarray  # [B, M * L] flat index into risk [B, M, L + T] at step 0
    mate_mask: np.ndarray  # [B, N, G] bool, read-only broadcast
    me: np.ndarray  # [N] agent indices


def obs_plan(env: EnvView) -> ObsPlan:
    """Build (once per env) the source layout and the gather index of the observations."""
    B, N, M, L, K = env.B, env.N, env.M, env.L, env.K
    mate_ids, valid, safe, is_self, own_group = env.static_obs
    G = mate_ids.shape[1]
    offsets: dict[str, int] = {}
    start = 0
    for name, width in env.layout.sizes.items():
        offsets[name] = start
        start += width
    D = start
    n_rows = OwnField.IS_LEADER + 1  # the per-agent rows of the source, in OwnField order
    o_rows = N * K
    o_t = o_rows + n_rows * N
    o_intra = o_t + 1
    o_gcost = o_intra + N * G
    o_risk = o_gcost + M * M
    o_zero = o_risk + M * L
    one = o_zero + 1
    me = np.arange(N)
    g_of = env.group_of
    index = np.empty((N, D), dtype=np.intp)
    index[:, :K] = me[:, None] * K + np.arange(K)
    index[:, K : K + n_rows] = o_rows + np.arange(n_rows)[None, :] * N + me[:, None]
    index[:, K + OwnField.TIME] = o_t
    mates = np.empty((N, G, MATE_FIELDS), dtype=np.intp)
    # a mate row: s, H, queue length, alive (the rows of the mate), intra cost, is_self
    report = np.array(REPORT_FROM_OWN)
    mates[:, :, :REPORT_FIELDS] = o_rows + report * N + safe[:, :, None]
    mates[:, :, MateField.INTRA_COST] = o_intra + me[:, None] * G + np.arange(G)[None, :]
    mates[:, :, MateField.IS_SELF] = np.where(is_self > 0, one, o_zero)
    mates[~valid] = o_zero
    o = offsets["mates"]
    index[:, o : o + G * MATE_FIELDS] = mates.reshape(N, -1)
    o = offsets["mate_mask"]
    index[:, o : o + G] = np.where(valid, one, o_zero)
    groups = np.empty((N, M, GROUP_FIELDS), dtype=np.intp)
    groups[:, :, GroupField.COST] = o_gcost + g_of[:, None] * M + np.arange(M)[None, :]
    groups[:, :, GroupField.IS_OWN] = np.where(own_group > 0, one, o_zero)
    o = offsets["groups"]
    index[:, o : o + M * GROUP_FIELDS] = groups.reshape(N, -1)
    o = offsets["risk"]
    index[:, o : o + L] = o_risk + g_of[:, None] * L + np.arange(L)[None, :]
    span = env.L + env.T
    risk_idx = (
        (np.arange(B)[:, None, None] * M + np.arange(M)[None, :, None]) * span
        + np.arange(L)[None, None, :]
    ).reshape(B, M * L)
    return ObsPlan(
        B=B, N=N, M=M, L=L, K=K, width=D, src_width=one + 1, o_rows=o_rows, o_t=o_t,
        o_intra=o_intra, o_gcost=o_gcost, o_risk=o_risk, o_zero=o_zero,
        index=index.ravel(), offsets=offsets,
        intra_idx=(me[:, None] * N + safe).ravel(), risk_idx=risk_idx,
        mate_mask=np.broadcast_to(valid, (B, N, G)), me=me,
    )  # fmt: skip


def build_observation(env: EnvView, action_mask: np.ndarray) -> Observation:
    """Gather every agent's local view from the full state, vectorised over B and N.

    Its ``mates`` and ``mate_mask`` are the group view ``o^m`` of Eq. 1 (in the swarm a UAV
    rebuilds them from its mates' reports, ``agents.swarm_core.RowCodec.assemble``).

    Fills a small per-episode source row (see ``ObsPlan``), then one gather makes the [B, N, D]
    float64 buffer in flat order; the structured fields are views into it and
    ``Observation.flat`` is that buffer as float32.
    """
    st, dv, c = env.state, env.derived, env.cfg
    assert st is not None and dv is not None
    p = env.obs_plan
    B, N, M, L, K, D = p.B, p.N, p.M, p.L, p.K, p.width
    src = np.empty((B, p.src_width))
    np.divide(dv.queue_top.reshape(B, N * K), c.workload_max, out=src[:, : N * K])
    rows = src[:, p.o_rows : p.o_t].reshape(B, OwnField.IS_LEADER + 1, N)
    np.divide(dv.load, c.h_cap, out=rows[:, OwnField.LOAD])
    np.divide(dv.qlen, c.q_max, out=rows[:, OwnField.QUEUE_LENGTH])
    np.divide(st.speed, c.speed_max, out=rows[:, OwnField.SPEED])
    rows[:, OwnField.ALIVE] = st.alive
    np.equal(dv.leader.take(env.group_of, axis=1), p.me, out=rows[:, OwnField.IS_LEADER])
    np.divide(st.t, env.T, out=src[:, p.o_t])
    np.take(st.cost.reshape(B, N * N), p.intra_idx, axis=1, out=src[:, p.o_intra : p.o_gcost],
            mode="clip")  # fmt: skip
    src[:, p.o_gcost : p.o_risk] = st.group_cost.reshape(B, M * M)
    cols = np.minimum(st.t, env.T - 1)[:, None]
    np.take(st.risk, p.risk_idx + cols, out=src[:, p.o_risk : p.o_zero], mode="clip")
    src[:, p.o_zero] = 0.0
    src[:, p.o_zero + 1] = 1.0
    buf = np.take(src, p.index, axis=1, mode="clip").reshape(B, N, D)
    off = p.offsets
    o = off["mates"]
    mates = buf[:, :, o : o + p.mate_mask.shape[2] * MATE_FIELDS]
    o = off["groups"]
    groups = buf[:, :, o : o + M * GROUP_FIELDS]
    o = off["risk"]
    obs = Observation(
        own=buf[:, :, : K + OWN_FIELDS],
        mates=_split_last(mates, (p.mate_mask.shape[2], MATE_FIELDS)),
        mate_mask=p.mate_mask,
        groups=_split_last(groups, (M, GROUP_FIELDS)),
        risk=buf[:, :, o : o + L],
        action_mask=action_mask,
        mate_ids=env.static_obs[0],
        group_of=env.group_of,
        leader=dv.leader,
    )
    object.__setattr__(obs, "_flat64", buf)
    return obs


def _split_last(part: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A view of ``part`` [B, N, a * b] as [B, N, a, b] (never a copy: it must alias the buffer)."""
    out = part.reshape(*part.shape[:2], *shape)
    if not np.may_share_memory(out, part):
        raise AssertionError("observation part is not a view of the flat buffer")
    return out


def execute_actions(env: EnvView, obs: Observation) -> np.ndarray:
    """[B, N] the execute action ``i + 1`` where it is legal, else standby."""
    n = env.N
    me = np.arange(n)
    legal = obs.action_mask[:, me, me + 1]
    return np.where(legal, me + 1, 0).astype(np.int64)
