#!/bin/bash
# One set of the README's "Training speed" measurements: BM_FmaPeak, then PAIRS rounds of paper runs in one
# process, with --workers 2 (shared memory) and with --workers 2 --transport tcp, then BM_FmaPeak again, and a byte
# check of every run's policy against the first.
#   docs/speed_set.sh [PAIRS (5)] [RUN_DIR (/tmp/zerog_speed)]      from the repository root, after make build
#   MODES="in-process workers" docs/speed_set.sh ...                  a subset of in-process, workers, workers-tcp
#   ALTERNATE=1 docs/speed_set.sh ...                                 even rounds run the modes in reverse order
set -u
pairs=${1:-5}
dir=${2:-/tmp/zerog_speed}
modes=${MODES:-in-process workers workers-tcp}
peak() {
  build/zerog-bench --benchmark_filter='BM_FmaPeak' --benchmark_repetitions=3 --benchmark_report_aggregates_only=true \
    2>&1 | grep median
}
echo "== $(date -u +%FT%TZ) peak before"; peak
for i in $(seq 1 "$pairs"); do
  order=$modes
  [ "${ALTERNATE:-0}" = 1 ] && [ $((i % 2)) = 0 ] && order=$(echo $modes | tr ' ' '\n' | tac | tr '\n' ' ')
  for mode in $order; do
    out="$dir/${mode}_$i"
    rm -rf "$out"
    extra=()
    [ "$mode" = workers ] && extra=(--workers 2)
    [ "$mode" = workers-tcp ] && extra=(--workers 2 --transport tcp)
    start=$(date +%s.%N)
    build/zerog train --config deploy/configs/paper.pbtxt --out "$out" "${extra[@]}" 2>&1 | grep -E '^time' |
      sed "s/^/$mode $i: /"
    echo "$mode $i: wall $(awk -v s="$start" -v e="$(date +%s.%N)" 'BEGIN { printf "%.2f", e - s }') s"
  done
done
echo "== $(date -u +%FT%TZ) peak after"; peak
for i in $(seq 1 "$pairs"); do
  for mode in $modes; do
    cmp -s "$dir/in-process_1/last_policy.pb" "$dir/${mode}_$i/last_policy.pb" || echo "DIFFERENT: $mode $i"
  done
done
echo "policies compared with in-process_1"
