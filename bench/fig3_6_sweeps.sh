#!/bin/bash
# The Figs. 3-6 sweeps (groups 8..16, tasks 200..500) with HAMRL retrained at every point on the
# shipped values recipe (learner/recipes.py paper-hamrl-values: value inputs from the leaders'
# reports, 23-value messages, lr to a tenth) for 130k env steps, 16 paired test episodes from
# 2,000,000, every reference beside it. Points resume from docs/img/sweep-WHAT-130k/runs_so_far.csv
# (config hash and seed), so the sweep can be stopped and rerun at any time. The other sweep's
# finished points of the same config (10 groups = 400 tasks) are copied in first
# (bench/sweep_share.py), so that setting trains once.
#   bench/fig3_6_sweeps.sh groups 3            # WHAT SEEDS [extra hamrl experiment arguments]
#   bench/fig3_6_sweeps.sh tasks 3 --actor models/paper-hamrl-values --actor models/paper-hama-values
set -euo pipefail
cd "$(dirname "$0")/.."
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
what=${1:?groups or tasks}
seeds=${2:-3}
shift $(($# < 2 ? $# : 2))
other=$([ "$what" = groups ] && echo tasks || echo groups)
if [ -f "docs/img/sweep-$other-130k/runs_so_far.csv" ] && [ -f "docs/img/sweep-$what-130k/runs_so_far.csv" ]; then
  .venv/bin/python bench/sweep_share.py "docs/img/sweep-$other-130k" "docs/img/sweep-$what-130k"
fi
exec nice -n 15 .venv/bin/hamrl experiment "$what" --config configs/paper.toml \
  --set train.hidden=64 --set train.value_features=true --set train.value_source=reports \
  --set train.report_message=true --set budget.d_msg=23 --set train.lr_end=0.1 \
  --set train.value_gain=16 --set train.value_clip=100 --set train.ppo_entropy_coef=0 \
  --algos hamrl --seeds "$seeds" --env-steps 130000 --episodes 16 \
  --out "docs/img/sweep-$what-130k" --resume "$@"
