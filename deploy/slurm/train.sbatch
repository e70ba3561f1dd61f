#!/bin/bash
# Distributed training on a Slurm allocation: task 0's node runs the learner, the other tasks are rollout
# workers (protos/distributed.proto). Submit from the repository root, after `make build`:
#
#   sbatch -n 9 deploy/slurm/train.sbatch CONFIG [OUT] [-- LEARNER_OPTION...]     1 learner + 8 workers
#
# OUT defaults to runs/<config name>; submitting again with the same OUT resumes from its checkpoint.
# LEARNER_OPTIONs go to zerog-learner after the script's own, so they may override them (--episodes N, --seed S,
# --wait-workers N). Environment: ZEROG_BIN (the build folder, default build/ under the submit folder), ZEROG_PORT
# (the learner's TCP port, default 20000 + job id mod 20000), ZEROG_WORKER_ARGS (extra zerog-worker options).
#
# CURVE by default: the learner listens on every interface, so each job makes its own keys (zerog keygen) in
# OUT/curve/, a folder of mode 0700 (the secret keys 0600), starts the learner and the workers with them, and
# removes the folder when it ends; a job killed outright leaves it private, and the next job replaces it. OUT
# must be on a file system every node reads (it is under the submit folder). ZEROG_CURVE=off opts out (plain
# TCP: any host that reaches the port can join as a worker or read the config and the policies); passing your
# own --curve-secret/--curve-authorized (and ZEROG_WORKER_ARGS) uses your keys instead.
# The learner and the workers are two job steps started with srun --overlap (heterogeneous jobs never start
# on one node); with more tasks than CPUs (one small machine) submit with --overcommit.
#SBATCH --job-name=zerog-train
#SBATCH --output=zerog-train-%j.out
set -uo pipefail

fail() { echo "train.sbatch: $*" >&2; exit 2; }
[[ -n ${SLURM_JOB_ID:-} ]] || fail "not inside a Slurm job: submit with sbatch -n TASKS $0 CONFIG"
[[ $# -ge 1 ]] || fail "usage: sbatch -n TASKS $0 CONFIG [OUT] [-- LEARNER_OPTION...]"
config=$1; shift
out=runs/$(basename "${config%.*}")
if [[ $# -ge 1 && $1 != -- ]]; then out=$1; shift; fi
[[ ${1:-} == -- ]] && shift
cd "${SLURM_SUBMIT_DIR:-.}" || fail "cannot enter the submit folder ${SLURM_SUBMIT_DIR:-}"
[[ -r $config ]] || fail "$config: no such config (paths are relative to the submit folder $PWD)"
bin=${ZEROG_BIN:-$PWD/build}
for b in zerog zerog-learner zerog-worker; do [[ -x $bin/$b ]] || fail "$bin/$b not found: run make build first"; done
tasks=${SLURM_NTASKS:-1}
(( tasks >= 2 )) || fail "$tasks task(s): need at least 2 (1 learner + workers), e.g. sbatch -n 9"

# The learner's address: the NodeAddr of the allocation's first node, as the other nodes reach it.
first=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -1)
host=$(scontrol show node "$first" -o | sed -n 's/.* NodeAddr=\([^ ]*\).*/\1/p')
host=${host:-$first}
port=${ZEROG_PORT:-$((20000 + SLURM_JOB_ID % 20000))}
echo "train.sbatch: job $SLURM_JOB_ID, learner on $first ($host:$port), $((tasks - 1)) workers, run folder $out"

learner_curve=() worker_curve=()
own_keys=no
for a in "$@"; do [[ $a == --curve-secret ]] && own_keys=yes; done
case ${ZEROG_CURVE:-on} in
  off) echo "train.sbatch: ZEROG_CURVE=off: plain TCP, any host that reaches port $port can join the learner" ;;
  on)
    if [[ $own_keys == yes ]]; then
      echo "train.sbatch: CURVE with the keys given to the learner (and ZEROG_WORKER_ARGS)"
    else
      keys=$out/curve
      mkdir -p "$out" || fail "cannot create the run folder $out"
      rm -rf "$keys"
      # Private from the start (no moment at the umask's mode); fails if someone made it in between.
      mkdir -m 700 "$keys" || fail "cannot create the keys folder $keys"
      trap 'rm -rf "$keys"' EXIT
      "$bin/zerog" keygen --out "$keys" >/dev/null || fail "zerog keygen --out $keys failed"
      learner_curve=(--curve-secret "$keys/learner.key" --curve-authorized "$keys/worker.pub")
      worker_curve=(--curve-server-pub "$keys/learner.pub" --curve-secret "$keys/worker.key"
                    --curve-public "$keys/worker.pub")
      echo "train.sbatch: CURVE with this job's keys in $keys (mode 0700, removed when the job ends)"
    fi ;;
  *) fail "ZEROG_CURVE=${ZEROG_CURVE}: expected on or off" ;;
esac

srun --overlap --nodes=1 --ntasks=1 --nodelist="$first" --kill-on-bad-exit=0 \
  "$bin/zerog-learner" --config "$config" --bind "tcp://*:$port" --out "$out" --wait-workers $((tasks - 1)) \
  "${learner_curve[@]}" "$@" &
learner=$!
# Workers wait for the learner by themselves (they say Hello until it answers), and exit when it says so.
# shellcheck disable=SC2086
srun --overlap --ntasks=$((tasks - 1)) --kill-on-bad-exit=0 \
  "$bin/zerog-worker" --connect "tcp://$host:$port" "${worker_curve[@]}" ${ZEROG_WORKER_ARGS:-} &
workers=$!

# A signal to the job (scancel) reaches both steps through srun; forward it and wait for both.
trap 'kill -TERM $learner $workers 2>/dev/null' TERM INT
wait $learner
status=$?
# The learner told the workers to shut down and they exit on it; the 60 s only guard one that never hears it.
for _ in $(seq 600); do kill -0 $workers 2>/dev/null || break; sleep 0.1; done
kill -TERM $workers 2>/dev/null
wait $workers
echo "train.sbatch: learner exited with $status"
exit $status
