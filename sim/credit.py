"""The handoff credit: what a migration earns its sender, for learners that assign credit."""

from __future__ import annotations

import numpy as np


def handoff(sent_by: np.ndarray, executed: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """``[B, N]`` zero-sum transfer of this step's execution gains to the tasks' senders.

    ``sent_by [B, N]`` is the UAV that last migrated each executing agent's head task here
    (-1: none), ``executed [B, N]`` which agents executed, ``gain [B, N]`` each executor's net
    gain ``eta w - E``. Each sender receives the gains of its tasks, each such executor gives
    its gain up, so the transfer sums to 0 over agents and ``reward_agent + phi * handoff`` still
    sums to the team reward of Eq. 11 while paying a migration for the work it enabled.
    """
    handed = executed & (sent_by >= 0)
    out = np.where(handed, -gain, 0.0)
    rows = np.nonzero(handed)[0]
    np.add.at(out, (rows, sent_by[handed]), gain[handed])
    return out
