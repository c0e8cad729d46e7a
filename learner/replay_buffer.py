"""Ring replay buffer of joint transitions (all agents of one episode step), numpy storage."""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)


class ReplayBuffer:
    """Fixed-capacity arrays, one row per joint transition; ``sample`` draws uniform rows.

    ``fields`` maps a name to (per-row shape, dtype). Capacity is ``min(capacity, what fits in
    max_bytes)`` (the paper's 1e6 joint transitions of 50 agents would need tens of GB).
    """

    def __init__(
        self, fields: dict[str, tuple[tuple[int, ...], type]], capacity: int, max_bytes: float
    ) -> None:
        row = sum(int(np.prod(shape)) * np.dtype(dt).itemsize for shape, dt in fields.values())
        fit = max(1, int(max_bytes // max(row, 1)))
        if fit < capacity:
            log.warning(
                "replay buffer capacity %d -> %d (%.0f MB at %d bytes per transition)",
                capacity,
                fit,
                max_bytes / 1e6,
                row,
            )
        self.capacity = min(capacity, fit)
        self.row_bytes = row
        self.data: dict[str, np.ndarray] = {
            k: np.zeros((self.capacity, *shape), dtype=dt) for k, (shape, dt) in fields.items()
        }
        self.cursor = 0
        self.size = 0

    def add(self, batch: dict[str, np.ndarray]) -> None:
        """Append ``B`` rows (every field with leading dim B)."""
        n = len(next(iter(batch.values())))
        idx = (self.cursor + np.arange(n)) % self.capacity
        for k, arr in self.data.items():
            arr[idx] = batch[k]
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        idx = rng.integers(0, self.size, size=n)
        return {k: arr[idx] for k, arr in self.data.items()}

    def state_dict(self) -> dict[str, object]:
        """Contents up to ``size`` and the cursor (so a resumed run samples the same rows)."""
        return {
            "cursor": self.cursor,
            "size": self.size,
            "data": {k: v[: self.size].copy() for k, v in self.data.items()},
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        size = int(state["size"])  # type: ignore[call-overload]
        data = state["data"]
        assert isinstance(data, dict)
        for k, arr in self.data.items():
            arr[:size] = np.asarray(data[k])
        self.size, self.cursor = size, int(state["cursor"])  # type: ignore[call-overload]
