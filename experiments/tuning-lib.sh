#!/usr/bin/env bash
# Shared by the tuning scripts (sourced, not run): each defines `runs` (one line per run:
# NAME DATASET TRAIN-FLAGS..., on tuning seeds 100 and up only) and the variables below, then
# calls `tuning_main "$@"`. Finished runs are skipped; an interrupted one resumes from its
# checkpoint, so rerunning a script continues it.
#   JOBS         runs side by side, one thread each (first argument; default 2)
#   --list       print the runs, run nothing
#   ONLY=REGEX   only the runs whose name matches
#   BIN=DIR      run the collect, train and ablate binaries in DIR instead of building them
#                (e.g. a copy, so that rebuilding the checkout mid-sweep changes no run)
#   LOG_EVERY=N  keep only every N-th step's training line of a finished run's log.jsonl (its
#                evaluation and critic lines all stay), for long runs whose logs would be MBs
#   mazes, bodies  the datasets the runs train on (collected first if missing)
#   out          where each run's directory goes (result.json and log.jsonl are what lands)
#   curves_flags (optional) more flags for the closing `ablate curves`, e.g. `--paired A B`

# Whether a selected run trains on dataset $1 (the second field of its line).
needs() {
  awk -v id="$1" '$2 == id { found = 1 } END { exit !found }' <<< "$selected"
}

tuning_main() {
  local jobs=${1:-2}
  if [ "$jobs" = "--list" ]; then
    runs
    return 0
  fi
  data=${DATA:-data/quick}
  if [ -n "${BIN:-}" ]; then
    bin=$BIN
  else
    bin="${CARGO_TARGET_DIR:-target}/release"
    cargo build --release --bin collect --bin train --bin ablate
  fi
  local selected
  selected=$(runs | grep -E -- "^(${ONLY:-.*}) ") || {
    echo "no run's name matches ONLY='$ONLY'" >&2
    exit 2
  }
  mkdir -p "$out"
  # The quick preset's datasets (ablate collects the same ones into the same place; 200k maze
  # transitions is the quick preset's `maze_transitions`), only those the selected runs use.
  local id
  for id in "${mazes[@]}"; do
    needs "$id" || continue
    [ -f "$data/$id/manifest.json" ] || "$bin/collect" "$id" --steps 200000 --out "$data/$id"
  done
  for id in "${bodies[@]}"; do
    needs "$id" || continue
    [ -f "$data/$id/manifest.json" ] || "$bin/collect" "$id" --out "$data/$id"
  done
  echo "$selected" | run_lines "$jobs"
  "$bin/ablate" curves "$out" ${curves_flags[@]+"${curves_flags[@]}"}
}

# Runs each line of stdin (NAME DATASET TRAIN-FLAGS...) through run_one, $1 side by side;
# needs bin, data and out set.
run_lines() {
  export -f run_one thin_log
  export bin data out LOG_EVERY
  xargs -P "$1" -L 1 bash -c 'run_one "$@"' _
}

# Keeps the training lines of log $1 whose step + 1 is a multiple of $2, and every other line.
thin_log() {
  [ -f "$1" ] || return 0
  awk -v every="$2" '
    /"kind":"train"/ && match($0, /"step":[0-9]+/) {
      step = substr($0, RSTART + 7, RLENGTH - 7) + 1
      if (step % every != 0) next
    }
    { print }' "$1" > "$1.thin" && mv "$1.thin" "$1"
}

run_one() {
  local name=$1 id=$2
  shift 2
  # Several instances may share one queue (say, one started per core as each frees up): a
  # run belongs to whoever holds its lock, which the kernel drops when that process ends.
  exec 9> "$out/$name.lock"
  if ! flock -n 9; then
    echo "running elsewhere: $name"
    return 0
  fi
  if [ -f "$out/$name/result.json" ]; then
    echo "done already: $name"
    rm -f "$out/$name.lock"
    return 0
  fi
  echo "$(date -u +%H:%M:%S) start $name"
  RAYON_NUM_THREADS=1 "$bin/train" --dataset "$data/$id" --out "$out/$name" "$@" \
    > "$out/$name.log" 2>&1 || { echo "FAILED $name (see $out/$name.log)"; return 1; }
  [ -z "${LOG_EVERY:-}" ] || thin_log "$out/$name/log.jsonl" "$LOG_EVERY"
  rm -rf "$out/$name/checkpoint" "$out/$name.log" "$out/$name.lock"
  echo "$(date -u +%H:%M:%S) done $name"
}
