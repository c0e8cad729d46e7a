"""Where a policy's gap to a teacher lies: its decisions of one kind swapped for the teacher's.

``hamrl eval --checkpoint X --gap-to TEACHER`` runs the checkpoint once per kind of
disagreement below, with the teacher's action taken wherever the two disagree in that way and
the policy's own everywhere else (both see the same state each step, so the runs leave the
teacher's trajectory as soon as the policy acts). The reward a swap recovers is what that kind
of mistake costs. The kinds split every disagreement, so swapping all of them is the teacher.

- ``under``: the teacher migrates its head, the policy keeps it (executes or stands by);
- ``over``: the policy migrates, the teacher keeps;
- ``receiver``: both migrate, to different UAVs;
- ``timing``: both keep, one executes and the other stands by.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from sim.env import BatchEnv
from sim.errors import SimError
from sim.evaluate import Policy
from sim.obs import Observation

KINDS = ("under", "over", "receiver", "timing")


def disagreements(mine: np.ndarray, theirs: np.ndarray) -> dict[str, np.ndarray]:
    """``[B, N]`` masks of each kind of disagreement between two action arrays (0 standby,
    ``i + 1`` execute for agent i, any other ``j + 1`` a migration to UAV j)."""
    own = np.arange(mine.shape[-1]) + 1
    keep_m, keep_t = (mine == 0) | (mine == own), (theirs == 0) | (theirs == own)
    differ = mine != theirs
    return {
        "under": keep_m & ~keep_t,
        "over": ~keep_m & keep_t,
        "receiver": ~keep_m & ~keep_t & differ,
        "timing": keep_m & keep_t & differ,
    }


class SwapPolicy:
    """``policy``'s actions with those of ``teacher`` where they disagree in one of ``kinds``
    (a ``Policy``); ``swapped`` counts the swapped decisions."""

    def __init__(self, policy: Policy, teacher: Policy, kinds: Iterable[str]) -> None:
        self.kinds = tuple(kinds)
        for kind in self.kinds:
            if kind not in KINDS:
                raise SimError(
                    f"decision kind {kind!r} is not allowed: expected {' | '.join(KINDS)}"
                )
        self.policy, self.teacher = policy, teacher
        self.swapped = 0

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        mine = np.asarray(self.policy(env, obs), dtype=np.int64)
        theirs = np.asarray(self.teacher(env, obs), dtype=np.int64)
        masks = disagreements(mine, theirs)
        swap = np.zeros(mine.shape, dtype=bool)
        for kind in self.kinds:
            swap |= masks[kind]
        assert env.state is not None
        swap &= ~env.state.done[:, None]
        self.swapped += int(swap.sum())
        return np.where(swap, theirs, mine)
