#!/bin/bash
# Before/after swarm rates, interleaved: each round one bench/swarm_rate.py run of each code folder
# (git worktrees of the commits compared; each run imports its own folder through PYTHONPATH),
# with the same arguments.
#   bench/interleave_swarm.sh ROUNDS DIR [DIR ...] -- SWARM_RATE_ARGS...
#   bench/interleave_swarm.sh 3 /tmp/before /work/main -- --sizes 50 --checkpoint models/paper-hamrl-values
# Prints per run: time, folder, steps/s, UAV CPU ms/step, missed deadlines, UAV RSS MB (mean and
# max), world and router CPU %.
set -euo pipefail
rounds=$1
shift
dirs=()
while [ "$#" -gt 0 ] && [ "$1" != "--" ]; do dirs+=("$1"); shift; done
[ "$#" -gt 0 ] && shift
python=${PYTHON:-$(cd "$(dirname "$0")/.." && pwd)/.venv/bin/python}
for _ in $(seq 1 "$rounds"); do
  for dir in "${dirs[@]}"; do
    line=$(cd "$dir" && PYTHONPATH=$dir "$python" bench/swarm_rate.py "$@" --out "$(mktemp)" \
      2>/dev/null | tail -1)
    echo "$(date +%H:%M:%S) $dir $(echo "$line" | "$python" -c 'import json, sys
s = json.load(sys.stdin)["sizes"][0]
print(s["steps_per_s"], s["uav_cpu_ms_per_step"], s["missed_deadlines"], s["uav_rss_mb_mean"],
      s["uav_rss_mb_max"], s["world_cpu_pct"], s["router_cpu_pct"])')"
  done
done
