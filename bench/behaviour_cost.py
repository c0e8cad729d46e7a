"""What acting stochastically costs: an actor's reward over NNTM's, decoded, sampled, epsilon.

The traffic learner needs every action's behaviour probability, so the UAVs act stochastically
while it learns. Each way of doing so, on the same episodes (seeds ``--seed ..``), in-process:
the shipped decoding (``decode``: no probability but 1), a draw from the actor's softmax
(``sample``, what ``swarm.behaviour = sample`` runs), the decoding with ``epsilon``-uniform
exploration (``swarm.epsilon``)::

    python bench/behaviour_cost.py --checkpoint runs/W43 models/demo-hamrl --episodes 100
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from configs.run import load_config
from learner.runtime.policy import NumpyPolicy, load_shipped
from learner.traffic_sim import sample_actions
from sim.env import BatchEnv
from sim.evaluate import run_episodes
from sim.obs import Observation
from sim.policies import make_policy

WAYS = (
    ("decode", "decode", 0.0),
    ("sample", "sample", 0.0),
    ("epsilon 0.05", "decode", 0.05),
    ("epsilon 0.1", "decode", 0.1),
)


class Behaviour(NumpyPolicy):
    """A shipped actor decoded, sampled, or decoded with epsilon-uniform exploration."""

    def __init__(self, shipped: object, budget: object, how: str, epsilon: float = 0.0) -> None:
        super().__init__(shipped, budget)  # type: ignore[arg-type]
        self.how, self.epsilon = how, epsilon
        self.rng = np.random.default_rng(0)

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        inputs = self.inputs(env, obs)
        actor = self.actor
        if self.how == "sample":
            return sample_actions(actor.logits(*inputs), self.rng)[0]  # type: ignore[union-attr]
        decoded = np.asarray(actor.act(*inputs))  # type: ignore[union-attr]
        if self.epsilon == 0.0:
            return decoded
        mask = obs.action_mask
        uniform = sample_actions(np.where(mask, 0.0, -1e10), self.rng)[0]
        return np.where(self.rng.random(decoded.shape) < self.epsilon, uniform, decoded)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", nargs="+", required=True)
    p.add_argument("--config", default="configs/demo.toml")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    cfg = load_config(args.config)
    nntm = run_episodes(cfg.env, cfg.risk, make_policy("nntm", args.seed), args.episodes, args.seed)
    ref = float(nntm["reward"].mean())
    for path in args.checkpoint:
        shipped = load_shipped(path).actor
        row: dict[str, object] = {"checkpoint": path}
        for name, how, eps in WAYS:
            policy = Behaviour(shipped, cfg.budget, how, eps)
            df = run_episodes(cfg.env, cfg.risk, policy, args.episodes, args.seed)
            row[name] = round(float(df["reward"].mean()) / ref, 3)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
