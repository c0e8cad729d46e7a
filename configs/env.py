"""Config sections of the simulator: the problem of ``../shared/spec/MODEL.md`` (``EnvConfig``)
and the wave series behind the risk (``RiskConfig``)."""

from __future__ import annotations

import dataclasses

from configs.schema import doc, require


@dataclasses.dataclass(frozen=True, kw_only=True)
class EnvConfig:
    """The problem of ``../shared/spec/MODEL.md``: UAVs, groups, tasks, costs, horizon, observation
    sizes."""

    n_uavs: int = doc("Number of UAVs N (paper: 50).", 50)
    n_groups: int = doc(
        "Number of groups M (paper: 10); UAVs are split evenly unless group_sizes.", 10
    )
    group_sizes: tuple[int, ...] = doc(
        "Explicit group sizes summing to n_uavs; empty = even split.", ()
    )
    n_tasks: int = doc("Number of tasks W (paper: 400).", 400)
    horizon: int = doc("Episode length T in steps.", 40)
    speed_min: int = doc("Smallest execution speed s_i (integer, uniform).", 1)
    speed_max: int = doc("Largest execution speed s_i (integer, uniform).", 9)
    workload_min: int = doc("Smallest task workload h_k (integer, uniform).", 5)
    workload_max: int = doc("Largest task workload h_k (integer, uniform).", 20)
    dirichlet_alpha: float = doc(
        "Dirichlet concentration of the initial task owners (uneven load).", 0.5
    )
    h_cap: float = doc("Overload threshold H_cap of a queue's total workload.", 80.0)
    kappa: float = doc("Overload factor: execution cost times (1 + kappa * overload).", 0.5)
    eta: float = doc(
        "Reward weight eta per unit of work done (0.5 = the risk-averse operator setting).", 1.0
    )
    c_intra: float = doc("Intra-group migration cost per 50 m of distance.", 0.05)
    c_inter: float = doc("Inter-group migration base cost; times 1 + centre distance / 400 m.", 1.0)
    area_m: float = doc("Side of the square area B in metres.", 1000.0)
    centre_radius_m: float = doc("Radius of the circle the group centres lie on, metres.", 400.0)
    member_std_m: float = doc(
        "Standard deviation of members around their group centre, metres.", 50.0
    )
    q_max: int = doc("Largest queue length; a migration that would exceed it fails.", 64)
    p_damage: float = doc("Damage probability factor p_damage * v * (1 + overload); 0 = off.", 0.0)
    queue_obs: int = doc("K: smallest remaining workloads shown in the observation.", 4)
    risk_history: int = doc("L: past risk values in the observation (temporal attention).", 8)

    def __post_init__(self) -> None:
        require(self.n_uavs >= 2, "env.n_uavs", self.n_uavs, "an integer >= 2")
        n_groups = self.n_groups
        require(1 <= n_groups <= self.n_uavs, "env.n_groups", n_groups, f"1..{self.n_uavs}")
        if self.group_sizes:
            require(
                len(self.group_sizes) == self.n_groups
                and sum(self.group_sizes) == self.n_uavs
                and min(self.group_sizes) >= 1,
                "env.group_sizes",
                list(self.group_sizes),
                f"{self.n_groups} positive sizes summing to {self.n_uavs}",
            )
        require(self.n_tasks >= 1, "env.n_tasks", self.n_tasks, "an integer >= 1")
        require(self.horizon >= 1, "env.horizon", self.horizon, "an integer >= 1")
        require(
            1 <= self.speed_min <= self.speed_max,
            "env.speed_min",
            self.speed_min,
            f"1..speed_max ({self.speed_max})",
        )
        require(
            1 <= self.workload_min <= self.workload_max,
            "env.workload_min",
            self.workload_min,
            f"1..workload_max ({self.workload_max})",
        )
        require(self.dirichlet_alpha > 0, "env.dirichlet_alpha", self.dirichlet_alpha, "> 0")
        require(self.h_cap > 0, "env.h_cap", self.h_cap, "> 0")
        require(self.kappa >= 0, "env.kappa", self.kappa, ">= 0")
        require(self.eta >= 0, "env.eta", self.eta, ">= 0")
        require(self.c_intra >= 0, "env.c_intra", self.c_intra, ">= 0")
        require(self.c_inter >= 0, "env.c_inter", self.c_inter, ">= 0")
        require(self.area_m > 0, "env.area_m", self.area_m, "> 0")
        require(self.centre_radius_m >= 0, "env.centre_radius_m", self.centre_radius_m, ">= 0")
        require(self.member_std_m >= 0, "env.member_std_m", self.member_std_m, ">= 0")
        require(self.q_max >= 1, "env.q_max", self.q_max, "an integer >= 1")
        require(0 <= self.p_damage <= 1, "env.p_damage", self.p_damage, "0..1")
        require(self.queue_obs >= 1, "env.queue_obs", self.queue_obs, "an integer >= 1")
        require(self.risk_history >= 1, "env.risk_history", self.risk_history, "an integer >= 1")

    @property
    def sizes(self) -> tuple[int, ...]:
        """Group sizes, explicit or the even split (earlier groups take the remainder)."""
        if self.group_sizes:
            return self.group_sizes
        base, extra = divmod(self.n_uavs, self.n_groups)
        return tuple(base + (1 if g < extra else 0) for g in range(self.n_groups))


RISK_SOURCES = ("synthetic", "mooloolaba", "ndbc", "constant")


@dataclasses.dataclass(frozen=True, kw_only=True)
class RiskConfig:
    """Where the environment risk v_t comes from and how it is sampled."""

    source: str = doc(
        "synthetic | mooloolaba | ndbc | constant (the series behind v_t).", "synthetic"
    )
    path: str = doc(
        "Data file for mooloolaba/ndbc; empty = $HAMRL_DATA_DIR, else the package's sim/data.", ""
    )
    stride: int = doc("Samples of the series per environment step (6 = 3 h of 30-min data).", 6)
    group_lag: int = doc("Group m sees v_t at a lag of m * group_lag steps (0 = one series).", 0)
    constant: float = doc("Risk value when source = constant (tests).", 0.3)
    synthetic_length: int = doc("Samples in the built-in synthetic series.", 43726)
    synthetic_seed: int = doc(
        "Seed of the built-in synthetic series (fixed: same series every run).", 2017
    )
    forecast_fit: str = doc(
        "Series the causal risk forecast (planner_causal, horizon_dp) is fitted on: empty = the"
        " episodes' own series; a source name = that series (e.g. the training data's, to"
        " evaluate the rules on other wave data as a learner is: without its statistics).",
        "",
    )

    def __post_init__(self) -> None:
        require(self.source in RISK_SOURCES, "risk.source", self.source, " | ".join(RISK_SOURCES))
        fit = self.forecast_fit
        require(fit in ("", *RISK_SOURCES), "risk.forecast_fit", fit,
                "empty (own series) | " + " | ".join(RISK_SOURCES))  # fmt: skip
        require(self.stride >= 1, "risk.stride", self.stride, "an integer >= 1")
        require(self.group_lag >= 0, "risk.group_lag", self.group_lag, "an integer >= 0")
        require(0 <= self.constant <= 1, "risk.constant", self.constant, "0..1")
        length = self.synthetic_length
        require(length >= 64, "risk.synthetic_length", length, ">= 64")
