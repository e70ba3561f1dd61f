#!/usr/bin/env bash
# What a stuck worker costs a run: zerog-learner --episodes N with one real zerog-worker, alone and beside a
# peer that says Hello, heartbeats and never returns a trajectory (tests/peers/zerog_peer.py silent). Prints
# each run's wall time, its collection time (the learner's closing line) and whether both last_policy.pb are byte-identical. Timing only: no verdict.
#
#   tests/peers/measure_stuck.sh [BUILD_DIR] [CONFIG] [EPISODES] [LEARNER_OPTION...]
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
build=${1:-build}
config=${2:-deploy/configs/paper.pbtxt}
episodes=${3:-600}
shift $(($# < 3 ? $# : 3))
out=$(mktemp -d /tmp/zerog_stuck.XXXXXX)
pids=()
trap 'for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done' EXIT

run() {  # run NAME WAIT_WORKERS WITH_PEER
  local name=$1 wait=$2 peer=$3 endpoint=""
  shift 3
  "$build/zerog-learner" --config "$config" --out "$out/$name" --bind tcp://127.0.0.1:0 --episodes "$episodes" \
    --wait-workers "$wait" "$@" >"$out/$name.log" 2>&1 &
  local learner=$!
  pids+=("$learner")
  for _ in $(seq 200); do
    endpoint=$(grep -o 'listening on tcp://[0-9.:]*' "$out/$name.log" | head -1 | cut -d' ' -f3) || true
    [[ -n $endpoint ]] && break
    sleep 0.05
  done
  local start=$(date +%s.%N)
  if [[ $peer == 1 ]]; then
    /usr/bin/python3 "$here/zerog_peer.py" silent "$endpoint" stuck >"$out/$name.peer.log" 2>&1 &
    pids+=($!)
  fi
  "$build/zerog-worker" --connect "$endpoint" >"$out/$name.worker.log" 2>&1 &
  pids+=($!)
  wait "$learner"
  local end=$(date +%s.%N)
  printf '%-20s wall %6.2f s   %s   %s\n' "$name" "$(echo "$end - $start" | bc)" \
    "$(grep -o 'collecting [0-9.]* s' "$out/$name.log" | tail -1)" \
    "$(grep -o 'backup episodes [0-9]*' "$out/$name.log" | tail -1)"
}

run alone 1 0 "$@"
run beside-stuck-peer 2 1 "$@"
if cmp -s "$out/alone/last_policy.pb" "$out/beside-stuck-peer/last_policy.pb"; then
  echo "last_policy.pb: byte-identical"
else
  echo "last_policy.pb: DIFFERENT"
fi
echo "logs in $out"
