#!/usr/bin/env bash
# The training runs behind docs/results.md: DISC and PPO, Hopper-v5 and Humanoid-v5, 1M steps,
# seed 0, the paper's protocol (evaluation after every iteration, 10 episodes), one torch thread.
# Two at a time on a 2-core machine. Usage: bash experiments/paper_runs.sh [SEED] [STEPS]
set -euo pipefail
seed=${1:-0}
steps=${2:-1000000}
out=${OUT:-runs/paper}
export OMP_NUM_THREADS=1
run() {  # algo env
  discrl train --algo "$1" --env "$2" --seed "$seed" --timesteps "$steps" --threads 1 --no-progress \
    --out "$out/$1_$2_s$seed" > "$out/$1_$2_s$seed.log" 2>&1
}
mkdir -p "$out"
run disc Humanoid-v5 &
{ run ppo Hopper-v5; run disc Hopper-v5; run ppo Humanoid-v5; } &
wait
python experiments/make_results.py "$out"  # add more folders (other seeds) to average them
