"""Observations of MODEL.md (eight local parts), structured for attention models and flat for MLPs.

Per agent i (all values scaled to about [0, 1]):
- ``own`` [K + 6]: the K smallest remaining workloads / workload_max, H_i / H_cap,
  queue length / Q_max, s_i / speed_max, alive, is_leader, t / T;
- ``mates`` [G, 6], one row per member of i's group (i included, padded to the largest group G):
  s_j / speed_max, H_j / H_cap, queue length / Q_max, alive, intra migration cost l_ij, is_self;
  the first four are what UAV j broadcasts in its report (``REPORT_FIELDS``);
- ``mate_mask`` [G]: real member (True) or padding;
- ``groups`` [M, 2]: inter-group migration cost to group m (0 for its own), is_own_group;
- ``risk`` [L]: v of its region at steps t-L+1 .. t (the last column is v_t).
``flat`` concatenates own, mates, mate_mask, groups and risk in that order.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from sim.config import EnvConfig

if TYPE_CHECKING:
    from sim.env import BatchEnv

OWN_FIELDS = 6  # plus K queue values
MATE_FIELDS = 6
REPORT_FIELDS = 4  # s, H, queue length, alive: the part of a mate row that the mate broadcasts
GROUP_FIELDS = 2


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
    def flat_dim(self) -> int:
        return sum(self.sizes.values())

    def split(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        """Structured parts from flat vectors ``[..., flat_dim]`` (inverse of the concatenation)."""
        out: dict[str, np.ndarray] = {}
        start = 0
        lead = flat.shape[:-1]
        shapes = {
            "own": (self.own_dim,),
            "mates": (self.max_group, MATE_FIELDS),
            "mate_mask": (self.max_group,),
            "groups": (self.n_groups, GROUP_FIELDS),
            "risk": (self.risk_history,),
        }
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
        """[B, N, D] float32: own, mates, mate_mask, groups, risk concatenated."""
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


def report_features(env: BatchEnv) -> np.ndarray:
    """[B, N, 4] what each UAV broadcasts to its group: s, H, queue length, alive (scaled)."""
    st, dv, c = env.state, env.derived, env.cfg
    assert st is not None and dv is not None
    return np.stack(
        [st.speed / c.speed_max, dv.load / c.h_cap, dv.qlen / c.q_max, st.alive.astype(float)],
        axis=-1,
    )


def static_parts(sizes: np.ndarray, group_of: np.ndarray) -> tuple[np.ndarray, ...]:
    """Parts fixed by the group sizes: mate ids, validity, safe ids, is_self, own group."""
    mate_ids = member_table(sizes)[group_of]  # [N, G]
    valid = mate_ids >= 0
    safe = np.where(valid, mate_ids, 0)
    is_self = (mate_ids == np.arange(len(group_of))[:, None]).astype(float)
    own_group = (np.arange(len(sizes))[None, :] == group_of[:, None]).astype(float)
    return mate_ids, valid, safe, is_self, own_group


def build_observation(env: BatchEnv, action_mask: np.ndarray) -> Observation:
    """Gather every agent's local view from the full state, vectorised over B and N."""
    st, dv, c = env.state, env.derived, env.cfg
    assert st is not None and dv is not None
    B, N, M, L = env.B, env.N, env.M, env.L
    mate_ids, valid, safe, is_self, own_group = env.static_obs
    me = np.arange(N)
    is_leader = dv.leader[:, env.group_of] == me[None, :]
    t_frac = np.broadcast_to((st.t / env.T)[:, None], (B, N))
    own = np.concatenate(
        [
            dv.queue_top / c.workload_max,
            np.stack(
                [
                    dv.load / c.h_cap,
                    dv.qlen / c.q_max,
                    st.speed / c.speed_max,
                    st.alive.astype(float),
                    is_leader.astype(float),
                    t_frac,
                ],
                axis=-1,
            ),
        ],
        axis=-1,
    )
    report = report_features(env)  # [B, N, 4]
    mate_rep = report[:, safe]  # [B, N, G, 4]
    intra = st.cost[:, me[:, None], safe]  # [B, N, G]
    mates = np.concatenate(
        [mate_rep, intra[..., None], np.broadcast_to(is_self, (B, *is_self.shape))[..., None]],
        axis=-1,
    )
    mates = np.where(valid[None, :, :, None], mates, 0.0)
    gcost = st.group_cost[:, env.group_of, :]  # [B, N, M]
    groups = np.stack([gcost, np.broadcast_to(own_group, (B, N, M))], axis=-1)
    cols = np.minimum(st.t, env.T - 1)[:, None] + np.arange(L)[None, :]  # [B, L]
    risk_g = np.take_along_axis(st.risk, cols[:, None, :].repeat(M, 1), axis=2)  # [B, M, L]
    risk = risk_g[:, env.group_of, :]
    return Observation(
        own=own,
        mates=mates,
        mate_mask=np.broadcast_to(valid, (B, N, valid.shape[1])),
        groups=groups,
        risk=risk,
        action_mask=action_mask,
        mate_ids=mate_ids,
        group_of=env.group_of,
        leader=dv.leader,
    )
