#!/bin/bash
# The paper's protocol for one task, detached, for machines that are lent by the hour:
#   bash results/run.sh start TASK [SEEDS] [REPLAY_SLOTS]   # LAIfO, then LAIL and BC once the expert videos exist
#   bash results/run.sh experts TASK [TASK ...] [-- OPTIONS] # state-based experts beside them, detached
#   bash results/run.sh bc TASK [TASK ...] [-- OPTIONS]    # BC alone (1e4 steps, 3 seeds), detached
#   bash results/run.sh ratio TASK [-- OPTIONS]            # LAIfO beside PatchAIL-W, for table_V-IfO's
#                                                          # wall-clock ratio: the expert videos first, then
#                                                          # both in the same minute, detached
#   bash results/run.sh alone TASK ALGO [ALGO ...] [-- OPTIONS]  # the expert videos, then a run of each ALGO
#                                                          # in turn, each with the card to itself (its seeds
#                                                          # in one process), detached; a run that fails does
#                                                          # not stop the next (`alone TASK laifo patchail --
#                                                          # --frames 30000`: the ratio from runs each alone)
#   bash results/run.sh versus TASK ALGO "OPTIONS_A" "OPTIONS_B"  # an ablation: the expert videos, then
#                                                          # ALGO under each set of options, side by side in
#                                                          # the same minute (runs ..._gpu_TIME_a and _b),
#                                                          # detached (`versus cartpole_balance laifo
#                                                          # "--num-worlds 1" "--num-worlds 2"`)
#   bash results/run.sh ppo TASK [TASK ...] [-- OPTIONS]   # PPO state experts (laifo_jax.ppo: the humanoids,
#                                                          # whose DDPG expert takes GPU hours), one after
#                                                          # another, each alone, detached, then shipped there
#                                                          # and its videos rendered (for `alone TASK laifo`)
#   bash results/run.sh collect DIR                        # small files of every run -> DIR/runs.tar.gz,
#                                                          # experts' best policies -> DIR/policies.tar.gz
#   bash results/run.sh watch DIR N                        # collect into DIR every minute, N times or until
#                                                          # no train.py, PPO, expert render or ship runs (a call cut
#                                                          # short by the device budget still returns the last)
#   bash results/run.sh ingest DIR                         # here: -> results/runs/NAME (+ expert runs to ship)
#   bash results/run.sh carry RUN DIR N                    # RUN's newest checkpoint + small files, in
#                                                          # 15-MiB parts: the next N not yet handed -> DIR
#   bash results/run.sh bring DEST DIR [DIR ...]           # here: the carried parts -> DEST/RUN
#   bash results/run.sh send RUN_DIR PARTS                 # here: RUN_DIR -> PARTS/K/ (45 MiB each)
#   bash results/run.sh recut DIR [SIZE]                   # here: ../shared/device/bundle.sh's parts in DIR
#                                                          # (.device) cut again to SIZE (45M), to be carried
#                                                          # beside this tree in calls of at most 64 MiB
#   bash results/run.sh stop                               # kill -9 (a SIGTERM'd run checkpoints first)
# Carrying a run to the next lent machine (a pixel lane's checkpoint is 0.1-0.3 GB, its replay kept as
# joint positions): `carry` on the GPU, call after call until every part is out; here
# `bring DEST DIR...` joins the fetched parts into DEST/RUN and `send DEST/RUN PARTS` splits
# it into carry-sized parts (PARTS/1, PARTS/2, ...) whose `place.sh`, sourced on the next
# machine one part per call, rebuilds /tmp/laifo_runs/runs/RUN for `train.py --resume`.
# Runs go to /tmp/laifo_runs/runs/TASK_ALGO_gpu_STARTTIME (a later run never takes an earlier one's
# name, here or in results/runs), logs to /tmp/laifo_runs/logs. The three processes share one
# GPU: XLA_PYTHON_CLIENT_MEM_FRACTION 0.3 for LAIfO and for LAIL, 0.1 for BC (no replay; its
# 1e4 steps take minutes), 0.3 left: up to four state-based experts at 4% each (DDPG on states,
# hidden 256, batch 1024, 16 worlds, learning rates 1e-4 and 3e-4 as two lanes: the recipe of the
# shipped GPU experts; 20-episode evaluations choose the best policy) and some 15% unclaimed, for
# Warp's allocations and each process's CUDA context, which lie outside these fractions (with 0.35,
# 0.35, 0.15 and three experts at 0.05, LAIL died in Warp's allocator).
# REPLAY_SLOTS (default 1M, the paper's) can be lowered to fit two processes of several seeds: a
# run that stops before filling it is unchanged.
# Afterwards: python -m laifo_jax.report results/
set -euo pipefail
cd "$(dirname "$0")/.."
base=${LAIFO_RUNS:-/tmp/laifo_runs}  # LAIFO_RUNS: elsewhere (the tests)
# One run, in the foreground; no evaluation videos: what comes back from a lent machine is the small files.
one() {  # TASK ALGO MEM_FRACTION STARTED [train.py options]; its log is named after its run
  local task=$1 algo=$2 mem=$3; local run=${task}_${algo}_gpu_$4; shift 4
  XLA_PYTHON_CLIENT_MEM_FRACTION=$mem python train.py --env "$task" --algo "$algo" "$@" --device gpu \
    --video-every 0 --out-dir "$base/runs/$run" > "$base/logs/$run.log" 2>&1
}
# FILE cut into SIZE parts, the Kth in PREFIX<K>/ beside NPARTS and SHA256 (of FILE, given: the callers
# have it), for a lent machine to join one call at a time; FILE goes.
cut_into_calls() {  # FILE SIZE PREFIX SHA256
  local file=$1 size=$2 prefix=$3 sum=$4 n i=1 f
  split -b "$size" -d -a 2 "$file" "$file.part_" && rm "$file"
  n=$(ls "$file".part_* | wc -l)
  for f in "$file".part_*; do
    mkdir -p "$prefix$i"; mv "$f" "$prefix$i/part_${f##*.part_}"
    echo "$sum" > "$prefix$i/SHA256"; echo "$n" > "$prefix$i/NPARTS"; i=$((i + 1))
  done
}
# The task's expert videos, rendered once, unless every ALGO learns from the task reward alone (DrQ-v2, the
# state-based expert).
render_for() {  # TASK ALGO...
  local task=$1 algo; shift
  for algo in "$@"; do
    case $algo in drqv2|expert) ;; *) XLA_PYTHON_CLIENT_MEM_FRACTION=0.5 python -m laifo_jax.experts render "$task"; return ;; esac
  done
}
# tar -czf ARCHIVE ...: files being written atomically ('*.tmp', a policy mid-save) left out; status 1,
# "file changed as we read it" (a run appending to its logs), is an archive still whole for the rest,
# and the next collect takes the changed file: only a status above 1 fails.
tar_gz() {
  tar -czf "$1" --exclude='*.tmp' "${@:2}" || { local s=$?; [ $s -eq 1 ] || return $s; }
}
# The arguments TASK ... [-- OPTIONS] as tasks=(TASK ...) and options="OPTIONS" (train.py's, for every task).
tasks_and_options() {
  tasks=(); while [ $# -gt 0 ] && [ "$1" != "--" ]; do tasks+=("$1"); shift; done; shift $(( $# > 0 )); options="$*"
}
# One detached run of ALGO per task, all started in the same minute.
detach_each() {  # ALGO MEM_FRACTION "train.py options" TASK...
  local algo=$1 mem=$2 options=$3 started; shift 3
  [ $# -gt 0 ] || { echo "$algo: name at least one task" >&2; exit 2; }
  mkdir -p "$base/logs"; started=$(date -u +%Y%m%d_%H%M)
  for task in "$@"; do
    setsid nohup bash "$0" one "$task" "$algo" "$mem" "$started" $options > /dev/null 2>&1 < /dev/null &
  done
  echo "started $algo: $*; logs in $base/logs"
}
case "${1:-}" in
start)
  task=${2:?task}; seeds=${3:-3}; slots=${4:-1000000}
  mkdir -p "$base/logs"
  setsid nohup bash "$0" pipeline "$task" "$seeds" "$slots" "$(date -u +%Y%m%d_%H%M)" \
    > "$base/logs/pipeline.log" 2>&1 < /dev/null &
  echo "started $task: LAIfO, LAIL and BC, $seeds seed(s) each; logs in $base/logs" ;;
pipeline)
  task=$2; seeds=$3; slots=$4; started=$5; options=(--num-seeds "$seeds" --replay-capacity "$slots")
  one "$task" laifo 0.3 "$started" "${options[@]}" &
  # LAIL and BC start once LAIfO has rendered (and atomically written) the expert videos they share.
  for _ in $(seq 600); do compgen -G "experts/${task}_*.npz" > /dev/null && break; sleep 2; done
  one "$task" lail 0.3 "$started" "${options[@]}" &
  one "$task" bc 0.1 "$started" "${options[@]}" &
  wait ;;
one)  # internal: detach_each's runs
  shift; one "$@" ;;
experts)  # TASK ... [-- more train.py options, for every task]
  tasks_and_options "${@:2}"
  detach_each expert 0.04 "--hidden-dim 256 --batch-size 1024 --num-worlds 16 --sweep lr=1e-4,3e-4 --frames 1000000
    --eval-every-frames 20000 --num-eval-episodes 20 $options" "${tasks[@]}" ;;
bc)  # TASK ... [-- more train.py options]; each renders its task's expert videos first where they are missing
  tasks_and_options "${@:2}"
  detach_each bc 0.1 "--num-seeds 3 $options" "${tasks[@]}" ;;
ratio)  # TASK [-- OPTIONS], e.g. -- --seed 1 --num-worlds 2 --replay-capacity 400000 --checkpoint-every 0
  task=${2:?task}; shift 2; [ "${1:-}" != "--" ] || shift; mkdir -p "$base/logs"
  # the ratio is of times to 75% of the expert: neither run may spend its first minutes rendering
  # the videos, or be slowed by the other rendering them
  setsid nohup bash "$0" after_render "$task" 0.3 "$*" together laifo patchail > "$base/logs/ratio_$task.log" 2>&1 < /dev/null &
  echo "started $task: expert videos, then LAIfO and PatchAIL-W side by side; logs in $base/logs" ;;
alone)  # TASK ALGO [ALGO ...] [-- OPTIONS], e.g. -- --num-seeds 3 --num-worlds 2 --replay-capacity 400000
  task=${2:?task}; tasks_and_options "${@:3}"; algos=("${tasks[@]}")
  [ ${#algos[@]} -gt 0 ] || { echo "alone: name at least one algo after the task" >&2; exit 2; }
  for algo in "${algos[@]}"; do  # options without the -- before them would run as algos
    case $algo in -*) echo "alone: '$algo' is not an algo; train.py's options go after --:" \
      "alone TASK ALGO [ALGO ...] -- OPTIONS" >&2; exit 2 ;; esac
  done
  mkdir -p "$base/logs"
  # the card to one process (its seeds mapped in it), 0.15 left for Warp and the CUDA context
  setsid nohup bash "$0" after_render "$task" 0.85 "$options" in_turn "${algos[@]}" > "$base/logs/alone_$task.log" 2>&1 < /dev/null &
  echo "started $task: expert videos, then ${algos[*]} one after another, each alone on the card; logs in $base/logs" ;;
versus)  # TASK ALGO "OPTIONS_A" "OPTIONS_B"
  task=${2:?task}; algo=${3:?algo}; ok=$(( $# == 5 ))
  for o in "${@:4}"; do case $o in ""|-*) ;; *) ok=0 ;; esac; done  # train.py's options all start with -
  [ $ok = 1 ] || { echo "versus: TASK ALGO \"OPTIONS_A\" \"OPTIONS_B\", each set of train.py options" \
    "quoted as one argument" >&2; exit 2; }
  mkdir -p "$base/logs"
  # two processes of the card's 0.85 (see `alone`): 0.4 each
  setsid nohup bash "$0" versus_run "$task" "$algo" "$4" "$5" > "$base/logs/versus_$task.log" 2>&1 < /dev/null &
  echo "started $task: expert videos, then $algo with \"$4\" beside $algo with \"$5\"; logs in $base/logs" ;;
versus_run)  # internal: TASK ALGO "OPTIONS_A" "OPTIONS_B"
  task=$2; algo=$3
  render_for "$task" "$algo"
  started=$(date -u +%Y%m%d_%H%M)
  one "$task" "$algo" 0.4 "${started}_a" $4 & one "$task" "$algo" 0.4 "${started}_b" $5 & wait ;;
ppo)  # TASK [TASK ...] [-- laifo_jax.ppo options, for every task]: one after another, each alone on the card
  tasks_and_options "${@:2}"; [ ${#tasks[@]} -gt 0 ] || { echo "ppo: name at least one task" >&2; exit 2; }
  mkdir -p "$base/logs" "$base/runs"
  setsid nohup bash "$0" ppo_each "$options" "${tasks[@]}" > "$base/logs/ppo.log" 2>&1 < /dev/null &
  echo "started ${tasks[*]}: PPO experts one after another, each alone on the card, shipped and its videos" \
    "rendered there once it ends; logs in $base/logs" ;;
ppo_each)  # internal: "OPTIONS" TASK...; runs named *_expert_gpu_* so that collect packs their best policies.
  # A task that fails does not stop the next one: its log says why.
  options=$2; shift 2
  for task in "$@"; do
    bash "$0" ppo_ship "$task" "$base/runs/${task}_expert_gpu_$(date -u +%Y%m%d_%H%M)" $options \
      > "$base/logs/${task}_ppo.log" 2>&1 < /dev/null || echo "$task: PPO, ship or render failed (exit $?)"
  done ;;
ppo_ship)  # internal: TASK RUN_DIR [options]. A run that ends (not one stopped) is shipped on this machine,
  # its 100 measuring episodes on the GPU, and its expert videos rendered at once, into experts/, where an
  # `alone TASK ALGO` after it finds them (the shipped file lies in this machine's copy of the tree, which a
  # later call may copy afresh); the shipped file is kept in the run's shipped/, where collect packs it
  task=$2; run=$3; shift 3
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.85 python -m laifo_jax.ppo --env "$task" "$@" --out-dir "$run" || exit $?
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 python -m laifo_jax.experts ship "$run" || exit $?
  mkdir -p "$run/shipped" && cp "laifo_jax/expert_policies/$task.npz" "$run/shipped/"
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.5 python -m laifo_jax.experts render "$task" ;;
after_render)  # internal: TASK MEM_FRACTION "OPTIONS" together|in_turn ALGO...: the expert videos, then the
  # runs, together under one start time or one after another, each under its own
  task=$2; mem=$3; options=$4; mode=$5; shift 5
  render_for "$task" "$@"
  if [ "$mode" = together ]; then
    started=$(date -u +%Y%m%d_%H%M)
    for algo in "$@"; do one "$task" "$algo" "$mem" "$started" $options & done
    wait
  else
    for algo in "$@"; do
      one "$task" "$algo" "$mem" "$(date -u +%Y%m%d_%H%M)" $options || echo "$task $algo: failed (exit $?), its log says why"
    done
  fi ;;
collect)
  out=${2:?dir}; mkdir -p "$out" "$base/runs" "$base/logs"  # runs/ appears only once a run has its expert videos
  # each archive under a temporary name, then renamed: a call killed mid-write keeps the last whole one
  tar_gz "$out/runs.tar.gz.tmp" --exclude='*.npz' --exclude='checkpoints' --exclude='*.mp4' -C "$base" runs logs
  mv "$out/runs.tar.gz.tmp" "$out/runs.tar.gz"
  best=$(cd "$base/runs" && { compgen -G "*_expert_gpu_*/policies/lane*_best.npz"; compgen -G "*_expert_gpu_*/shipped/*.npz"; } || true)
  [ -z "$best" ] || { (cd "$base/runs" && tar_gz "$out/policies.tar.gz.tmp" $best) && mv "$out/policies.tar.gz.tmp" "$out/policies.tar.gz"; }
  for f in "$base"/logs/*.log; do
    echo "== $f"
    # Warp prints a warning per overflowing step, which would fill the tail: a count instead
    n=$(grep -c 'overflow - please increase' "$f" || true)
    [ "$n" = 0 ] || echo "!! $n Warp overflow warnings: it dropped contacts or constraint rows (buffers: envs/core.py)"
    grep -v '^WARNING\|^I0000\|^W0000\|overflow - please increase\|To disable the print warning' "$f" | tail -n 6 || true
  done ;;
watch)
  out=${2:?dir}; n=${3:?times}; mkdir -p "$out"
  for _ in $(seq "$n"); do
    # a failed collect must not end the call early: the lent machine goes back 30 s after a call
    # ends, and the runs with it (LAIFO_WATCH_S: a shorter minute, for the tests)
    sleep "${LAIFO_WATCH_S:-55}"; bash "$0" collect "$out" > "$out/collect.txt" 2>&1 \
      || echo "collect failed (exit $?), watch goes on: $out/collect.txt says why"
    # the expert videos that `ratio` and `alone` render before their runs start count as running, and
    # so does shipping the expert that a PPO run has just made, before `ppo` renders its videos
    pgrep -f "train.py .*$base/runs/|laifo_jax.ppo .*$base/runs/|laifo_jax.experts (render|ship)" > /dev/null \
      || { echo "no run, expert render or ship is left: watch stops (device time is not spent on nothing)"; break; }
  done
  tail -n 60 "$out/collect.txt" ;;
ingest)
  src=${2:?dir}; tmp=$(mktemp -d); tar -xzf "$src/runs.tar.gz" -C "$tmp"
  [ -f "$src/policies.tar.gz" ] && tar -xzf "$src/policies.tar.gz" -C "$tmp/runs"
  # expert runs, whole enough for `experts ship` (the files_at copy is read-only); LAIFO_INGEST: the tests'
  ship=${LAIFO_INGEST:-/tmp/laifo_ingest}
  for d in "$tmp"/runs/*/; do
    name=$(basename "$d"); [ -f "$d/metrics.csv" ] || continue
    mkdir -p "results/runs/$name"
    for f in metrics.csv config.json command.txt; do [ -f "$d/$f" ] && cp "$d/$f" "results/runs/$name/"; done
    echo "results/runs/$name: $(($(wc -l < "$d/metrics.csv") - 1)) rows"
    if compgen -G "$d/policies/lane*_best.npz" > /dev/null; then  # only experts' policies were packed
      rm -rf "$ship/$name"; mkdir -p "$ship"; cp -r "$d" "$ship/"
      echo "to ship: python -m laifo_jax.experts ship $ship/$name"
    fi
    for f in "$d"/shipped/*.npz; do  # shipped on the lent machine, measured there: taken here by hand
      if [ -f "$f" ]; then
        echo "shipped there: $ship/$name/shipped/$(basename "$f"); to use it here, copy it into" \
          "laifo_jax/expert_policies/ unless the one already there is better"
      fi
    done
  done
  rm -rf "$tmp" ;;
carry)
  run=${2:?run name}; out=${3:?dir}; n=${4:?parts}; c=$base/carry/$run; mkdir -p "$out"
  if [ ! -f "$c/SHA256" ]; then
    pid=$(pgrep -f "train.py .*$base/runs/$run( |$)" || true)  # started with --out-dir or --resume
    [ -z "$pid" ] || kill -STOP $pid  # no newer checkpoint replaces this one while it is read
    # complete ones only: Orbax writes into frame_N.orbax-checkpoint-tmp-* and renames when done
    newest=$(ls -d "$base/runs/$run"/checkpoints/frame_* 2>/dev/null | grep -E '/frame_[0-9]{12}$' | sort | tail -n 1 || true)
    if [ -z "$newest" ]; then
      [ -z "$pid" ] || kill -CONT $pid; echo "$run: no complete checkpoint in $base/runs/$run yet" >&2; exit 1
    fi
    rm -rf "$c"; mkdir -p "$c"
    tar -cf "$c/run.tar" -C "$base/runs" --exclude=checkpoints "$run"
    tar -rf "$c/run.tar" -C "$base/runs" "${newest#$base/runs/}"
    [ -z "$pid" ] || kill -CONT $pid
    (cd "$c" && split -b 15M -d -a 2 run.tar "$run.part_" && sha256sum run.tar | cut -d' ' -f1 > SHA256 && rm run.tar)
    echo "$run: $(basename "$newest"), $(ls "$c"/*.part_* | wc -l) parts"
  fi
  cp "$c/SHA256" "$out/$run.SHA256"
  for f in $(ls "$c"/*.part_* 2>/dev/null | head -n "$n"); do mv "$f" "$out/"; done
  echo "$run: $(ls "$c"/*.part_* 2>/dev/null | wc -l) parts still to carry" ;;
bring)  # here: DEST DIR... (the fetched dirs holding RUN.part_NN and RUN.SHA256)
  dest=${2:?dest}; shift 2; sha=$(ls "$1"/*.SHA256 | head -n 1); run=$(basename "$sha" .SHA256)
  tmp=$(mktemp -d); cat $(for d in "$@"; do ls "$d/$run".part_* 2>/dev/null; done | sort -t_ -k2) > "$tmp/run.tar"
  [ "$(sha256sum "$tmp/run.tar" | cut -d' ' -f1)" = "$(cat "$sha")" ] || { echo "$run: parts missing or mixed (checksum)" >&2; exit 1; }
  mkdir -p "$dest" && tar -xf "$tmp/run.tar" -C "$dest" && rm -rf "$tmp"
  echo "$dest/$run: $(ls "$dest/$run/checkpoints")" ;;
send)  # here: RUN_DIR PARTS_DIR
  src=${2:?run dir}; parts=${3:?parts dir}; run=$(basename "$src"); rm -rf "$parts"; mkdir -p "$parts"
  tar -cf "$parts/run.tar" -C "$(dirname "$src")" "$run"
  cut_into_calls "$parts/run.tar" 45M "$parts/" "$(sha256sum "$parts/run.tar" | cut -d' ' -f1)"
  n=$(cat "$parts/1/NPARTS")
  for d in "$parts"/*/; do
    echo "$run" > "$d/RUN"
    cat > "$d/place.sh" <<'PLACE'
# Sourced on the GPU machine, one part per call; the last rebuilds /tmp/laifo_runs/runs/RUN.
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"; run=$(cat "$here/RUN"); b=${LAIFO_RUNS:-/tmp/laifo_runs}
s=$b/carry_in/$run; mkdir -p "$s" "$b/runs"; cp "$here"/part_* "$s/"
if [ "$(ls "$s"/part_* | wc -l)" -lt "$(cat "$here/NPARTS")" ]; then
  echo "$run: $(ls "$s"/part_* | wc -l) of $(cat "$here/NPARTS") parts placed; carry the next"
elif cat "$s"/part_* > "$s/run.tar" && [ "$(sha256sum "$s/run.tar" | cut -d' ' -f1)" = "$(cat "$here/SHA256")" ]; then
  tar -xf "$s/run.tar" -C "$b/runs" && rm -rf "$s" && echo "placed $b/runs/$run"
else
  echo "$run: checksum mismatch (parts of different sends?)"; rm -f "$s/run.tar"
fi
PLACE
  done
  echo "$run: $n part(s) in $parts/1..$n; on the GPU, one call each: source $parts/K/place.sh" ;;
recut)  # here: DIR [SIZE]; bundle.sh cuts 60-MiB parts, over a call's 64 MiB with this tree beside them
  dir=${2:?dir, e.g. .device}; size=${3:-45M}
  [ -f "$dir/SHA256" ] || { echo "recut: no $dir/SHA256; build the bundle first: bash ../shared/device/bundle.sh" >&2; exit 1; }
  tmp=$(mktemp -d "$dir/.recut.XXXXXX"); trap 'rm -rf "$tmp"' EXIT
  # the parts in the order they were cut (part_9 before part_10; p10 would sort before p2)
  mapfile -t cut_parts < <(find "$dir" -mindepth 2 -maxdepth 2 -path "$dir/p*/part_*" \
    | awk -F/ '{print $NF "\t" $0}' | sort -V | cut -f2)
  [ ${#cut_parts[@]} -gt 0 ] && cat "${cut_parts[@]}" > "$tmp/bundle.tar.xz"
  sum=$(cat "$dir/SHA256")
  if [ ! -f "$tmp/bundle.tar.xz" ] || [ "$(sha256sum "$tmp/bundle.tar.xz" | cut -d' ' -f1)" != "$sum" ]; then
    echo "recut: the parts in $dir do not join into the bundle of $dir/SHA256 (a part missing or from" \
      "another build); build it again: bash ../shared/device/bundle.sh" >&2; exit 1
  fi
  cut_into_calls "$tmp/bundle.tar.xz" "$size" "$tmp/new_p" "$sum"
  n=$(cat "$tmp/new_p1/NPARTS"); stage=$(ls "$dir"/p*/stage.sh | head -n 1)
  for ((i = 1; i <= n; i++)); do cp "$stage" "$tmp/new_p$i/"; done
  # the old parts go only once every new one is whole; from here on a stopped recut leaves both in $tmp
  trap - EXIT; mkdir "$tmp/old"; mv "$dir"/p* "$tmp/old/"
  for ((i = 1; i <= n; i++)); do mv "$tmp/new_p$i" "$dir/p$i"; done
  rm -rf "$tmp"
  du -sh "$dir"/p*
  echo "carry each of $dir/p1 .. $dir/p$n in its own call, back to back: source $dir/pK/stage.sh" ;;
stop)
  pkill -9 -f "train.py --env|laifo_jax.ppo --env" || true ;;
*)
  awk 'NR > 1 && !/^#/ {exit} NR > 1' "$0"; exit 2 ;;  # the usage: the header above
esac
