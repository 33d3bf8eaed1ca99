#!/usr/bin/env bash
# Builds and runs test suites under sanitizers (CMakePresets.json); installs what is missing and
# fetches the photographs first, so it runs from a fresh clone (CI):
#   scripts/sanitize.sh asan   ASan + UBSan (any finding fails): the core and server suites,
#                              build/asan
#   scripts/sanitize.sh tsan   TSan: the server suites (worker pool, frame decoder, registry,
#                              tokens, both stores with concurrent writers and PostgreSQL notices,
#                              the gRPC adapter through an in-process server, the log and metrics,
#                              restarts and SIGKILL) and the iamri-server child processes they and
#                              the Python tests start, built with TSan too: a report in a child
#                              ends it (exit 66) and fails its test; build/tsan. Debian's gRPC is
#                              not built with TSan, so its own accesses are ignored
#                              (docs/reliability.md, Sanitizers).
#                              tests/sanitizers/tsan.supp says what is suppressed and why
#   scripts/sanitize.sh        both
# Extra arguments after the preset go to ctest (e.g. -R server_api).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
presets=("${1:-asan}")
[ $# -gt 0 ] && shift || presets=(asan tsan)

bash scripts/install-deps.sh
bash scripts/fetch-data.sh
source scripts/compiler-cache.sh
mkdir -p build
for preset in "${presets[@]}"; do
  start=$(date +%s)
  cmake --preset "$preset" "${launcher[@]}" > "build/$preset.configure.log" 2>&1 ||
    { cat "build/$preset.configure.log"; exit 1; }
  cmake --build --preset "$preset" -j "$(nproc)"
  built=$(date +%s)
  ctest --preset "$preset" -j "$(nproc)" "$@"
  echo "sanitize $preset: built in $((built - start)) s, tests ran in $(( $(date +%s) - built )) s"
done
