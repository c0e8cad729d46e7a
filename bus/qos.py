"""QoS presets per message kind: reliability, congestion, priority, express, receive queue."""

from __future__ import annotations

import dataclasses

import zenoh

RING = "ring"  # latest-wins: a full queue drops its oldest sample (counted)
FIFO = "fifo"  # every message counts: a full queue drops the newest sample (counted)


@dataclasses.dataclass(frozen=True)
class QoS:
    """How one kind of message travels and is queued on receipt."""

    reliability: zenoh.Reliability
    congestion_control: zenoh.CongestionControl
    priority: zenoh.Priority
    express: bool
    queue: str
    capacity: int

    def publisher_kwargs(self) -> dict[str, object]:
        """Keyword arguments of ``Session.declare_publisher``."""
        return {
            "reliability": self.reliability,
            "congestion_control": self.congestion_control,
            "priority": self.priority,
            "express": self.express,
        }


_R, _BE = zenoh.Reliability.RELIABLE, zenoh.Reliability.BEST_EFFORT
_BLOCK, _DROP = zenoh.CongestionControl.BLOCK, zenoh.CongestionControl.DROP
_P = zenoh.Priority

# ../shared/spec/ARCHITECTURE.md: control, step, act and weights are RELIABLE + BLOCK; telemetry
# may DROP.
# In the lock-step swarm obs, report and msg sit on every step's critical path too: a drop there
# is invisible to the framework (Zenoh does not report it) and costs a whole phase deadline, so they
# BLOCK as well. Bandwidth is bounded by the budget. None goes express: Zenoh then batches what is
# queued at once (the world's 50 observations, the router's reports to one UAV) into fewer frames
# and system calls, and a lock step of 50 UAV processes on 2 cores ran 14% more steps per second
# than with act/obs/report/msg express (docs/perf.md, "Batched frames"); a lone message is still
# sent at once.
PRESETS: dict[str, QoS] = {
    "ctl": QoS(_R, _BLOCK, _P.INTERACTIVE_HIGH, False, FIFO, 256),
    "act": QoS(_R, _BLOCK, _P.INTERACTIVE_LOW, False, FIFO, 4096),
    "obs": QoS(_R, _BLOCK, _P.DATA_HIGH, False, FIFO, 1024),
    "msg": QoS(_R, _BLOCK, _P.DATA_HIGH, False, RING, 256),
    "report": QoS(_R, _BLOCK, _P.DATA_HIGH, False, RING, 1024),
    "step": QoS(_R, _BLOCK, _P.DATA, False, FIFO, 4096),
    "weights": QoS(_R, _BLOCK, _P.DATA_LOW, False, RING, 2),
    "stats": QoS(_BE, _DROP, _P.BACKGROUND, False, RING, 256),
}
# What a subscription to many kinds at once (the recorder's run prefix) uses.
ANY = QoS(_R, _BLOCK, _P.DATA, False, FIFO, 65536)


def preset(kind: str | None) -> QoS:
    """The preset of a message kind (``None``: the catch-all FIFO of ``ANY``)."""
    if kind is None:
        return ANY
    try:
        return PRESETS[kind]
    except KeyError:
        raise ValueError(
            f"kind={kind!r} is not allowed: expected one of {', '.join(PRESETS)}"
        ) from None


def publisher_options(kind: str) -> dict[str, object]:
    """``Session.declare_publisher`` keyword arguments of a kind's preset."""
    return preset(kind).publisher_kwargs()
