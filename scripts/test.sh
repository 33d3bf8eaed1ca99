#!/usr/bin/env bash
# Installs what is missing, builds everything with warnings as errors and runs the whole test
# suite (unit, end-to-end and service tests). This is the README's test command and CI's.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

bash scripts/install-deps.sh
bash scripts/fetch-data.sh
source scripts/compiler-cache.sh
cmake --preset ci "${launcher[@]}"
cmake --build --preset ci -j "$(nproc)"
ctest --preset ci -j "$(nproc)"
