"""The run configuration: the swarm's section and every layer's in one frozen object, from TOML."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from configs.bus import BudgetConfig, BusConfig
from configs.env import EnvConfig, RiskConfig
from configs.offline import OfflineConfig
from configs.record import RecordConfig
from configs.retired import check_overrides, upgrade
from configs.schema import apply_overrides, doc, from_mapping, read_toml, require
from configs.train import MaacConfig, MappoConfig, TrainConfig

POLICY_NAMES = (
    "nntm",
    "exec_if_pays",
    "nntm_pays",
    "nntm_horizon",
    "risk_threshold",
    "always_execute",
    "random",
    "planner",
)
"""The reference policies (``sim.policies.POLICIES``; a test keeps the two the same)."""
RESEARCH_POLICY_NAMES = (
    "standby",
    "nntm_groups",
    "horizon_dp",
    "dp_sends",
    "dp_sends_all",
    "dp_local",
    "dp_reports",
    "planner_causal",
    "planner_greedy",
)
"""The rules and planners of the experiments, the research recipes' teachers and the value
inputs' rules (``sim.policies.research.RESEARCH_POLICIES``; a test keeps the two the same)."""


ONLINE_MODES = ("traffic", "simulator", "log")
"""What the swarm's online learner learns from (``swarm.online``)."""
BEHAVIOURS = ("auto", "decode", "sample")
"""How an actor UAV picks its action (``swarm.behaviour``)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class SwarmConfig:
    """The process swarm: lock-step deadlines, episodes, supervision."""

    episodes: int = doc("Episodes the world runs before the swarm stops.", 3)
    seed: int = doc("Seed of the first episode (episode e uses seed + e).", 0)
    phase_deadline_ms: float = doc("Deadline of each lock-step phase in ms.", 100.0)
    learn: bool = doc("Run the learner process (false = act on fixed weights).", True)
    weights_every: int = doc("Learner publishes weights every this many updates.", 50)
    restart: str = doc("Restart policy for crashed UAVs and learner: always | never.", "always")
    max_restarts: int = doc("Restarts per process before the supervisor gives up on it.", 5)
    online: str = doc(
        "Where the online learner learns from: traffic (the world's step records as received:"
        " the acts' behaviour probabilities and versions, per-agent rewards, the messages as"
        " delivered; V-trace and PPO's clip on the recorded probabilities, learner.online) |"
        " simulator (train.update=ppo: PPO iterations on simulator episodes with the swarm's own"
        " episode seeds, after each swarm episode) | log (off-policy updates from the step"
        " records, MADDPG-style).",
        "traffic",
    )
    behaviour: str = doc(
        "How an actor UAV picks its action: auto (sample while the learner learns from the"
        " traffic, decode otherwise) | decode (the shipped decoding: argmax or type-first) |"
        " sample (from the actor's softmax, the probability recorded in each act).",
        "auto",
    )
    max_lag: int = doc(
        "online = traffic: a step whose behaviour is more than this many weights versions behind"
        " the learner is not trained on (dropped as stale; an earlier episode is no longer"
        " reused).",
        4,
    )
    round_episodes: int = doc(
        "online = traffic: episodes per training round, the new ones plus the most recent"
        " earlier ones still within max_lag (each episode is reused in about this many rounds).",
        4,
    )
    epsilon: float = doc(
        "Exploration for data collection: each UAV takes a uniformly random legal action with"
        " this probability instead of its policy's (recorded in each act with the behaviour's"
        " probability of it; 0 = the policy's own actions).",
        0.0,
    )
    online_iters: int = doc(
        "online = simulator: PPO iterations (of train.n_envs episodes) per swarm episode.", 2
    )
    gate_episodes: int = doc(
        "Validation episodes (seeds train.eval_seed ..) on which new weights must score no worse"
        " than the UAVs' current ones before they are promoted (0 = promote every candidate).",
        16,
    )
    references: tuple[str, ...] = doc(
        "Reference policies run in-process on every swarm episode's seed (summary.json,"
        " episodes.png).",
        ("nntm", "nntm_pays", "nntm_horizon", "planner"),
    )

    def __post_init__(self) -> None:
        require(self.episodes >= 1, "swarm.episodes", self.episodes, ">= 1")
        require(
            self.phase_deadline_ms > 0, "swarm.phase_deadline_ms", self.phase_deadline_ms, "> 0"
        )
        require(self.weights_every >= 1, "swarm.weights_every", self.weights_every, ">= 1")
        require(
            self.restart in ("always", "never"), "swarm.restart", self.restart, "always | never"
        )
        require(self.max_restarts >= 0, "swarm.max_restarts", self.max_restarts, ">= 0")
        require(self.online in ONLINE_MODES, "swarm.online", self.online, " | ".join(ONLINE_MODES))
        require(
            self.behaviour in BEHAVIOURS, "swarm.behaviour", self.behaviour, " | ".join(BEHAVIOURS)
        )
        require(self.max_lag >= 0, "swarm.max_lag", self.max_lag, ">= 0")
        require(self.round_episodes >= 1, "swarm.round_episodes", self.round_episodes, ">= 1")
        require(self.online_iters >= 0, "swarm.online_iters", self.online_iters, ">= 0")
        require(0.0 <= self.epsilon <= 1.0, "swarm.epsilon", self.epsilon, "0 .. 1")
        require(self.gate_episodes >= 0, "swarm.gate_episodes", self.gate_episodes, ">= 0")
        known = (*POLICY_NAMES, *RESEARCH_POLICY_NAMES)
        for name in self.references:
            require(name in known, "swarm.references", name, " | ".join(known))


@dataclasses.dataclass(frozen=True, kw_only=True)
class RunConfig:
    """Everything a run needs; each section is one component's config."""

    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    risk: RiskConfig = dataclasses.field(default_factory=RiskConfig)
    bus: BusConfig = dataclasses.field(default_factory=BusConfig)
    budget: BudgetConfig = dataclasses.field(default_factory=BudgetConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    maac: MaacConfig = dataclasses.field(default_factory=MaacConfig)
    mappo: MappoConfig = dataclasses.field(default_factory=MappoConfig)
    swarm: SwarmConfig = dataclasses.field(default_factory=SwarmConfig)
    record: RecordConfig = dataclasses.field(default_factory=RecordConfig)
    offline: OfflineConfig = dataclasses.field(default_factory=OfflineConfig)


def learns_from_traffic(cfg: RunConfig) -> bool:
    """Whether the swarm's learner learns from the traffic (``swarm.online = traffic`` with the
    PPO trainer; with ``train.update = maddpg`` it runs the log mode)."""
    return cfg.swarm.learn and cfg.swarm.online == "traffic" and cfg.train.update == "ppo"


def uav_samples(cfg: RunConfig) -> bool:
    """Whether actor UAVs sample their actions (``swarm.behaviour``; auto: while the learner
    learns from the traffic)."""
    if cfg.swarm.behaviour == "auto":
        return learns_from_traffic(cfg)
    return cfg.swarm.behaviour == "sample"


DEFAULT_CONFIG = Path(__file__).resolve().parent / "demo.toml"


def load_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> RunConfig:
    """Read a TOML file (None = built-in defaults), apply ``--set`` overrides, validate."""
    return config_from_data(read_toml(path) if path is not None else {}, overrides)


def config_from_data(data: Mapping[str, Any], overrides: Iterable[str] = ()) -> RunConfig:
    """The ``RunConfig`` of TOML data (a run's stored config read into this version's keys,
    ``configs.retired``) with ``--set`` overrides applied; a retired key is a one-line error."""
    overrides = list(overrides)
    check_overrides(overrides)
    return from_mapping(RunConfig, apply_overrides(upgrade(data), overrides))


def replace(cfg: RunConfig, **sections: Any) -> RunConfig:
    """A copy of ``cfg`` with fields of sections changed: ``replace(cfg, env={"n_tasks": 200})``."""
    changed = {
        name: dataclasses.replace(getattr(cfg, name), **values) for name, values in sections.items()
    }
    return dataclasses.replace(cfg, **changed)
