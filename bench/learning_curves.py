"""The paper's Fig. 2 as docs/results.md runs it: ``hamrl experiment fig2``
(``agents.experiments.curves``, which says what it runs) writing ``results/bench/learning_curves*``
and ``results/bench/tensorboard/``, 120 CPU-minutes by default.

    .venv/bin/python bench/learning_curves.py --config configs/paper.toml --budget-minutes 120 \\
        --jobs 2
    .venv/bin/python bench/learning_curves.py --config configs/paper.toml --budget-minutes 120 \\
        --ray auto --resume    # every (algorithm, seed) one Ray task on the running cluster
"""

from __future__ import annotations

import sys
from pathlib import Path

from agents.experiments.curves import finished_runs, main
from configs.errors import HamrlError

OUT = Path("results") / "bench"

__all__ = ["OUT", "finished_runs"]

if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:], "bench/learning_curves.py", OUT, "learning_curves", 120.0))
    except HamrlError as e:  # --ray without Ray, or no cluster to join: one line
        sys.exit(f"bench/learning_curves.py: error: {e}")
