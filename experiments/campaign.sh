#!/usr/bin/env bash
# The evidence campaign: the paper's decisive runs, in its order of priority, two runs at a
# time on a 2-core machine (one torch thread each). Every stage is a `discrl sweep`, so running this
# script again skips what is done and resumes the rest from checkpoints/latest.pt.
#
#   mkdir -p ~/campaign && CAMPAIGN=~/campaign nohup bash experiments/campaign.sh > ~/campaign/campaign.log 2>&1 &
#   kill -TERM PID      # every run stops after its iteration with a checkpoint; run the script again to go on
#
# CAMPAIGN (default ~/campaign) holds the run folders, outside the work tree so that they survive a
# fresh checkout; DISCRL (default `discrl`) is the command, e.g. a venv of its own pinned to one commit;
# STAGES (default "1 6 2 4 5 7 10 11 12 13 8 9") the items to run, in that order (items 2 and 3 are one stage, "2"; item 6 is
# the second seed of item 5's raw-actions comparison, which decides how to read item 2's DISC run). A sweep
# whose every run has a finished committed copy (COMMITTED, default this checkout's docs/results/campaign,
# in COMMITTED/<the sweep's folder name>/runs/) is not run again, so on a new machine, whose run folders are
# gone, the script goes on with the sweeps still missing; a sweep with some of its runs finished runs whole.
# RESUME (default this checkout's checkpoints/campaign) holds each run packed at the last stop (experiments/
# collect.py writes RESUME/<the sweep's folder name>/RUN): a run whose packed folder has got further than its run
# folder here is first put back from it, and the sweep resumes it where it stopped.
set -u
C=${CAMPAIGN:-$HOME/campaign}
DISCRL=${DISCRL:-discrl}
COMMITTED=${COMMITTED:-$(dirname "$0")/../docs/results/campaign}
RESUME=${RESUME:-$(dirname "$0")/../checkpoints/campaign}
export OMP_NUM_THREADS=1
STAGES=${STAGES:-1 6 2 4 5 7 10 11 12 13 8 9}
mkdir -p "$C"

pids=()
stopping=0
declare -A sweeps=()  # each sweep's arguments, by its pid
failed=()  # the sweeps that ended with a failure (a run that failed, a command that could not start)
on_signal() {
  stopping=1
  [ ${#pids[@]} -gt 0 ] && kill -TERM "${pids[@]}" 2>/dev/null
}
trap on_signal TERM INT

each_run() {  # call $1 with each run's name and the --out folder of a sweep (its arguments, after $1); stop at a failure
  local fn=$1 key= arg algo env seed out= algos=() envs=() seeds=()
  shift
  for arg in "$@"; do
    case $arg in --*) key=$arg; continue ;; esac
    case $key in --algo) algos+=("$arg") ;; --env) envs+=("$arg") ;; --seeds) seeds+=("$arg") ;; --out) out=$arg ;; esac
  done
  for algo in "${algos[@]}"; do for env in "${envs[@]}"; do for seed in "${seeds[@]}"; do
    "$fn" "${algo}_${env}_s${seed}" "$out" || return 1
  done; done; done
}

committed_run() {  # whether a run (name, --out) has a finished copy in COMMITTED
  local copy="$COMMITTED/$(basename "$2")/runs/$1"
  [ -f "$copy/config.json" ] && $DISCRL status --json "$copy" 2>/dev/null | grep -q '"state": "done"'
}

committed() {  # whether every run of a sweep (its arguments) has a finished copy in COMMITTED
  each_run committed_run "$@"
}

last_row_step() {  # the global_step of a metrics.csv's last whole row (0 without one); a row cut short is not one
  local step rows=1
  [ -f "$1" ] || { echo 0; return; }
  [ -n "$(tail -c 1 "$1")" ] && rows=2  # no newline at the end: the last line is cut short, take the one before
  step=$(tail -n "$rows" "$1" | head -n 1 | cut -d, -f2)
  case $step in ''|*[!0-9]*) echo 0 ;; *) echo "$step" ;; esac
}

restore_run() {  # a run (name, --out) packed in RESUME further along than its folder here: put back from there
  local copy="$RESUME/$(basename "$2")/$1" live="$2/$1"
  [ -f "$copy/checkpoints/latest.pt" ] || return 0
  [ "$(last_row_step "$copy/metrics.csv")" -gt "$(last_row_step "$live/metrics.csv")" ] || return 0
  if [ -d "$live" ] && $DISCRL status --json "$live" 2>/dev/null | grep -q '"state": "\(running\|held\)'; then
    echo "$(date -u +%FT%TZ) not restored: $live is in use"
    return 0
  fi
  rm -rf "$live" && mkdir -p "$live/checkpoints"  # (a rerun behind the packed copy, if any)
  cp "$copy/config.json" "$copy/metrics.csv" "$copy/eval.csv" "$live/"
  cp "$copy/checkpoints/latest.pt" "$live/checkpoints/latest.pt"
  echo "$(date -u +%FT%TZ) restored $live from $copy (rows to step $(last_row_step "$copy/metrics.csv"))"
}

restore() {  # every run of a sweep (its arguments) that RESUME has further along
  each_run restore_run "$@"
}

sweep() {  # a sweep in the background, joined by `together`; none once a stop came or if it is committed
  [ "$stopping" = 1 ] && return
  if committed "$@"; then
    echo "$(date -u +%FT%TZ) done, committed: sweep $*"
    return
  fi
  restore "$@"
  [ "$stopping" = 1 ] && return  # a stop that came during the checks above
  echo "$(date -u +%FT%TZ) sweep $*"
  $DISCRL sweep --threads 1 --trust "$@" &  # its own run folders: those written before checkpoint format 4 hold pickles
  pids+=($!)
  sweeps[$!]="$*"
  [ "$stopping" = 1 ] && kill -TERM $! 2>/dev/null  # one that came as it started
}

together() {  # wait for this stage's sweeps, noting those that failed; stop the script if a signal came
  local pid code
  for pid in "${pids[@]}"; do
    wait "$pid"; code=$?
    while kill -0 "$pid" 2>/dev/null; do wait "$pid"; code=$?; done  # a trapped signal interrupts wait: wait again
    if [ "$code" != 0 ] && { [ "$stopping" = 0 ] || [ "$code" -le 128 ]; }; then  # 128 + N: stopped by the signal
      # bash 5.2 sometimes answers -1 for a job that ended while a trap ran (under load): its status is lost
      [ "$code" -lt 0 ] && code="status lost"
      echo "$(date -u +%FT%TZ) sweep failed (exit $code): ${sweeps[$pid]}"
      failed+=("${sweeps[$pid]}")
    fi
  done
  pids=()
  if [ "$stopping" = 1 ]; then
    echo "$(date -u +%FT%TZ) campaign stopped; run it again to go on${failed[0]+ (${#failed[@]} failed sweep(s) before the stop: see above)}"
    exit 143
  fi
}

TEN_M=(--timesteps 10000000 --set eval_interval=5)  # the paper's 10M schedule; evaluation every 5th iteration

# 1. Ant-v5, 3M steps: DISC and PPO, seeds 0 and 1; PPO-AMBER with eps_b = 0.1 and 0.2, seed 0.
item1() {
  sweep --algo disc ppo --env Ant-v5 --seeds 0 1 --jobs 2 --out "$C/ant"
  together
  sweep --algo ppo-amber --env Ant-v5 --seeds 0 --jobs 1 --set batch_eps=0.1 --out "$C/ant_amber_eb0.1"
  sweep --algo ppo-amber --env Ant-v5 --seeds 0 --jobs 1 --set batch_eps=0.2 --out "$C/ant_amber_eb0.2"
  together
}

# 2-3. Humanoid-v5 and HumanoidStandup-v5, the 10M schedule to the end: DISC and PPO, seed 0. One sweep, so
# that one task's runs start as the other's free a core; the folder keeps the name it had when it held
# Humanoid's runs only. The priority order, Humanoid first, except on a CPU with AVX512: there a rerun of
# Humanoid repeats the committed rows (made on AVX512 machines since lost) exactly, so HumanoidStandup goes
# first; elsewhere (AVX2) Humanoid's rerun is another trajectory, and the ablations' DISC run on their kernels.
# TEN_M_ENVS overrides the order; CPUINFO (default /proc/cpuinfo) is the file that names the CPU's flags.
if grep -qw avx512f "${CPUINFO:-/proc/cpuinfo}" 2>/dev/null; then
  TEN_M_ENVS=${TEN_M_ENVS:-HumanoidStandup-v5 Humanoid-v5}
else
  TEN_M_ENVS=${TEN_M_ENVS:-Humanoid-v5 HumanoidStandup-v5}
fi
item2() {
  # shellcheck disable=SC2086  # TEN_M_ENVS is a list of task ids
  sweep --algo disc ppo --env $TEN_M_ENVS --seeds 0 --jobs 2 "${TEN_M[@]}" --out "$C/humanoid10m"
  together
}

# 4. BipedalWalker-v3 and BipedalWalkerHardcore-v3, 3M steps: DISC and PPO, seed 0.
item4() {
  sweep --algo disc ppo --env BipedalWalker-v3 BipedalWalkerHardcore-v3 --seeds 0 --jobs 2 --out "$C/bipedal"
  together
}

# 5. Humanoid-v5 ablations (Fig. 6): the first 2M steps of the 10M schedule, beside item 2's DISC run.
ablation() {  # name, --set value[, seed (default 0)[, algorithm (default disc)]]
  sweep --algo "${4:-disc}" --env Humanoid-v5 --seeds "${3:-0}" --jobs 1 "${TEN_M[@]}" --stop-after 2000000 --set "$2" \
    --out "$C/ablation_$1"
}
item5() {
  ablation gae estimator=gae
  ablation kl penalty=kl
  together
  ablation eb0 batch_eps=0
  ablation rawactions clip_actions=false
  together
}

# 6. Item 5's largest gap, raw actions (the reference's) against clipped ones (SPEC's default), on seed 1 too:
# both settings, the same 2M steps, so that the gap can be told from the seed-to-seed spread; and PPO with raw
# actions (seed 0), so that DISC against PPO is also measured with the reference's actions.
item6() {
  ablation clipped clip_actions=true 1
  ablation rawactions clip_actions=false 1
  ablation ppo_rawactions clip_actions=false 0 ppo
  together
}
# 7-9 and 13. Three seeds everywhere: seeds 1 and 2 of DISC and PPO at the paper's budgets, in order of
# priority: the 10M-step tasks first, Humanoid-v5 (the headline, item 7) then HumanoidStandup-v5 (item 13), into
# the folder that holds their seed 0 so that the report pools them; then the BipedalWalkers; then seed 2 of the
# three tasks that have seeds 0 and 1 elsewhere (docs/results/runs, docs/results/cheetah, campaign/ant). One sweep
# a stage, so that a run starts as another frees a core. Items 10-12 (bf16, Table 2, tuning; about 17 hours on
# two cores) come between Humanoid and HumanoidStandup, whose four runs take about 15 (30 CPU-hours).
item7() {
  sweep --algo disc ppo --env Humanoid-v5 --seeds 1 2 --jobs 2 "${TEN_M[@]}" --out "$C/humanoid10m"
  together
}
item13() {
  sweep --algo disc ppo --env HumanoidStandup-v5 --seeds 1 2 --jobs 2 "${TEN_M[@]}" --out "$C/humanoid10m"
  together
}
item8() {
  sweep --algo disc ppo --env BipedalWalker-v3 BipedalWalkerHardcore-v3 --seeds 1 2 --jobs 2 --out "$C/bipedal"
  together
}
item9() {
  sweep --algo disc ppo --env Hopper-v5 HalfCheetah-v5 Ant-v5 --seeds 2 --jobs 2 --out "$C/seed2"
  together
}
# 10. The precision setting's learning comparison: DISC with bf16 against fp32 on this machine and seeds, Hopper-v5
# at 1M steps (seeds 0-2), then the first 2M steps of Humanoid-v5's 10M schedule (seed 0).
item10() {
  sweep --algo disc --env Hopper-v5 --seeds 0 1 2 --jobs 1 --out "$C/precision_hopper_fp32"
  sweep --algo disc --env Hopper-v5 --seeds 0 1 2 --jobs 1 --set precision=bf16 --out "$C/precision_hopper_bf16"
  together
  sweep --algo disc --env Humanoid-v5 --seeds 0 --jobs 1 "${TEN_M[@]}" --stop-after 2000000 \
    --out "$C/precision_humanoid_fp32"
  sweep --algo disc --env Humanoid-v5 --seeds 0 --jobs 1 "${TEN_M[@]}" --stop-after 2000000 --set precision=bf16 \
    --out "$C/precision_humanoid_bf16"
  together
}

# 11. Table 2's Hopper-v5 row at the paper's 1M steps (seed 0): discrl's ACKTR and Trust-PCL and the SB3 peers, the
# short runs first (ACKTR, Trust-PCL and TRPO take under an hour), then the four off-policy ones (TD3, DDPG and SAC
# about 4-5 hours each here, SQL 3.7): one sweep, so that a core that frees takes the next run; then ACKTR,
# Trust-PCL and SQL on Humanoid-v5 at 300k beside the other peers. The off-policy ones outlast a session: they
# are packed at each stop (their replay as the actions that filled it) and go on from there on the next machine.
item11() {
  sweep --algo acktr trust-pcl sb3-trpo sb3-td3 sb3-ddpg sb3-sac sql --env Hopper-v5 --seeds 0 --jobs 2 \
    --out "$C/table2_hopper"
  together
  sweep --algo acktr trust-pcl sql --env Humanoid-v5 --seeds 0 --jobs 2 --timesteps 300000 --out "$C/peers_humanoid300k"
  together
}

tune() {  # a discrl tune in the background, joined by `together`; it goes on from its study when run again
  [ "$stopping" = 1 ] && return
  echo "$(date -u +%FT%TZ) tune $*"
  local out="" arg  # its study, put back from RESUME (collect.py's copy) when this machine has none
  for arg in "$@"; do [ "$out" = next ] && out=$arg; [ "$arg" = --out ] && out=next; done
  if [ -n "$out" ] && [ ! -f "$out/tune.db" ] && [ -f "$RESUME/$(basename "$out")/tune.db" ]; then
    mkdir -p "$out" && cp "$RESUME/$(basename "$out")/tune.db" "$out/tune.db"
    echo "$(date -u +%FT%TZ) restored $out/tune.db from $RESUME/$(basename "$out")"
  fi
  $DISCRL tune --threads 1 "$@" &
  pids+=($!)
  sweeps[$!]="tune $*"
  [ "$stopping" = 1 ] && kill -TERM $! 2>/dev/null
}

# 12. The tuning example (docs/how-to/tune.md): J_targ and the clip on Hopper-v5, 16 trials of 200k steps; then
# the best trial's settings at 1M steps (seed 0), beside item 10's fp32 run of the defaults.
item12() {
  tune --algo disc --env Hopper-v5 --timesteps 200000 --param j_targ=0.0005:0.01:log --param clip_eps=0.1:0.6 \
    --trials 16 --jobs 2 --out "$C/tune_hopper"
  together
  sweep --config "$C/tune_hopper/best.toml" --algo disc --env Hopper-v5 --seeds 0 --timesteps 1000000 --jobs 1 \
    --out "$C/tuned_hopper"
  together
}
for item in $STAGES; do
  declare -F "item$item" > /dev/null || { echo "STAGES: $item is not one of 1 2 4 5 6 7 8 9 10 11 12 13" >&2; exit 2; }
done
for item in $STAGES; do "item$item"; done
if [ ${#failed[@]} -gt 0 ]; then  # the later stages ran; running the script again retries what failed
  echo "$(date -u +%FT%TZ) campaign ended with ${#failed[@]} failed sweep(s); see the lines above and each run's log"
  exit 1
fi
echo "$(date -u +%FT%TZ) campaign complete"
