#!/bin/bash
# Before/after swarm rates, interleaved: one bench/swarm_rate.py run of each code folder per round
# (git worktrees of the commits compared; each run imports its own folder through PYTHONPATH).
#   bench/interleave_rate.sh ROUNDS EPISODES UAVS DIR [DIR ...]
# Prints per run: time, folder, steps/s, UAV CPU ms/step, missed deadlines, UAV RSS MB, world and
# router CPU %.
set -euo pipefail
rounds=$1 episodes=$2 uavs=$3
shift 3
python=${PYTHON:-$(cd "$(dirname "$0")/.." && pwd)/.venv/bin/python}
for _ in $(seq 1 "$rounds"); do
  for dir in "$@"; do
    line=$(cd "$dir" && PYTHONPATH=$dir "$python" bench/swarm_rate.py --sizes "$uavs" \
      --episodes "$episodes" --out "$(mktemp)" 2>/dev/null | tail -1)
    echo "$(date +%H:%M:%S) $dir $(echo "$line" | "$python" -c 'import json, sys
s = json.load(sys.stdin)["sizes"][0]
print(s["steps_per_s"], s["uav_cpu_ms_per_step"], s["missed_deadlines"], s["uav_rss_mb_mean"],
      s["world_cpu_pct"], s["router_cpu_pct"])')"
  done
done
