#!/usr/bin/env bash
# A real single-node Slurm cluster (Debian's slurm-wlm and munge), configured and run in a
# temporary directory, and the smoke stitching table run on it as a cluster user would:
#   1. the array script `ablate slurm` prints, submitted and waited for: every run exists once
#      and the report is a single-process run's, cell for cell;
#   2. the same with a time limit short enough that the scheduler interrupts tasks mid-run:
#      each task requeues itself, the table completes, every run trained once, nothing
#      half-written;
#   3. scripts/slurm-ablate.sh with a task cancelled (`scancel`) mid-run, then submitted again.
# Outside the temporary directory it writes nothing but what the daemons write themselves
# (none: their state, spool, logs, pid files and munge's socket and key are all in it). It stops
# the daemons it started, by their pids, and leaves nothing running.
# Exit 0: passed. 3: Slurm cannot be installed or started on this machine (skipped). Else failed.
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
bin="${CARGO_TARGET_DIR:-$repo/target}/release"

say() { echo "== $*"; }
skip() {
  echo "skipped: $*"
  exit 3
}
fail() {
  echo "FAILED: $*" >&2
  exit 1
}

[ "$(id -u)" -eq 0 ] || skip "the single-node cluster runs its daemons as root (SlurmUser=root)"
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  command -v apt-get >/dev/null || skip "slurm-wlm and munge are missing and apt-get is not here"
  say "installing slurm-wlm and munge"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -qq slurm-wlm munge >/dev/null 2>&1 ||
    { apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq slurm-wlm munge >/dev/null 2>&1; } ||
    skip "apt-get could not install slurm-wlm and munge"
fi
if [ ! -x "$bin/ablate" ] || [ ! -x "$bin/train" ] || [ ! -x "$bin/collect" ]; then
  say "building the binaries"
  cargo build --release --bins
fi
ablate=$bin/ablate

work=$(mktemp -d /tmp/qtbench-slurm.XXXXXX)
chmod 700 "$work"
mkdir -p "$work"/{munge,state,spool,log,jobs}
export SLURM_CONF=$work/slurm.conf
started=()

# Every job cancelled, then each daemon this script started stopped by its pid.
stop_cluster() {
  set +e
  if [ -f "$work/slurmctld.pid" ]; then
    scancel --quiet --user=root >/dev/null 2>&1
    for _ in $(seq 60); do
      [ -z "$(squeue -h 2>/dev/null)" ] && break
      sleep 1
    done
  fi
  for name in slurmd slurmctld munge/munged; do
    pid=$(cat "$work/$name.pid" 2>/dev/null) || continue
    kill "$pid" 2>/dev/null
    for _ in $(seq 50); do
      kill -0 "$pid" 2>/dev/null || break
      sleep 0.2
    done
    kill -KILL "$pid" 2>/dev/null
  done
  # A job step outlives slurmd only if it was still running: none may be left.
  pkill -KILL -f "$work/" 2>/dev/null
  leftover=$(pgrep -f "$work/" || true)
  [ -z "$leftover" ] || echo "warning: processes still running: $leftover" >&2
  if [ "${KEEP_SLURM_TEST:-0}" = 1 ]; then
    echo "kept $work"
  else
    rm -rf "$work"
  fi
}
trap stop_cluster EXIT

say "munge (socket, key, pid and log in $work/munge)"
dd if=/dev/urandom of="$work/munge/munge.key" bs=1024 count=1 status=none
chmod 600 "$work/munge/munge.key"
munged --force --socket="$work/munge/munge.sock" --key-file="$work/munge/munge.key" \
  --pid-file="$work/munge/munged.pid" --log-file="$work/munge/munged.log" \
  --seed-file="$work/munge/munged.seed" || skip "munged did not start ($(tail -2 "$work/munge/munged.log" 2>/dev/null))"

host=$(hostname -s)
cpus=$(nproc)
memory=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
# Ports nobody listens on.
port=$(( 20000 + RANDOM % 20000 ))
while ss -ltn 2>/dev/null | grep -q ":$port \|:$((port + 1)) "; do port=$(( port + 2 )); done
cat >"$SLURM_CONF" <<CONF
ClusterName=qtbench-test
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
# A requeued job waits cred_expire (120 s by default) before it may start again.
AuthInfo=socket=$work/munge/munge.sock,cred_expire=10
SchedulerParameters=sched_interval=5
SlurmctldPort=$port
SlurmdPort=$(( port + 1 ))
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/log/slurmctld.log
SlurmdLogFile=$work/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
KillWait=5
MinJobAge=600
NodeName=$host CPUs=$cpus RealMemory=$memory State=UNKNOWN
PartitionName=test Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
say "slurmctld and slurmd (ports $port and $((port + 1)), one node: $host, $cpus CPUs)"
slurmctld -f "$SLURM_CONF" || skip "slurmctld did not start: $(tail -3 "$work/log/slurmctld.log" 2>/dev/null)"
slurmd -f "$SLURM_CONF" || skip "slurmd did not start: $(tail -3 "$work/log/slurmd.log" 2>/dev/null)"
for _ in $(seq 60); do
  state=$(sinfo -h -N -o %T 2>/dev/null || true)
  [ "$state" = idle ] && break
  sleep 1
done
[ "$state" = idle ] || skip "the node did not come up (state '${state:-none}'): $(tail -3 "$work/log/slurmd.log")"
sinfo

# Runs each task's output says it trained ("trained <stem>: …"): every run exactly once.
check_trained_once() {
  local outputs=$1 expected=$2 total unique
  total=$(cat $outputs | grep -c '^trained ' || true)
  unique=$(cat $outputs | grep '^trained ' | cut -d: -f1 | sort -u | wc -l)
  echo "   trained lines: $total, distinct runs: $unique (expected $expected)"
  [ "$total" -eq "$expected" ] && [ "$unique" -eq "$expected" ] ||
    fail "runs trained $total times for $unique distinct runs; expected each of $expected once"
}
# One record per run, each whole, and no temporary file left.
check_records() {
  local dir=$1 expected=$2 n
  n=$(find "$dir" -maxdepth 1 -name '*.json' | wc -l)
  echo "   records: $n (expected $expected)"
  [ "$n" -eq "$expected" ] || fail "$dir has $n records, expected $expected"
  if find "$dir" -maxdepth 1 -name '*.tmp*' | grep -q .; then fail "half-written files in $dir"; fi
  "$ablate" report stitching --preset smoke --results "$(dirname "$(dirname "$dir")")" "${set[@]}" >/dev/null 2>&1 ||
    fail "ablate report could not read $dir"
}
# A report without its wall times (the only numbers two runs of the same table may differ in).
timeless() {
  grep -v '^Wall time' "$1/report.md"
  awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) if ($i == "wall_seconds") w = i } { $w = ""; print }' "$1/report.csv"
}
requeues() { cat "$@" | grep -c 'near its time limit: requeued' || true; }

set=()
data=$work/data
say "data, once, as on a cluster's shared storage"
"$ablate" stitching --preset smoke --collect-only --data "$data" >"$work/log/collect.log" 2>&1 ||
  fail "collecting the data: $(tail -5 "$work/log/collect.log")"

say "1. an array of \`ablate slurm\`'s script against one process"
"$ablate" stitching --preset smoke --results "$work/single" --data "$data" --jobs 1 \
  >"$work/log/single.log" 2>&1 || fail "the single process: $(tail -5 "$work/log/single.log")"
"$ablate" slurm stitching --preset smoke --results "$work/results" --data "$data" --shards 4 \
  --time 10 --cpus-per-task 1 >"$work/array.sbatch"
grep '^#SBATCH' "$work/array.sbatch"
(cd "$work/jobs" && sbatch --wait --quiet "$work/array.sbatch") || fail "the array failed: $(tail -5 "$work"/jobs/*.out)"
check_records "$work/results/stitching/smoke" 48
check_trained_once "$work/jobs/qtbench-stitching-*.out" 48
if ! diff <(timeless "$work/results/stitching/smoke") <(timeless "$work/single/stitching/smoke"); then
  fail "the array's report differs from the single process's"
fi
echo "   the array's report.md and report.csv are the single process's, cell for cell"

say "2. sized by the cost model (the smoke runs above timed it); run under a 2-minute limit"
set=(--set steps=400 --set eval_every=400)
mkdir -p "$work/jobs2"
"$ablate" slurm stitching --preset smoke "${set[@]}" --results "$work/results" --data "$data" \
  --cpus-per-task 1 >"$work/limit.sbatch"
grep -E '^# Per-task|^#SBATCH --(array|time)' "$work/limit.sbatch"
grep -q '^#SBATCH --array=1-[0-9]' "$work/limit.sbatch" || fail "no array size"
echo "   submitted as 2 tasks of 2 minutes, so that the scheduler interrupts them"
start=$SECONDS
(cd "$work/jobs2" && sbatch --wait --quiet --array=1-2 --time=2 --signal=B:USR1@45 "$work/limit.sbatch") ||
  fail "the time-limited array failed: $(tail -5 "$work"/jobs2/*.out)"
n=$(requeues "$work"/jobs2/*.out)
echo "   $n requeues in $((SECONDS - start)) s"
[ "$n" -ge 1 ] || fail "no task reached its time limit: make the runs longer"
check_records "$work/results/stitching/smoke+eval_every=400+steps=400" 48
check_trained_once "$work/jobs2/*.out" 48

say "3. scripts/slurm-ablate.sh, a task cancelled mid-run and the array submitted again"
set=(--set steps=200 --set eval_every=200)
mkdir -p "$work/jobs3"
dir3="$work/cancel/stitching/smoke+eval_every=200+steps=200"
# sbatch's own options first (e.g. --wait), then the script's.
submit() {
  (cd "$work/jobs3" && QTBENCH_ABLATE=$ablate sbatch "$@" --parsable --array=1-2 --cpus-per-task=1 \
    --time=30 --output='%x-%A_%a.out' "$repo/scripts/slurm-ablate.sh" stitching smoke "${set[@]}" \
    --results "$work/cancel" --data "$data")
}
job=$(submit)
for _ in $(seq 300); do
  [ "$(find "$dir3" -maxdepth 1 -name '*.json' 2>/dev/null | wc -l)" -ge 6 ] && break
  sleep 0.5
done
scancel "${job}_1"
echo "   cancelled task 1 of job $job with $(find "$dir3" -maxdepth 1 -name '*.json' | wc -l) records written"
for _ in $(seq 600); do
  [ -z "$(squeue -h -j "$job" 2>/dev/null)" ] && break
  sleep 0.5
done
[ "$(find "$dir3" -maxdepth 1 -name '*.json' | wc -l)" -lt 48 ] || fail "cancelled too late: the table was already complete"
submit --wait >/dev/null || fail "the second submission failed"
check_records "$dir3" 48
check_trained_once "$work/jobs3/*.out" 48

say "passed in $SECONDS s"
