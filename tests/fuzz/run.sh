#!/usr/bin/env bash
# make fuzz: runs each libFuzzer target of BUILD for SECONDS on its seeds and prints, per target, the
# executions and the crashes (and where the crashing inputs were written). Exit 1 on any crash.
#   tests/fuzz/run.sh BUILD SECONDS [TARGET...]     (TARGET: config, worker_message, ...; default all)
# With FUZZ_RUNS=N in the environment a target also stops after N executions (whichever comes first).
# The seeds (tests/fuzz/corpus/<target>) are copied into BUILD/fuzz-corpus/<target>, where the inputs libFuzzer
# finds accumulate from run to run; the repository's seeds stay as they are.
set -uo pipefail
cd "$(dirname "$0")/../.."
build=$1 seconds=$2
shift 2
targets=("$@")
if ((${#targets[@]} == 0)); then
  for src in tests/fuzz/*_fuzz.cpp; do
    name=$(basename "$src" .cpp)
    targets+=("${name%_fuzz}")
  done
fi

# Leaks in Cyclone DDS, protobuf and the C++ runtime are not ours to fix: tests/sanitize/lsan.supp names them.
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1:symbolize=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
export LSAN_OPTIONS=${LSAN_OPTIONS:-suppressions=$PWD/tests/sanitize/lsan.supp:print_suppressions=0}

passed=0 failed=0
for t in "${targets[@]}"; do
  bin=$build/${t}_fuzz
  if [[ ! -x $bin ]]; then
    echo "fuzz: $t: no $bin (build it with make fuzz)" >&2
    failed=$((failed + 1))
    continue
  fi
  corpus=$build/fuzz-corpus/$t crashes=$build/fuzz-crashes/$t log=$build/fuzz-logs/$t.log
  mkdir -p "$corpus" "$crashes" "$(dirname "$log")"
  cp -n tests/fuzz/corpus/"$t"/* "$corpus"/
  before=$(ls "$crashes" | wc -l)
  dict=()
  [[ -f tests/fuzz/$t.dict ]] && dict=(-dict=tests/fuzz/$t.dict)
  runs=()
  [[ -n ${FUZZ_RUNS:-} ]] && runs=(-runs="$FUZZ_RUNS")
  "$bin" -max_total_time="$seconds" "${runs[@]}" -print_final_stats=1 -timeout=30 -rss_limit_mb=2048 \
    -artifact_prefix="$crashes/" "${dict[@]}" "$corpus" >"$log" 2>&1
  rc=$?
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  found=$(($(ls "$crashes" | wc -l) - before))
  if ((rc == 0 && found == 0)); then
    time=$(sed -n 's/^Done [0-9]* runs in \([0-9]*\) second.*/\1/p' "$log" | tail -1)
    printf 'fuzz: %-16s %10s executions in %s s, 0 crashes (corpus %s)\n' "$t" "${execs:-?}" "${time:-$seconds}" "$corpus"
    passed=$((passed + 1))
  else
    printf 'fuzz: %-16s %10s executions, %d crashes (exit %d): inputs in %s/, log %s\n' "$t" "${execs:-?}" \
      "$found" "$rc" "$crashes" "$log"
    grep -m3 -E '^==[0-9]+==ERROR|runtime error|^fuzz: |deadly signal|Timeout|out-of-memory' "$log" | sed 's/^/    /'
    failed=$((failed + 1))
  fi
done
if ((failed == 0)); then
  echo "fuzz: all $passed targets ran without a crash"
else
  echo "fuzz: $failed of $((passed + failed)) targets crashed or did not run"
fi
((failed == 0))
