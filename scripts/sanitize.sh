#!/usr/bin/env bash
# Builds and runs test suites under sanitizers (CMakePresets.json):
#   scripts/sanitize.sh asan   ASan + UBSan (any finding fails): the core and server suites,
#                              build/asan
#   scripts/sanitize.sh tsan   TSan: the server suites, build/tsan (tests/sanitizers/tsan.supp says what is
#                              suppressed and why)
#   scripts/sanitize.sh        both
# Extra arguments after the preset go to ctest (e.g. -R server_api).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
mkdir -p build
presets=("${1:-asan}")
[ $# -gt 0 ] && shift || presets=(asan tsan)
for preset in "${presets[@]}"; do
  start=$(date +%s)
  cmake --preset "$preset" > "build/$preset.configure.log" 2>&1 ||
    { cat "build/$preset.configure.log"; exit 1; }
  cmake --build --preset "$preset" -j "$(nproc)"
  built=$(date +%s)
  ctest --preset "$preset" -j "$(nproc)" "$@"
  echo "sanitize $preset: built in $((built - start)) s, tests ran in $(( $(date +%s) - built )) s"
done
