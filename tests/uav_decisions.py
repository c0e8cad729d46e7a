"""Rows of real episodes and the actions the shipped actors choose on them (the committed fixture).

Each shipped hybrid actor (``models/*/actor.npz`` that ``NumpyActor`` reads) plays ``EPISODES``
episodes of its own config from seed ``SEED`` through ``NumpyPolicy`` (what ``hamrl eval`` runs:
batched, the messages under the budget). At every step each agent's row, mask, the messages it
holds and their ages are what a UAV process passes to ``ActorAdapter.act``.
``tests/data/uav_decisions.json`` holds the actions chosen on these rows, with a digest of each
step's rows; ``tests/test_uav_decision.py`` checks the UAV's one-row decisions against the
batched ones and against the fixture. After a deliberate change to the actors or the simulator:

    .venv/bin/python tests/uav_decisions.py   # rewrites tests/data/uav_decisions.json
"""

from __future__ import annotations

import base64
import hashlib
import json
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from configs.run import RunConfig, load_config
from learner.runtime.actor import NumpyActor
from learner.runtime.policy import CONFIG_FILE, NumpyPolicy, load_shipped
from sim.env import BatchEnv

ROOT = Path(__file__).resolve().parent.parent
FIXTURE = ROOT / "tests" / "data" / "uav_decisions.json"
SEED = 3_000_000  # episodes outside the training, validation and test seeds
EPISODES = 2


@dataclass
class Step:
    """One lock step of ``B`` episodes: each agent's inputs as a UAV holds them, and the actions
    the batched actor chose."""

    flat: np.ndarray  # [B, N, D] float32 rows
    mask: np.ndarray  # [B, N, N + 1] bool
    msgs: np.ndarray  # [B, M, d] the messages as received
    ages: np.ndarray  # [B, M] int64 steps since the held message arrived, -1: none yet
    vfeat: np.ndarray | None  # [B, N, N + 1] the values the actor read (None: reads none)
    actions: np.ndarray  # [B, N] int64

    def digest(self) -> str:
        """A short digest of the step's rows and masks (what the simulator gave)."""
        h = hashlib.sha256(np.ascontiguousarray(self.flat).tobytes())
        h.update(np.ascontiguousarray(self.mask).tobytes())
        return h.hexdigest()[:16]


def shipped_actors() -> list[Path]:
    """The model folders whose actor is a hybrid (HAMRL, HAMA): what a UAV process runs."""
    out = []
    for folder in sorted((ROOT / "models").iterdir()):
        if (folder / "actor.npz").is_file() and isinstance(load_shipped(folder).actor, NumpyActor):
            out.append(folder)
    return out


def shipped_config(folder: Path) -> RunConfig:
    """The actor's run config, its messages as wide as the actor's (``budget.d_msg``)."""
    actor = load_shipped(folder).actor
    assert isinstance(actor, NumpyActor)
    return load_config(folder / CONFIG_FILE, [f"budget.d_msg={actor.msg_dim}"])


def actor_digest(folder: Path) -> str:
    return hashlib.sha256((folder / "actor.npz").read_bytes()).hexdigest()[:16]


def episode_steps(folder: Path, episodes: int = EPISODES, seed: int = SEED) -> Iterator[Step]:
    """Every step of ``episodes`` episodes the model's actor plays from ``seed`` on."""
    actor = load_shipped(folder).actor
    assert isinstance(actor, NumpyActor)
    cfg = shipped_config(folder)
    env = BatchEnv(cfg.env, cfg.risk, batch=episodes, auto_reset=False)
    policy = NumpyPolicy(actor, cfg.budget)
    obs = env.reset(np.arange(seed, seed + episodes))
    done = np.zeros(episodes, bool)
    while not done.all():
        flat, mask, msgs, avail, ages, vfeat = policy.inputs(env, obs)
        actions = np.asarray(actor.act(flat, mask, msgs, avail, ages, vfeat), np.int64)
        held = np.where(avail[:, 0], ages[:, 0], -1).astype(np.int64)
        yield Step(flat, mask, msgs[:, 0], held, vfeat, actions)
        obs, _, done, _ = env.step(actions)


def _pack(actions: np.ndarray) -> str:
    return base64.b64encode(zlib.compress(actions.astype(np.uint8).tobytes(), 9)).decode()


def unpack(text: str) -> np.ndarray:
    return np.frombuffer(zlib.decompress(base64.b64decode(text)), np.uint8).astype(np.int64)


def record(folder: Path) -> dict[str, Any]:
    """The fixture's entry of one model: its actor's digest, each step's digest, the actions."""
    steps = list(episode_steps(folder))
    actions = np.concatenate([s.actions.reshape(-1) for s in steps])
    return {
        "actor": actor_digest(folder),
        "rows": int(actions.size),
        "steps": [s.digest() for s in steps],
        "actions": _pack(actions),
    }


def main() -> int:
    models = {f.name: record(f) for f in shipped_actors()}
    data = {"seed": SEED, "episodes": EPISODES, "models": models}
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    FIXTURE.write_text(json.dumps(data, indent=1) + "\n")
    rows = sum(int(m["rows"]) for m in models.values())
    print(f"wrote {FIXTURE.relative_to(ROOT)}: {len(models)} actors, {rows} rows")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
