"""The swarm's lock-step logic without the transport: what the world sends, what a UAV assembles.

The world computes each UAV's flat observation with the simulator and sends it with the mates'
report columns zeroed, so a UAV knows its mates only through their reports
(``../shared/spec/ARCHITECTURE.md``, step 2: a missing report is masked, never invented). A report
carries the sender's world-sent row; from the rows of its group a UAV rebuilds its own full
observation, and a leader rebuilds every member's, exactly as the in-process simulator builds them
when every report arrives.
"""

from __future__ import annotations

from collections.abc import Set as AbstractSet

import numpy as np

from configs.env import EnvConfig
from sim.equations import elect_leaders
from sim.obs import (
    MATE_FIELDS,
    REPORT_FIELDS,
    REPORT_FROM_OWN,
    MateField,
    ObsLayout,
    static_parts,
)


class RowCodec:
    """Index arithmetic on flat observation rows: report columns, mate slots, mask columns."""

    def __init__(self, env: EnvConfig) -> None:
        self.layout = ObsLayout.from_config(env)
        sizes = np.asarray(env.sizes)
        self.group_of = np.repeat(np.arange(len(sizes)), sizes)
        self.mate_ids = static_parts(sizes, self.group_of)[0]  # [N, G]
        G = self.layout.max_group
        own = self.layout.own_dim
        # a report is the first REPORT_FIELDS columns of a mate row, read from the own part
        self.report_from_own = np.array([self.layout.own_col(f) for f in REPORT_FROM_OWN])
        slot_start = own + np.arange(G) * MATE_FIELDS
        self.report_cols = slot_start[:, None] + np.arange(REPORT_FIELDS)[None, :]  # [G, 4]
        self.slot_cols = slot_start[:, None] + np.arange(MATE_FIELDS)[None, :]  # [G, 6]
        self.mask_cols = own + G * MATE_FIELDS + np.arange(G)  # [G]
        # per UAV, for assemble's hot path: its mates and their slots as plain ints, and the
        # report columns of those slots in one flat index
        self._slots_of = [
            [s for s, m in enumerate(ids) if m >= 0] for ids in self.mate_ids.tolist()
        ]
        self._mates_of = [[int(self.mate_ids[u, s]) for s in slots]
                          for u, slots in enumerate(self._slots_of)]  # fmt: skip
        self._report_flat = [self.report_cols[slots].ravel() for slots in self._slots_of]

    def strip(self, rows: np.ndarray) -> np.ndarray:
        """World side: zero the mates' report columns of rows ``[..., D]`` (a copy)."""
        out = np.array(rows, dtype=np.float32, copy=True)
        out[..., self.report_cols.ravel()] = 0.0
        return out

    def report_values(self, row: np.ndarray) -> np.ndarray:
        """The 4 report values (s, H, queue length, alive) in a stripped row's own part."""
        return np.asarray(row, np.float32)[..., self.report_from_own]

    def assemble(self, uav: int, stripped: np.ndarray, rows: dict[int, np.ndarray]) -> np.ndarray:
        """UAV ``uav``'s full row (its group view ``o^m``, Eq. 1) from its stripped row and the
        rows reported by its mates.

        ``rows`` maps mate index -> that mate's stripped row (its own included). A mate without
        a row gets a zero slot and a False mask, like padding.
        """
        full = np.array(stripped, dtype=np.float32, copy=True)
        take = self.report_from_own
        mates = self._mates_of[uav]
        got = [rows.get(mate) for mate in mates]
        if all(row is not None for row in got):  # every mate reported: a gather each, one scatter
            full[self._report_flat[uav]] = np.concatenate([row[take] for row in got])  # type: ignore[index]
            return full
        for slot, row in zip(self._slots_of[uav], got, strict=True):
            if row is None:  # a zero slot and a False mask, like padding
                full[self.slot_cols[slot]] = 0.0
                full[self.mask_cols[slot]] = 0.0
            else:
                full[self.report_cols[slot]] = row[take]
        return full

    def leader_of(self, group: int, rows: dict[int, np.ndarray], lost: AbstractSet[int]) -> int:
        """Eq. 12 locally, by the simulator's own rule (``sim.equations.elect_leaders``): the
        fastest member whose row says alive and whose process is there; -1 if none."""
        members = self.members(group)
        there = np.array([int(m) in rows and int(m) not in lost for m in members], dtype=bool)
        report = np.zeros((members.size, REPORT_FIELDS), np.float32)
        if there.any():
            report[there] = self.report_values(np.stack([rows[int(m)] for m in members[there]]))
        alive = there & (report[:, MateField.ALIVE] > 0.5)
        lead = int(elect_leaders(report[:, MateField.SPEED], alive, np.zeros(1, np.intp))[0])
        return int(members[lead]) if lead >= 0 else -1

    def members(self, group: int) -> np.ndarray:
        """UAV indices of ``group``."""
        return np.flatnonzero(self.group_of == group)
