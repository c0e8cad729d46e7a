"""``horizon_dp``: ``nntm_horizon``'s migrations with executions timed by each UAV's own DP.

A local rule (no leader, no message, nothing beyond the agent's reach):

- **Migrations** as ``nntm_horizon``: a UAV that cannot finish its queue by step ``T`` sends its
  head to the group mate with the most spare capacity, if that mate has room for it (its own
  speed, load and step, its mates' speed and load: their reports in the swarm).
- **Executions** where the best single-UAV schedule of its own queue executes now
  (``sim.values.queue_dp``, the planner's DP), on the risk its region will have as forecast from the
  last L values it observed (``sim.values.forecast.RiskForecast``). It waits through a high risk
  when
  calmer steps are expected and its queue still fits in them; otherwise it executes, and it
  stands by where no execution of its queue will pay.

Built to measure how much of what the learners found over ``nntm_horizon`` is the timing of
executions (docs/model.md, "Reference policies"). The forecast's coefficients are
fitted once per risk series: the series' statistics, as a learner learns them from its training
episodes.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sim.env import BatchEnv
from sim.obs import Observation
from sim.policies.planner_reward import dp_execute
from sim.values.forecast import ForecastCache


class HorizonDP:
    """The ``horizon_dp`` rule (a ``Policy``); caches the forecast of the env's risk series.

    ``migrate``: ``sim.policies.nntm_horizon_targets`` (passed in: ``sim.policies`` makes this
    rule), ``[B, N]`` target + 1 of each migration, 0 where the UAV keeps its head.
    """

    def __init__(self, migrate: Callable[[BatchEnv, Observation], np.ndarray]) -> None:
        self.migrate = migrate
        self.forecast = ForecastCache()

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        migrate = self.migrate(env, obs)
        execute = dp_execute(env, obs, self.forecast.window(env))
        idle = np.where(execute, np.arange(env.N) + 1, 0)
        return np.where(migrate > 0, migrate, idle).astype(np.int64)
