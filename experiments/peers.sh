#!/usr/bin/env bash
# The peers' runs: Hopper-v5 and Humanoid-v5, seed 0, 300k steps each, for DISC, PPO and the five SB3
# peers, one run at a time (--jobs 1; beside the evidence campaign's two runs on a 2-core machine).
# Each algorithm group (on-policy, then off-policy) of each task is a `discrl sweep`, so running this script
# again skips what is done and resumes the rest.
#
#   mkdir -p ~/campaign && PEERS_OUT=~/campaign/peers nohup bash experiments/peers.sh > ~/campaign/peers.log 2>&1 &
#   kill -TERM PID      # the run stops after its row with a checkpoint; run the script again to go on
#
# PEERS_GROUPS (default "on off") the algorithm groups to run: "off" alone on a new machine once the
# on-policy runs' CSVs are committed. A run whose committed copy (COMMITTED, default this checkout's
# docs/results/peers/runs) reached its 300k steps is not run again, so a new machine, whose run folders
# are gone, goes on with the runs still missing.
set -u
OUT=${PEERS_OUT:-$HOME/campaign/peers}
DISCRL=${DISCRL:-discrl}
COMMITTED=${COMMITTED:-$(dirname "$0")/../docs/results/peers/runs}
export OMP_NUM_THREADS=1
mkdir -p "$OUT"

pid=
stopping=0
failed=0  # sweeps that ended with a failure (a run that failed, a command that could not start)
trap '[ -n "$pid" ] && kill -TERM "$pid" 2>/dev/null; stopping=1' TERM INT
# the on-policy runs of both tasks first (minutes each), then the off-policy ones (hours each)
# off-policy: SAC first, TD3 last (its Hopper run had a committed 250k-step copy when a new machine lost it)
declare -A GROUP=([on]="disc ppo sb3-ppo sb3-trpo" [off]="sb3-sac sb3-ddpg sb3-td3")
for group in ${PEERS_GROUPS:-on off}; do
  algos=${GROUP[$group]:?"PEERS_GROUPS: 'on' or 'off', not '$group'"}
  for env in Hopper-v5 Humanoid-v5; do
    todo=
    for algo in $algos; do
      committed="$COMMITTED/${algo}_${env}_s0"
      if [ -f "$committed/config.json" ] && $DISCRL status --json "$committed" 2>/dev/null | grep -q '"state": "done"'; then
        echo "$(date -u +%FT%TZ) $algo on $env: done, committed in $committed"
      else
        todo="$todo $algo"
      fi
    done
    algos_now=${todo# }
    if [ "$stopping" = 0 ] && [ -n "$algos_now" ]; then  # no new sweep once a stop came
      echo "$(date -u +%FT%TZ) sweep $algos_now on $env"
      # shellcheck disable=SC2086  # $algos_now is a list of names
      $DISCRL sweep --jobs 1 --threads 1 --algo $algos_now --env "$env" --seeds 0 --timesteps 300000 --out "$OUT/$env" &
      pid=$!
      [ "$stopping" = 1 ] && kill -TERM "$pid" 2>/dev/null  # a stop that came as it started
      wait "$pid"; code=$?
      while kill -0 "$pid" 2>/dev/null; do wait "$pid"; code=$?; done  # a trapped signal interrupts wait: wait again
      pid=
      if [ "$code" != 0 ] && { [ "$stopping" = 0 ] || [ "$code" -le 128 ]; }; then  # 128 + N: stopped by the signal
        echo "$(date -u +%FT%TZ) sweep failed (exit $code): $algos_now on $env"
        failed=$((failed + 1))
      fi
    fi
    if [ "$stopping" = 1 ]; then
      echo "$(date -u +%FT%TZ) stopped; run it again to go on$([ "$failed" -gt 0 ] && echo " ($failed failed sweep(s) before the stop: see above)")"
      exit 143
    fi
  done
done
if [ "$failed" -gt 0 ]; then  # the later sweeps ran; running the script again retries what failed
  echo "$(date -u +%FT%TZ) peers' runs ended with $failed failed sweep(s); see the lines above and each run's log"
  exit 1
fi
echo "$(date -u +%FT%TZ) peers' runs done"
