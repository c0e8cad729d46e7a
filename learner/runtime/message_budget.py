"""The per-step view of the inter-group message budget that the trainer trains under.

One token bucket per (episode, group leader) in bytes: depth ``inter_bytes_per_s * burst_s``,
refilled by ``inter_bytes_per_s * step_s`` each lock-step, starting full. A message of ``d_msg``
values at ``b`` bits costs ``payload_bytes(d_msg, b) + MSG_OVERHEAD_BYTES`` (lo/hi float32 plus
key, sequence and sender id). Over budget, ``skip`` withholds the message (receivers keep the last
delivered one; its age grows) and ``degrade`` sends it at the most bits in ``min_bits..bits`` that
fit, or skips when none do. ``inter_bytes_per_s = 0`` is unlimited; ``no_messages`` delivers none.
Whether a message goes out depends only on the bucket and the byte count, never on its values,
so the decision for step t+1 is known at the end of step t and stored with each transition.

The bit choice is ``bus.budget.choose_bits`` and the per-message overhead is what
``bus.budget.group_msg_overhead`` measures on the wire (key, header and fields of a real encoded
``GroupMsg``), so the trainer spends its buckets exactly as a swarm leader does.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from bus.budget import BatchBudget, group_msg_overhead
from bus.keys import INTER
from bus.quant import payload_bytes
from configs.bus import BudgetConfig

# Wire bytes of a group message beyond its codes, as the swarm sends it (run "demo", group 0).
MSG_OVERHEAD_BYTES = group_msg_overhead("demo", 0)


@dataclasses.dataclass
class MessageChannel:
    """What the receivers hold of each leader's message in B episodes: ``[B, M]`` state."""

    budget: BudgetConfig
    batch: int
    n_groups: int
    msg_dim: int
    buckets: BatchBudget = dataclasses.field(init=False)  # the leaders' inter-group buckets
    held: np.ndarray = dataclasses.field(init=False)  # [B, M, d] last delivered message
    avail: np.ndarray = dataclasses.field(init=False)  # [B, M] ever delivered this episode
    age: np.ndarray = dataclasses.field(init=False)  # [B, M] steps since last delivery
    delivered: np.ndarray = dataclasses.field(init=False)  # [B, M] decision for the next step
    bits: np.ndarray = dataclasses.field(init=False)  # [B, M] bits of that delivery

    def __post_init__(self) -> None:
        B, M = self.batch, self.n_groups
        self.buckets = BatchBudget(self.budget, (B, M))
        self.held = np.zeros((B, M, self.msg_dim), np.float32)
        self.avail = np.zeros((B, M), bool)
        self.age = np.zeros((B, M), np.float32)
        self.delivered = np.zeros((B, M), bool)
        self.bits = np.full((B, M), self.budget.bits, np.int64)
        self.started = False

    @property
    def tokens(self) -> np.ndarray:
        """``[B, M]`` bytes left in each leader's inter-group bucket."""
        return self.buckets.buckets[INTER].tokens

    def message_bytes(self, bits: np.ndarray | int) -> np.ndarray:
        return np.asarray(payload_bytes(self.msg_dim, bits)) + MSG_OVERHEAD_BYTES

    def decide(self, has_leader: np.ndarray) -> None:
        """Spend the buckets for the coming step: sets ``delivered`` and ``bits`` ``[B, M]``
        (``bus.budget.BatchBudget.send``: skip or degrade, unlimited, no messages)."""
        bits = self.buckets.send(self.msg_dim, MSG_OVERHEAD_BYTES, want=has_leader, link=INTER)
        self.delivered = bits > 0
        self.bits = np.where(self.delivered, bits, self.budget.bits).astype(np.int64)

    def receive(self, sent: np.ndarray) -> None:
        """Apply this step's deliveries of ``sent [B, M, d]`` (as quantised at ``bits``)."""
        d = self.delivered
        self.held = np.where(d[..., None], sent, self.held).astype(np.float32)
        self.avail = self.avail | d
        self.age = np.where(d, 0.0, self.age + 1.0).astype(np.float32)

    def begin_step(self, new_episode: np.ndarray, has_leader: np.ndarray) -> None:
        """Refill (after the first step), forget new episodes' messages, decide this step's sends.

        ``new_episode [B]`` marks episodes at t = 0, ``has_leader [B, M]`` groups with a leader.
        """
        if self.started:
            self.buckets.step()
        self.started = True
        done = np.asarray(new_episode, bool)[:, None]
        self.held = np.where(done[..., None], 0.0, self.held).astype(np.float32)
        self.avail = self.avail & ~done
        self.age = np.where(done, 0.0, self.age).astype(np.float32)
        self.decide(np.asarray(has_leader, bool))

    def snapshot(self) -> dict[str, np.ndarray]:
        """What a transition stores to rebuild this step's messages: held (stale), decisions."""
        return {
            "held": self.held.copy(),
            "avail": self.avail.copy(),
            "age": self.age.copy(),
            "delivered": self.delivered.copy(),
            "bits": self.bits.copy(),
        }

    def state_dict(self) -> dict[str, np.ndarray]:
        return {
            "tokens": self.tokens.copy(),
            "started": np.asarray(self.started),
            **self.snapshot(),
        }

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.tokens[...] = np.asarray(state["tokens"])
        for name in ("held", "avail", "age", "delivered", "bits"):
            setattr(self, name, np.asarray(state[name]).copy())
        self.started = bool(state["started"])


def received(fresh: np.ndarray, snap: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """(messages, avail, ages) the receivers use at a step, from the fresh ones and a snapshot."""
    d = snap["delivered"]
    msgs = np.where(d[..., None], fresh, snap["held"])
    return msgs, snap["avail"] | d, np.where(d, 0.0, snap["age"] + 1.0)
