#!/usr/bin/env bash
# ctest install_consumer: installs the build tree into a temporary prefix, builds
# tests/install/consumer against it with find_package(iamri CONFIG), and runs it against a real
# iamri-server. Usage: run.sh BUILD_DIR SERVER_BINARY IMAGE
set -euo pipefail
build=$1 server=$2 image=$3
work=$(mktemp -d)
trap 'kill "${pid:-}" 2>/dev/null || true; wait 2>/dev/null || true; rm -rf "$work"' EXIT
here=$(cd "$(dirname "$0")" && pwd)

cmake --install "$build" --prefix "$work/prefix" > "$work/install.log"
test -f "$work/prefix/include/iamri/client.h"
cmake -S "$here/consumer" -B "$work/consumer" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_PREFIX_PATH="$work/prefix" > "$work/configure.log" 2>&1 || { cat "$work/configure.log"; exit 1; }
cmake --build "$work/consumer" > "$work/build.log" || { cat "$work/build.log"; exit 1; }

"$server" --port=0 --data-dir="$work/data" --metrics-port=-1 --workers=1 2> "$work/server.log" &
pid=$!
port=
for _ in $(seq 1 300); do
  port=$(sed -n 's/.*listening on 127\.0\.0\.1:\([0-9]*\).*/\1/p' "$work/server.log" | head -1)
  [ -n "$port" ] && break
  kill -0 "$pid" 2>/dev/null || { cat "$work/server.log"; exit 1; }
  sleep 0.1
done
[ -n "$port" ] || { echo "iamri-server did not start"; cat "$work/server.log"; exit 1; }
"$work/consumer/consumer" "127.0.0.1:$port" "$image"
