"""Policies that act from an agent's local observation alone, so a UAV process can run them.

``nntm_local`` is the NNTM heuristic of ``../shared/spec/MODEL.md`` computed from the flat
observation only: an overloaded UAV (H_i > H_cap) migrates its head task to the nearest alive group
mate below H_cap (nearest = smallest intra-group migration cost, ties to the lower slot), otherwise
it executes; risk-unaware. It is vectorised over any leading dims and is the same code in-process
(``as_policy``) and in a UAV process. Besides the observation it needs only what every UAV knows
from the configuration: its own index and the indices of its group mates.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from configs.env import EnvConfig
from sim.env import BatchEnv
from sim.obs import MateField, Observation, ObsLayout, OwnField, static_parts

# (flat [..., D], uav ids [...]) -> actions [...]
LocalPolicy = Callable[[np.ndarray, np.ndarray], np.ndarray]
# (one flat row [D], its uav id) -> its action: the same rule on one row in plain Python
OneRow = Callable[[np.ndarray, int], int]


def nntm_local(env: EnvConfig) -> LocalPolicy:
    """NNTM from flat observations; ``ids`` gives the UAV index of each row."""
    layout = ObsLayout.from_config(env)
    sizes = np.asarray(env.sizes)
    mate_ids = static_parts(sizes, np.repeat(np.arange(len(sizes)), sizes))[0]  # [N, G]
    queue_length, alive = layout.own_col(OwnField.QUEUE_LENGTH), layout.own_col(OwnField.ALIVE)
    load = layout.own_col(OwnField.LOAD)

    def act(flat: np.ndarray, ids: np.ndarray) -> np.ndarray:
        parts = layout.split(np.asarray(flat, dtype=np.float64))
        own, mates, valid = parts["own"], parts["mates"], parts["mate_mask"]
        ids = np.asarray(ids)
        has_task = (own[..., queue_length] > 0) & (own[..., alive] > 0.5)
        overloaded = own[..., load] > 1.0  # H_i / H_cap
        candidate = (
            valid
            & (mates[..., MateField.ALIVE] > 0.5)
            & (mates[..., MateField.LOAD] < 1.0)  # H_j / H_cap
            & (mates[..., MateField.IS_SELF] < 0.5)
        )
        cost = np.where(candidate, mates[..., MateField.INTRA_COST], np.inf)
        slot = np.argmin(cost, axis=-1)
        found = np.isfinite(np.min(cost, axis=-1))
        target = mate_ids[ids, slot]
        return np.where(
            has_task & overloaded & found, target + 1, np.where(has_task, ids + 1, 0)
        ).astype(np.int64)

    act.one = nntm_one_row(env)  # type: ignore[attr-defined]
    return act


def nntm_one_row(env: EnvConfig) -> OneRow:
    """``nntm_local`` for one UAV's row in plain Python: the same action, without the ~20 numpy
    calls per row that dominated a UAV process's policy time (``tests/test_sim_policies.py``
    checks the two agree)."""
    layout = ObsLayout.from_config(env)
    sizes = np.asarray(env.sizes)
    mate_ids = static_parts(sizes, np.repeat(np.arange(len(sizes)), sizes))[0].tolist()
    queue_length, alive = layout.own_col(OwnField.QUEUE_LENGTH), layout.own_col(OwnField.ALIVE)
    load = layout.own_col(OwnField.LOAD)
    start = layout.own_dim  # the mates' rows, then their mask
    width, slots = len(MateField), layout.max_group
    mask_at = start + slots * width

    def one(flat: np.ndarray, uav: int) -> int:
        row = flat.tolist()
        if not (row[queue_length] > 0 and row[alive] > 0.5):
            return 0
        if not row[load] > 1.0:
            return uav + 1
        best, slot = float("inf"), -1
        for j in range(slots):
            m = start + j * width
            if (
                row[mask_at + j] > 0.5
                and row[m + MateField.ALIVE] > 0.5
                and row[m + MateField.LOAD] < 1.0
                and row[m + MateField.IS_SELF] < 0.5
                and row[m + MateField.INTRA_COST] < best
            ):
                best, slot = row[m + MateField.INTRA_COST], j
        return mate_ids[uav][slot] + 1 if slot >= 0 else uav + 1

    return one


def as_policy(local: LocalPolicy) -> Callable[[BatchEnv, Observation], np.ndarray]:
    """Run a local policy in-process on a ``BatchEnv`` observation (every agent on its own row)."""

    def policy(env: BatchEnv, obs: Observation) -> np.ndarray:
        ids = np.broadcast_to(np.arange(env.N), (env.B, env.N))
        return local(obs.flat, ids)

    return policy


LOCAL_POLICIES: dict[str, Callable[[EnvConfig], LocalPolicy]] = {"nntm": nntm_local}
