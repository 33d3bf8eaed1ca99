#!/usr/bin/env bash
# The formatting check of .ci/run: no line of the C++ files git tracks is over .clang-format's
# 100-column limit where clang-format-14 would break it. Only those lines are asked about (with
# --lines), so that the check holds the limit without reformatting every file; a line it cannot
# break (a long string or URL) passes. Names each file and line that fails, with the fix:
#   clang-format-14 -i --lines=N:N FILE
#
# usage: bash scripts/check-format.sh [--fix]   (--fix: reformats those lines in place)
set -euo pipefail
fix=0
[[ "${1:-}" == "--fix" ]] && fix=1
cd "$(dirname "${BASH_SOURCE[0]}")/.."
format="${CLANG_FORMAT:-clang-format-14}"
command -v "$format" >/dev/null || { echo "check-format: $format not found" >&2; exit 1; }
limit=100
failed=0
while IFS= read -r -d '' file; do
  mapfile -t long < <(awk -v limit="$limit" 'length($0) > limit { print FNR }' "$file")
  [[ ${#long[@]} -eq 0 ]] && continue
  ranges=()
  for line in "${long[@]}"; do ranges+=("--lines=$line:$line"); done
  if [[ $fix -eq 1 ]]; then
    "$format" -i "${ranges[@]}" "$file"
  elif ! "$format" --dry-run --Werror "${ranges[@]}" "$file" >/dev/null 2>&1; then
    for line in "${long[@]}"; do
      echo "check-format: $file:$line is over $limit columns: clang-format-14 -i --lines=$line:$line $file"
    done
    failed=1
  fi
done < <(git ls-files -z -- '*.cc' '*.h' '*.cpp' '*.hpp')
if [[ $failed -ne 0 ]]; then
  echo "check-format: lines over the column limit (.clang-format)" >&2
  exit 1
fi
echo "check-format: every line of the tracked C++ files within $limit columns (clang-format-14)"
