#!/usr/bin/env bash
# Builds the libFuzzer targets (tests/fuzz) with clang-14, ASan and UBSan in build/fuzz and runs
# each one from a copy of its seed corpus; exits 1 when any target crashes, leaks, times out or
# breaks an invariant (the input is kept in build/fuzz/artifacts/).
#   scripts/fuzz.sh                     each target for FUZZ_SECONDS (default 30) seconds
#   FUZZ_RUNS=1000000 scripts/fuzz.sh   each target for that many executions (the long run)
#   FUZZ_TIMEOUT=N                      seconds one input may take (default 10); libFuzzer counts
#                                       wall time, so a run on a machine that may pause it
#                                       (SIGSTOP, a suspended VM) needs a larger value
#   scripts/fuzz.sh TARGET...           only these (frame_decoder template_registration
#                                       identify_request)
# A crash input is re-run with: build/fuzz/tests/fuzz/fuzz_TARGET build/fuzz/artifacts/FILE
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
build="$root/build/fuzz"
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(frame_decoder template_registration identify_request)

source scripts/compiler-cache.sh
mkdir -p "$root/build"
cmake -S . -B "$build" -G Ninja -DCMAKE_CXX_COMPILER=clang++-14 -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DIAMRI_FUZZ=ON -DIAMRI_BUILD_TESTS=OFF "${launcher[@]}" > "$build.configure.log" 2>&1 ||
  { cat "$build.configure.log"; exit 1; }
cmake --build "$build" -j "$(nproc)" --target "${targets[@]/#/fuzz_}"

if [ -n "${FUZZ_RUNS:-}" ]; then limit=(-runs="$FUZZ_RUNS"); else limit=(-max_total_time="${FUZZ_SECONDS:-30}"); fi
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
failed=0
mkdir -p "$build/artifacts"
for t in "${targets[@]}"; do
  corpus="$build/corpus/$t"
  mkdir -p "$corpus"
  cp -n "tests/fuzz/$t"/* "$corpus/"
  log="$build/$t.log"
  start=$(date +%s)
  if "$build/tests/fuzz/fuzz_$t" "${limit[@]}" -timeout="${FUZZ_TIMEOUT:-10}" -rss_limit_mb=2048 \
       -print_final_stats=1 -artifact_prefix="$build/artifacts/$t-" "$corpus" > "$log" 2>&1; then
    status=ok
  else
    status=FAILED
    failed=1
  fi
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log")
  coverage=$(grep -Eo 'cov: [0-9]+ ft: [0-9]+' "$log" | tail -1 || true)
  echo "fuzz $t: $status, ${runs:-?} executions in $(( $(date +%s) - start )) s, $coverage," \
       "corpus $(ls "$corpus" | wc -l) inputs (log $log)"
  [ "$status" = ok ] || tail -40 "$log"
done
exit $failed
