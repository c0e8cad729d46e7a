"""Rows of real episodes and the actions the shipped actors choose on them (the committed fixture).

Each shipped hybrid actor (``models/*/actor.npz`` that ``NumpyActor`` reads) plays ``EPISODES``
episodes of its own config from seed ``SEED`` through ``NumpyPolicy`` (what ``hamrl eval`` runs:
batched, the messages under the budget; ``bench/decision_rows.py`` plays them, the episodes
``bench/uav_parts.py`` times). At every step each agent's row, mask, the messages it holds and
their ages are what a UAV process passes to ``ActorAdapter.act``.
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
from pathlib import Path
from typing import Any

import numpy as np
from bench_loader import ROOT, load_bench

from learner.runtime.actor import NumpyActor
from learner.runtime.policy import load_shipped

decision_rows = load_bench("decision_rows")  # the episodes the decision benchmarks time
FIXTURE = ROOT / "tests" / "data" / "uav_decisions.json"
SEED = decision_rows.SEED
EPISODES = 2
shipped_config = decision_rows.checkpoint_config  # the run config, messages as wide as the actor's


def shipped_actors() -> list[Path]:
    """The model folders whose actor is a hybrid (HAMRL, HAMA): what a UAV process runs."""
    out = []
    for folder in sorted((ROOT / "models").iterdir()):
        if (folder / "actor.npz").is_file() and isinstance(load_shipped(folder).actor, NumpyActor):
            out.append(folder)
    return out


def actor_digest(folder: Path) -> str:
    return hashlib.sha256((folder / "actor.npz").read_bytes()).hexdigest()[:16]


def episode_steps(folder: Path, episodes: int = EPISODES, seed: int = SEED) -> Iterator[Any]:
    """Every step (``decision_rows.EpisodeStep``) of ``episodes`` episodes the model's actor
    plays from ``seed`` on."""
    return decision_rows.episode_steps(folder, episodes, seed)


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
