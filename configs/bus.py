"""Config sections of the bus: Zenoh sessions and the bandwidth budget."""

from __future__ import annotations

import dataclasses

from configs.schema import doc, require

MODES = ("peer", "client", "router")
BUDGET_POLICIES = ("skip", "degrade")
BUDGET_CLOCKS = ("step", "wall")


@dataclasses.dataclass(frozen=True, kw_only=True)
class BusConfig:
    """How a process reaches the Zenoh bus (shared by every `hamrl` sub-command on the bus)."""

    mode: str = doc("Zenoh mode of this process: peer | client | router.", "client")
    connect: tuple[str, ...] = doc("Endpoints to connect to, e.g. tcp/127.0.0.1:7447.", ())
    listen: tuple[str, ...] = doc("Endpoints to listen on (routers, or peers that accept).", ())
    router_port: int = doc(
        "Loopback port of the router the launcher hosts (0 = pick a free one).", 0
    )
    multicast_scouting: bool = doc(
        "Zenoh multicast scouting (off: the launcher's router is known).", False
    )
    timestamping: bool = doc("Enable Zenoh timestamps in peer/client mode.", True)
    shared_memory: bool = doc(
        "Zenoh's shared-memory transport between processes of one host (off: every message goes"
        " over the link; on, each process that publishes messages over 3 kB maps a 16 MiB pool"
        " into every receiver, which shows in their RSS: docs/swarm.md, Soak).",
        False,
    )
    lease_ms: int = doc("Transport lease in ms (how fast a dead peer is noticed).", 3000)
    run: str = doc("Run id: isolates runs under hamrl/v1/<run>/...", "demo")
    user: str = doc("User name for the router's user/password authentication ('' = none).", "")
    password_env: str = doc(
        "Environment variable holding the password of `user` (never put it in a file).",
        "HAMRL_BUS_PASSWORD",
    )
    hmac_key_env: str = doc(
        "Environment variable holding the weights HMAC key (unset = weights are not signed).",
        "HAMRL_WEIGHTS_KEY",
    )
    stats_period_s: float = doc("Seconds between two published stats messages (0 = never).", 1.0)
    tls_ca: str = doc(
        "CA certificate (PEM) that signs the routers' certificates; set = TLS on every link "
        "(tls/ endpoints only; make one with `hamrl bus certs`).",
        "",
    )
    tls_cert: str = doc(
        "This process's certificate (PEM): routers listen with it; under tls_mutual every "
        "process presents it.",
        "",
    )
    tls_key: str = doc("Private key (PEM) of tls_cert.", "")
    tls_mutual: bool = doc(
        "Mutual TLS: routers accept only processes presenting a certificate signed by tls_ca.",
        False,
    )

    def __post_init__(self) -> None:
        require(self.mode in MODES, "bus.mode", self.mode, " | ".join(MODES))
        require(0 <= self.router_port <= 65535, "bus.router_port", self.router_port, "0..65535")
        require(self.lease_ms >= 100, "bus.lease_ms", self.lease_ms, ">= 100")
        require(
            bool(self.run) and all(c.isalnum() or c in "-_" for c in self.run),
            "bus.run",
            self.run,
            "letters, digits, '-' and '_'",
        )
        for name in ("connect", "listen"):
            for endpoint in getattr(self, name):
                require(
                    "/" in endpoint and endpoint.split("/", 1)[0] in ("tcp", "udp", "tls", "quic"),
                    f"bus.{name}",
                    endpoint,
                    "endpoints like tcp/127.0.0.1:7447 (tcp, udp, tls or quic)",
                )
        require(self.stats_period_s >= 0, "bus.stats_period_s", self.stats_period_s, ">= 0")
        if self.tls_ca:  # TLS on every link: no plain endpoint may slip through
            for name in ("connect", "listen"):
                for endpoint in getattr(self, name):
                    require(
                        endpoint.startswith("tls/"),
                        f"bus.{name}",
                        endpoint,
                        "tls/HOST:PORT endpoints only, since bus.tls_ca is set",
                    )
        require(
            not self.tls_mutual or bool(self.tls_ca),
            "bus.tls_mutual",
            self.tls_mutual,
            "false unless bus.tls_ca is set",
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class BudgetConfig:
    """The bandwidth budget on group messages and reports, and the compression it controls."""

    intra_bytes_per_s: float = doc(
        "Budget per sender for intra-group reports, bytes/s (0 = unlimited).", 0.0
    )
    inter_bytes_per_s: float = doc(
        "Budget per leader for inter-group messages, bytes/s (0 = unlimited).", 0.0
    )
    burst_s: float = doc("Bucket depth in seconds of budget.", 1.0)
    step_s: float = doc("Seconds per lock-step (the per-step view of the budget).", 0.1)
    clock: str = doc(
        "Refill the buckets per lock step of step_s (step) or by the monotonic clock (wall).",
        "step",
    )
    policy: str = doc(
        "Over budget: skip (keep last message, age counted) | degrade (fewer bits).", "skip"
    )
    d_msg: int = doc("Values in a group message after projection.", 8)
    bits: int = doc("Quantisation bits per message value (1..32; 32 = float32).", 8)
    min_bits: int = doc("Fewest bits the degrade policy goes down to.", 1)
    no_messages: bool = doc(
        "Drop inter-group messages entirely (the no-message end of ablations).", False
    )

    def __post_init__(self) -> None:
        for name in ("intra_bytes_per_s", "inter_bytes_per_s"):
            require(getattr(self, name) >= 0, f"budget.{name}", getattr(self, name), ">= 0")
        require(self.burst_s > 0, "budget.burst_s", self.burst_s, "> 0")
        require(self.step_s > 0, "budget.step_s", self.step_s, "> 0")
        require(self.clock in BUDGET_CLOCKS, "budget.clock", self.clock, " | ".join(BUDGET_CLOCKS))
        require(
            self.policy in BUDGET_POLICIES,
            "budget.policy",
            self.policy,
            " | ".join(BUDGET_POLICIES),
        )
        require(1 <= self.d_msg <= 1024, "budget.d_msg", self.d_msg, "1..1024")
        require(1 <= self.bits <= 32, "budget.bits", self.bits, "1..32")
        require(
            1 <= self.min_bits <= self.bits, "budget.min_bits", self.min_bits, f"1..{self.bits}"
        )
