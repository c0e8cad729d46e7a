#!/bin/bash
# Before/after swarm rates, interleaved: each round one bench/swarm_rate.py run of each code folder
# (git worktrees of the commits compared; each run imports its own folder through PYTHONPATH),
# with the same arguments.
#   bench/interleave_swarm.sh [--together] ROUNDS DIR [DIR ...] -- SWARM_RATE_ARGS...
#   bench/interleave_swarm.sh 3 /tmp/before /work/main -- --sizes 50 --checkpoint models/paper-hamrl-values
# Prints per run: time, folder, steps/s, UAV CPU ms/step, missed deadlines, UAV RSS MB (mean and
# max), world and router CPU %.
# --together starts each round's runs at the same time, so that every code meets the same machine
# at every moment: their UAV CPU per step compares (the machine's drift cancels), their steps/s
# do not (the swarms share the cores; each runs at about half its rate alone).
set -euo pipefail
together=0
if [ "${1:-}" = "--together" ]; then together=1; shift; fi
rounds=$1
shift
dirs=()
while [ "$#" -gt 0 ] && [ "$1" != "--" ]; do dirs+=("$1"); shift; done
[ "$#" -gt 0 ] && shift
python=${PYTHON:-$(cd "$(dirname "$0")/.." && pwd)/.venv/bin/python}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
one() {  # one run of folder $1, its JSON line into $2
  (cd "$1" && PYTHONPATH=$1 "$python" bench/swarm_rate.py "${args[@]}" --out "$tmp/csv-$RANDOM" \
    2>/dev/null | tail -1 > "$2")
}
show() {  # the figures of the JSON line $2 of folder $1
  echo "$(date +%H:%M:%S) $1 $("$python" -c 'import json, sys
s = json.load(open(sys.argv[1]))["sizes"][0]
print(s["steps_per_s"], s["uav_cpu_ms_per_step"], s["missed_deadlines"], s["uav_rss_mb_mean"],
      s["uav_rss_mb_max"], s["world_cpu_pct"], s["router_cpu_pct"])' "$2")"
}
args=("$@")
for _ in $(seq 1 "$rounds"); do
  if [ "$together" = 1 ]; then
    for i in "${!dirs[@]}"; do one "${dirs[$i]}" "$tmp/line-$i" & done
    wait
    for i in "${!dirs[@]}"; do show "${dirs[$i]}" "$tmp/line-$i"; done
  else
    for i in "${!dirs[@]}"; do one "${dirs[$i]}" "$tmp/line-$i"; show "${dirs[$i]}" "$tmp/line-$i"; done
  fi
done
