"""The batch simulator of ``../shared/spec/MODEL.md``: B independent episodes stepped at once, pure
numpy in the step.

Layout: UAVs are numbered 0..N-1 and grouped in contiguous blocks (group sizes from the config);
tasks are numbered 0..W-1 per episode. Actions are integers in 0..N: 0 standby, ``i + 1`` (own
index plus one) execute the head task, ``j + 1`` for another UAV ``j`` migrate the head task to
``j``. Every per-episode random draw comes from that episode's own seed, so an episode is the same
whatever the batch size (reset draws per episode; the step uses a counter-based hash).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from configs.env import EnvConfig, RiskConfig
from sim.credit import handoff
from sim.equations import (
    agent_reward,
    elect_leaders,
    execution_cost,
    execution_work,
    overload,
    queue_loads,
)
from sim.errors import SimError
from sim.obs import Observation, ObsLayout, build_observation, obs_plan, static_parts
from sim.risk import risk_series

METRIC_NAMES = (
    "completion_rate",
    "total_cost",
    "cost_exec",
    "cost_intra",
    "cost_inter",
    "reward",
    "migrations",
    "migrations_intra",
    "migrations_inter",
    "migrations_failed",
    "illegal_actions",
    "mean_exec_risk",
    "damaged",
    "steps",
    "work_done",
)


def _hash_uniform(seed: np.ndarray, t: np.ndarray, agent: np.ndarray) -> np.ndarray:
    """Counter-based uniform(0, 1) from (episode seed, step, agent): splitmix64 finaliser."""
    with np.errstate(over="ignore"):
        z = (
            seed.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
            + t.astype(np.uint64) * np.uint64(0xBF58476D1CE4E5B9)
            + agent.astype(np.uint64) * np.uint64(0x94D049BB133111EB)
            + np.uint64(0x2545F4914F6CDD1D)
        )
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) / float(1 << 53)


@dataclasses.dataclass
class EpisodeState:
    """Everything about the B episodes; policies and the planner read it (full information)."""

    seed: np.ndarray  # [B] int64 episode seeds
    t: np.ndarray  # [B] int steps taken
    done: np.ndarray  # [B] bool
    speed: np.ndarray  # [B, N] float execution speeds s_i
    pos: np.ndarray  # [B, N, 2] metres
    centres: np.ndarray  # [B, M, 2] metres
    cost: np.ndarray  # [B, N, N] migration cost l_ij (0 on the diagonal)
    group_cost: np.ndarray  # [B, M, M] inter-group migration cost (0 on the diagonal)
    alive: np.ndarray  # [B, N] bool
    remaining: np.ndarray  # [B, W] float remaining workload (0 = completed)
    owner: np.ndarray  # [B, W] int owner UAV, -1 once completed
    initial_work: np.ndarray  # [B] float total workload at reset
    risk: np.ndarray  # [B, M, L + T] risk window: column L - 1 + t is v_t of group m at step t
    counters: dict[str, np.ndarray]  # per-episode running sums of the metrics
    sent_by: np.ndarray  # [B, W] int the UAV that last migrated the task here, -1 if none


@dataclasses.dataclass(frozen=True)
class Derived:
    """Quantities of the current state that the step, observations and policies all use."""

    load: np.ndarray  # [B, N] H_i, total remaining workload
    qlen: np.ndarray  # [B, N] queue length
    head: np.ndarray  # [B, N] task index of the head (-1 if empty)
    head_work: np.ndarray  # [B, N] remaining workload of the head (0 if empty)
    queue_top: np.ndarray  # [B, N, K] K smallest remaining workloads (0 padded)
    leader: np.ndarray  # [B, M] leader UAV index (-1 if the whole group is damaged)
    risk_now: np.ndarray  # [B, N] v_t of each UAV's region


class BatchEnv:
    """B episodes of the task-migration problem, vectorised over episodes, agents and tasks."""

    def __init__(
        self,
        env: EnvConfig,
        risk: RiskConfig | None = None,
        batch: int = 1,
        auto_reset: bool = False,
        series: np.ndarray | None = None,
    ) -> None:
        if batch < 1:
            raise SimError(f"batch={batch} is not allowed: expected an integer >= 1")
        self.cfg = env
        self.risk_cfg = risk or RiskConfig()
        self.B, self.N, self.M, self.W = batch, env.n_uavs, env.n_groups, env.n_tasks
        self.T, self.L, self.K = env.horizon, env.risk_history, env.queue_obs
        self.auto_reset = auto_reset
        self.sizes = np.asarray(env.sizes)
        self.group_of = np.repeat(np.arange(self.M), self.sizes)  # [N]
        self.group_start = np.r_[0, np.cumsum(self.sizes)[:-1]]  # [M]
        self.layout = ObsLayout.from_config(env)
        self.static_obs = static_parts(self.sizes, self.group_of)
        self._mask: np.ndarray | None = None
        self.series = risk_series(self.risk_cfg) if series is None else np.asarray(series, float)
        stride, lag = self.risk_cfg.stride, self.risk_cfg.group_lag
        need = (self.L + self.T + (self.M - 1) * lag + 1) * stride
        if len(self.series) < need:
            raise SimError(
                f"risk series has {len(self.series)} samples; this config needs at least {need} "
                f"(horizon + risk_history + group lags, times stride {stride})"
            )
        self._keyspan = np.int64((env.workload_max + 1) * self.W)
        self.state: EpisodeState | None = None
        self.derived: Derived | None = None
        self._next_seed: np.ndarray | None = None
        self._plan()

    def _plan(self) -> None:
        """Index arrays fixed by (B, N, M, W): built once so that the step only gathers."""
        B, N, M, W = self.B, self.N, self.M, self.W
        span = int(self._keyspan)
        # sort keys: segment (episode b, owner + 1; 0 = completed) * span + remaining * W + task
        n_seg = B * (N + 1)
        self._key_dtype = np.int32 if n_seg * span < 2**31 else np.int64
        seg_base = np.arange(B, dtype=np.int64)[:, None] * (N + 1) + 1  # [B, 1]
        self._seg_base = seg_base
        self._key_base = (seg_base * span + np.arange(W)).astype(self._key_dtype)  # [B, W]
        self._n_seg = n_seg
        self._slots = np.arange(self.K)  # [K]
        self._me = np.arange(N)  # [N]
        self._me1 = self._me + 1  # [N] the execute action of each agent
        rows = np.arange(B * N).reshape(B, N)
        self._mask_base = rows * (N + 1)  # [B, N] flat offset of (b, i) in the action mask
        self._cost_base = rows * N  # [B, N] flat offset of (b, i, 0) in the cost matrix
        self._task_base = np.arange(B)[:, None] * W  # [B, 1]
        span_r = self.L + self.T
        self._risk_base = (np.arange(B)[:, None] * M + self.group_of[None, :]) * span_r  # [B, N]
        self._leader_key: tuple[np.ndarray, np.ndarray] | None = None
        self._leader: np.ndarray | None = None
        self._risk_cols_cache: np.ndarray | None = None
        self.obs_plan = obs_plan(self)

    # ----------------------------------------------------------------------------- reset
    def _draw_episode(self, seed: int) -> dict[str, np.ndarray]:
        """One episode's initial draws from its own generator (same episode whatever B is)."""
        c, N, M, W = self.cfg, self.N, self.M, self.W
        rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFF, 0x4A4D]))
        speed = rng.integers(c.speed_min, c.speed_max + 1, size=N).astype(np.float64)
        phase = rng.uniform(0, 2 * np.pi)
        angles = phase + 2 * np.pi * np.arange(M) / M
        mid = c.area_m / 2
        radius = c.centre_radius_m if M > 1 else 0.0
        unit = np.empty((M, 2))
        unit[:, 0] = np.cos(angles)
        unit[:, 1] = np.sin(angles)
        centres = mid + radius * unit
        pos = centres[self.group_of] + rng.normal(0.0, c.member_std_m, size=(N, 2))
        pos = np.minimum(np.maximum(pos, 0.0), c.area_m)
        work = rng.integers(c.workload_min, c.workload_max + 1, size=W).astype(np.float64)
        share = rng.dirichlet(np.full(N, c.dirichlet_alpha))
        owner = rng.choice(N, size=W, p=share)
        stride, lag = self.risk_cfg.stride, self.risk_cfg.group_lag
        span = self.L + self.T
        lo = (self.L + (M - 1) * lag) * stride
        hi = len(self.series) - (self.T + 1) * stride
        offset = int(rng.integers(lo, max(hi, lo + 1)))
        idx = offset + self._risk_cols(span, lag, stride)
        risk = self.series[np.minimum(np.maximum(idx, 0), len(self.series) - 1)]
        return {
            "speed": speed,
            "pos": pos,
            "centres": centres,
            "work": work,
            "owner": owner,
            "risk": risk,
        }

    def _risk_cols(self, span: int, lag: int, stride: int) -> np.ndarray:
        """[M, span] sample offsets of each group's risk window (history first), cached."""
        if self._risk_cols_cache is None:
            k = np.arange(span) - (self.L - 1)  # step index of each column, history first
            self._risk_cols_cache = (k[None, :] - (np.arange(self.M) * lag)[:, None]) * stride
        return self._risk_cols_cache

    def _group_cost(self, centres: np.ndarray) -> np.ndarray:
        """[B, M, M] inter-group ``l_ij`` of Eq. 3: ``c_inter (1 + dist(centres) / 400 m)``."""
        cd = np.linalg.norm(centres[:, :, None, :] - centres[:, None, :, :], axis=-1)
        gcost = self.cfg.c_inter * (1.0 + cd / 400.0)
        gcost[:, np.arange(self.M), np.arange(self.M)] = 0.0
        return gcost

    def _cost_matrix(self, pos: np.ndarray, centres: np.ndarray) -> np.ndarray:
        """[B, N, N] migration cost ``T_ij = l_ij`` of Eq. 3: intra-group ``c_intra dist / 50 m``,
        inter-group that of the two groups (``_group_cost``), 0 on the diagonal."""
        c = self.cfg
        dx = pos[:, :, None, 0] - pos[:, None, :, 0]
        dy = pos[:, :, None, 1] - pos[:, None, :, 1]
        dx *= dx
        dy *= dy
        dx += dy
        d = np.sqrt(dx, out=dx)  # the Euclidean norm, exactly as np.linalg.norm computes it
        g = self.group_of
        n, M = len(pos), self.M
        pair = (g[:, None] * M + g[None, :]).ravel()
        inter = np.take(self._group_cost(centres).reshape(n, M * M), pair, axis=1)
        intra = c.c_intra * d / 50.0
        same = g[:, None] == g[None, :]
        cost = np.where(same[None], intra, inter.reshape(n, self.N, self.N))
        cost[:, np.arange(self.N), np.arange(self.N)] = 0.0
        return cost

    def reset(self, seed: int | np.integer[Any] | Sequence[int] | np.ndarray = 0) -> Observation:
        """Start B episodes; an int seeds episode b with ``seed + b``, a sequence or integer
        array of B seeds with ``seed[b]``."""
        if isinstance(seed, (Sequence, np.ndarray)):
            seeds = np.asarray(seed, dtype=np.int64)
        else:
            seeds = np.arange(self.B, dtype=np.int64) + int(seed)
        if seeds.shape != (self.B,):
            raise SimError(f"reset got {seeds.size} seeds for a batch of {self.B}")
        draws = [self._draw_episode(int(s)) for s in seeds]
        stack = {k: np.stack([d[k] for d in draws]) for k in draws[0]}
        self.state = EpisodeState(
            seed=seeds.copy(),
            t=np.zeros(self.B, dtype=np.int64),
            done=np.zeros(self.B, dtype=bool),
            speed=stack["speed"],
            pos=stack["pos"],
            centres=stack["centres"],
            cost=self._cost_matrix(stack["pos"], stack["centres"]),
            group_cost=self._group_cost(stack["centres"]),
            alive=np.ones((self.B, self.N), dtype=bool),
            remaining=stack["work"],
            owner=stack["owner"].astype(np.int64),
            initial_work=stack["work"].sum(axis=1),
            risk=stack["risk"],
            counters={name: np.zeros(self.B) for name in METRIC_NAMES},
            sent_by=np.full((self.B, self.W), -1, dtype=np.int64),
        )
        self._next_seed = seeds + self.B
        self.derived = self._derive()
        return self.observe()

    def _reset_some(self, which: np.ndarray) -> None:
        """Auto-reset the finished episodes ``which`` with fresh seeds (seed + B, + 2B, ...)."""
        assert self.state is not None and self._next_seed is not None
        st = self.state
        rows = np.flatnonzero(which)
        seeds = self._next_seed[rows].copy()
        self._next_seed[rows] += self.B
        # one generator per episode (only at episode ends, not per step); the rest is batched
        draws = [self._draw_episode(int(seed)) for seed in seeds]
        stack = {k: np.stack([d[k] for d in draws]) for k in draws[0]}
        st.seed[rows], st.t[rows], st.done[rows] = seeds, 0, False
        st.speed[rows], st.pos[rows] = stack["speed"], stack["pos"]
        st.centres[rows] = stack["centres"]
        st.cost[rows] = self._cost_matrix(stack["pos"], stack["centres"])
        st.group_cost[rows] = self._group_cost(stack["centres"])
        st.alive[rows] = True
        st.remaining[rows], st.owner[rows] = stack["work"], stack["owner"]
        st.initial_work[rows] = stack["work"].sum(axis=1)
        st.risk[rows] = stack["risk"]
        st.sent_by[rows] = -1
        for arr in st.counters.values():
            arr[rows] = 0.0

    # ----------------------------------------------------------------------------- derived state
    def _derive(self) -> Derived:
        """Loads (``H_i``, Eq. 2), queue lengths, heads and the K smallest workloads with one sort
        over all tasks."""
        st = self.state
        assert st is not None
        B, N, W = self.B, self.N, self.W
        span, kd = int(self._keyspan), self._key_dtype
        key = np.multiply(st.owner, span, dtype=kd)
        work = st.remaining.astype(kd)
        np.multiply(work, W, out=work)
        key += work
        key += self._key_base
        order = np.sort(key, axis=None)
        seg = (st.owner + self._seg_base).ravel()  # completed tasks fall in slot 0 of episode b
        counts = np.bincount(seg, minlength=self._n_seg)
        load = queue_loads(seg, st.remaining.ravel(), self._n_seg)  # Eq. 2
        first = np.cumsum(counts)
        first -= counts
        qlen = np.ascontiguousarray(counts.reshape(B, N + 1)[:, 1:])
        pos = first.reshape(B, N + 1)[:, 1:, None] + self._slots  # [B, N, K]
        keys = order.take(pos, mode="clip")
        keys %= kd(span)
        inq = self._slots < qlen[:, :, None]
        queue_top = np.where(inq, keys // kd(W), 0).astype(np.float64)
        head = np.where(inq[:, :, 0], keys[:, :, 0] % kd(W), -1).astype(np.int64)
        head_work = queue_top[:, :, 0]
        load = np.ascontiguousarray(load.reshape(B, N + 1)[:, 1:])
        col = self.L - 1 + np.minimum(st.t, self.T - 1)
        risk_now = np.take(st.risk, self._risk_base + col[:, None])  # [B, N]
        return Derived(load, qlen, head, head_work, queue_top, self._leaders(), risk_now)

    def _leaders(self) -> np.ndarray:
        """[B, M] leader of each group (Eq. 12, ``sim.equations.elect_leaders``); -1 if none alive.

        Recomputed only when ``alive`` or ``speed`` changed since the last call.
        """
        st = self.state
        assert st is not None
        cached = self._leader_key
        if (
            cached is None
            or self._leader is None
            or not np.array_equal(cached[0], st.alive)
            or not np.array_equal(cached[1], st.speed)
        ):
            self._leader = elect_leaders(st.speed, st.alive, self.group_start)
            self._leader_key = (st.alive.copy(), st.speed.copy())
        return self._leader.copy()

    def refresh(self) -> Observation:
        """Recompute derived state and the observation after editing ``state`` (tests, tools)."""
        if self.state is None:
            raise SimError("refresh() before reset(): call reset(seed) first")
        self.derived = self._derive()
        return self.observe()

    # ----------------------------------------------------------------------------- masks
    def action_mask(self) -> np.ndarray:
        """[B, N, N+1] legal actions of Eq. 10 (``a_i in 0..N``): standby always; execute and
        migrate need a task; migrating needs an alive target."""
        st, dv = self.state, self.derived
        assert st is not None and dv is not None
        has = (dv.qlen > 0) & st.alive & ~st.done[:, None]
        mask = np.empty((self.B, self.N, self.N + 1), dtype=bool)
        mask[:, :, 0] = True
        np.logical_and(has[:, :, None], st.alive[:, None, :], out=mask[:, :, 1:])
        return mask

    def observe(self) -> Observation:
        """Observations of every agent in every episode, structured and flat, with the mask."""
        assert self.state is not None and self.derived is not None
        self._mask = self.action_mask()
        return build_observation(self, self._mask)

    # ----------------------------------------------------------------------------- step
    def step(
        self, actions: np.ndarray
    ) -> tuple[Observation, np.ndarray, np.ndarray, dict[str, Any]]:
        """Apply ``actions`` [B, N]; return (observation, team reward [B], done [B], info).

        ``info["reward_agent"]`` [B, N] is each agent's own part of the team reward (its work
        times eta less its execution and migration costs; Eq. 11 is its sum over agents), for
        learners that assign credit per agent or per group; ``info["handoff"]`` ``sim.credit``'s.
        """
        st, dv = self.state, self.derived
        if st is None or dv is None:
            raise SimError("step() before reset(): call reset(seed) first")
        B, N, c = self.B, self.N, self.cfg
        a = np.asarray(actions)
        if a.shape != (B, N):
            raise SimError(f"actions have shape {a.shape}; expected (B, N) = ({B}, {N})")
        if not np.issubdtype(a.dtype, np.integer):
            raise SimError(f"actions have dtype {a.dtype}; expected integers in 0..{N}")
        active = ~st.done  # [B]
        mask = self._mask if self._mask is not None else self.action_mask()
        clipped = np.minimum(np.maximum(a, 0), N)
        legal = (clipped == a) & np.take(mask, self._mask_base + clipped)
        illegal = ~legal & active[:, None]
        a = np.where(legal, a, 0)
        act = (a > 0) & active[:, None]
        own = a == self._me1  # Eq. 5: an agent's one action executes or migrates, never both
        execute = act & own
        migrate = act & ~own
        target = np.maximum(a - 1, 0)  # the target UAV where ``migrate``

        # 1. execute the head (Eq. 4 with the overload factor)
        v = dv.risk_now
        over = overload(dv.load, c.h_cap)
        work = np.where(execute, execution_work(st.speed, dv.head_work), 0.0)
        exec_cost = np.where(execute, execution_cost(st.speed, v, over, c.kappa), 0.0)
        head_flat = np.maximum(dv.head, 0) + self._task_base
        rem = st.remaining.ravel()
        owner = st.owner.ravel()
        ex_tasks = head_flat[execute]
        rem[ex_tasks] -= work[execute]
        finished = ex_tasks[rem[ex_tasks] <= 0]
        rem[finished] = 0.0
        owner[finished] = -1
        sent_by = st.sent_by.ravel()  # the senders' credit for the tasks executed now
        transfer = handoff(sent_by.take(head_flat), execute, agent_reward(c.eta, work, exec_cost))

        # 2. damage (optional): counter-based draw per (episode seed, step, agent)
        if c.p_damage > 0:
            u = _hash_uniform(st.seed[:, None], st.t[:, None], self._me[None, :])
            hit = execute & (u < c.p_damage * v * (1.0 + over))
            st.alive &= ~hit

        # 3. migrate the head: accepted in sender order while the target's queue has room;
        # T_ij = l_ij (Eq. 3) is paid whether or not it succeeds
        mig_cost = np.where(migrate, np.take(st.cost, self._cost_base + target), 0.0)
        inter = migrate & (self.group_of.take(target) != self.group_of)
        failed = np.zeros((B, N), dtype=bool)
        sender = np.flatnonzero(migrate)  # b * N + i, in sender order within each episode
        if sender.size:
            dest = sender - sender % N + target.take(sender)  # b * N + j
            order = np.argsort(dest * N + sender % N)  # unique keys: by target, then sender
            dest, sender = dest[order], sender[order]
            n = dest.size
            run = np.arange(n)
            new_run = np.empty(n, dtype=bool)
            new_run[0] = True
            np.not_equal(dest[1:], dest[:-1], out=new_run[1:])
            rank = run - np.maximum.accumulate(np.where(new_run, run, 0))
            # the target sends its own head away too
            room = c.q_max - (dv.qlen.take(dest) - migrate.take(dest))
            ok = st.alive.take(dest) & (rank < room)
            owner[head_flat.take(sender[ok])] = dest[ok] % N
            sent_by[head_flat.take(sender[ok])] = sender[ok] % N
            failed.reshape(-1)[sender[~ok]] = True

        # 4. reward (Eq. 11: the sum over agents of their own parts) and counters
        reward_agent = agent_reward(c.eta, work, exec_cost, mig_cost)
        reward = np.where(active, reward_agent.sum(axis=1), 0.0)
        cnt = st.counters
        cnt["cost_exec"] += exec_cost.sum(1)
        cnt["cost_intra"] += np.where(inter, 0.0, mig_cost).sum(1)
        cnt["cost_inter"] += np.where(inter, mig_cost, 0.0).sum(1)
        cnt["reward"] += reward
        cnt["migrations"] += migrate.sum(1)
        cnt["migrations_inter"] += inter.sum(1)
        cnt["migrations_intra"] += (migrate & ~inter).sum(1)
        cnt["migrations_failed"] += failed.sum(1)
        cnt["illegal_actions"] += illegal.sum(1)
        cnt["work_done"] += work.sum(1)
        cnt["mean_exec_risk"] += (work * v).sum(1)  # divided by work_done at the end
        st.t += active
        self.derived = self._derive()
        all_done = self.derived.qlen.sum(1) == 0
        newly_done = active & ((st.t >= self.T) | all_done)
        st.done |= newly_done
        info: dict[str, Any] = {
            "illegal": illegal,
            "executed": execute,
            "migrated": migrate,
            "failed": failed,
            "work": work,
            "reward_agent": np.where(active[:, None], reward_agent, 0.0),
            "handoff": np.where(active[:, None], transfer, 0.0),
            "episode_done": newly_done,
        }
        if newly_done.any():
            info["final"] = self._final_metrics(newly_done)
            if self.auto_reset:
                self._reset_some(newly_done)
                self.derived = self._derive()
        return self.observe(), reward, newly_done, info

    def _final_metrics(self, which: np.ndarray) -> dict[str, np.ndarray]:
        """Per-episode metrics (NaN for episodes that did not just end)."""
        st = self.state
        assert st is not None
        cnt = st.counters
        out = {name: np.where(which, cnt[name], np.nan) for name in METRIC_NAMES}
        completed = st.initial_work - st.remaining.sum(1)
        n_done = (st.owner < 0).sum(1)
        out["completion_rate"] = np.where(which, n_done / self.W, np.nan)
        out["work_done"] = np.where(which, completed, np.nan)
        out["total_cost"] = np.where(
            which, cnt["cost_exec"] + cnt["cost_intra"] + cnt["cost_inter"], np.nan
        )
        out["mean_exec_risk"] = np.where(
            which, cnt["mean_exec_risk"] / np.maximum(cnt["work_done"], 1e-12), np.nan
        )
        out["damaged"] = np.where(which, (~st.alive).sum(1), np.nan)
        out["steps"] = np.where(which, st.t, np.nan)
        out["seed"] = np.where(which, st.seed, -1)
        return out

    @property
    def n_actions(self) -> int:
        """Size of the discrete action space, N + 1."""
        return self.N + 1
