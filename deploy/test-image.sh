#!/usr/bin/env bash
# Builds the image of deploy/Dockerfile from a clean checkout of HEAD, runs it and checks it from
# outside, with no Docker engine and no registry (Debian 12, root; .ci/run runs it):
#   1. bootstraps the base images the Dockerfile names (debian:12, debian:12-slim) from Debian's
#      archive with mmdebstrap, cached in .cache/image (or $IAMRI_CACHE_DIR/image) and in
#      buildah's store, so a second run skips it;
#   2. builds the image with `buildah bud --isolation chroot` (layers cached);
#   3. checks what it holds: non-root user, no compiler, no -dev package, every library found,
#      the size within the budget;
#   4. runs the image's own entrypoint and command with `buildah run --isolation chroot` as the
#      image's user (sharing the host's network) and checks with the project's client: health
#      SERVING, a template registered, box_in_scene.png identified, the image's HEALTHCHECK
#      command passing, /metrics fetched, the stop on SIGTERM within the grace period;
#   5. two servers from the image on a real PostgreSQL share a template within 1 s.
# Prints the image size and the time of every step.
#   IAMRI_IMAGE_BUILD_JOBS  compile jobs in the build stage (2)
#   IAMRI_IMAGE_MAX_MB      size budget of the image (400)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
image=localhost/iamri:test
jobs="${IAMRI_IMAGE_BUILD_JOBS:-2}"
max_mb="${IAMRI_IMAGE_MAX_MB:-400}"
cache="${IAMRI_CACHE_DIR:-$root/.cache}/image"
photos="${IAMRI_CACHE_DIR:-$root/.cache}/opencv-doc/data"
cli="$root/build/ci/client/iamri"
pg_bin=/usr/lib/postgresql/15/bin
# Debian's, with python3-grpcio for the Python client (not a python3 of its own earlier on PATH).
python=/usr/bin/python3
if [ "$(id -u)" -ne 0 ]; then
  echo "test-image: needs root (buildah's chroot isolation, as on CI)" >&2
  exit 1
fi

work="$(mktemp -d /tmp/iamri-image-XXXXXX)"
containers=()
server_pids=()
pg_data=""
cleanup() {
  for pid in "${server_pids[@]}"; do kill -KILL "$pid" 2>/dev/null || true; done
  for c in "${containers[@]}"; do buildah rm "$c" >/dev/null 2>&1 || true; done
  if [ -n "$pg_data" ]; then
    runuser -u postgres -- "$pg_bin/pg_ctl" -D "$pg_data" -m immediate -w stop >/dev/null 2>&1 || true
  fi
  rm -rf "$work"
}
trap cleanup EXIT

timings=()
step() {
  local name="$1" start=$SECONDS
  shift
  echo "== test-image: $name"
  "$@"
  timings+=("$(printf '%-44s %5d s' "$name" $((SECONDS - start)))")
}
fail() {
  echo "test-image: FAILED: $*" >&2
  exit 1
}
passed=0
check() {  # check WHAT COMMAND...: COMMAND must succeed.
  local what="$1"
  shift
  if "$@"; then
    passed=$((passed + 1))
    echo "test-image: ok: $what"
  else
    fail "$what"
  fi
}

free_port() {
  "$python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}
port_free() {
  "$python" -c 'import socket, sys; s = socket.socket(); s.bind(("0.0.0.0", int(sys.argv[1])))' "$1" \
    2>/dev/null
}

install_tools() {
  bash scripts/install-deps.sh
  bash scripts/fetch-data.sh
  if [ ! -x "$cli" ]; then
    cmake --preset ci >/dev/null
    cmake --build --preset ci -j "$jobs" --target iamri
  fi
}

# debian:12 is Debian's minimal base (mmdebstrap --variant=minbase); debian:12-slim is the same
# without documentation, manual pages and translations, and a dpkg configuration that keeps them
# out of later installs (as Debian's slim images do).
slimify() {
  local rootfs="$1"
  cat > "$rootfs/etc/dpkg/dpkg.cfg.d/slim" <<'EOF'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/info/*
path-exclude /usr/share/locale/*
path-exclude /usr/share/lintian/*
EOF
  find "$rootfs/usr/share/doc" -mindepth 1 -not -name copyright -not -type d -delete
  find "$rootfs/usr/share/doc" -mindepth 1 -type d -empty -delete
  rm -rf "$rootfs"/usr/share/man/* "$rootfs"/usr/share/info/* "$rootfs"/usr/share/locale/* \
    "$rootfs"/usr/share/lintian/*
}
import_base() {  # import_base TARBALL NAME
  local c
  c="$(buildah from scratch)"
  buildah add --quiet "$c" "$1" / >/dev/null
  buildah config --cmd /bin/bash "$c"
  buildah commit --quiet --rm "$c" "$2" >/dev/null
}
base_images() {
  if buildah inspect --type image localhost/debian:12 >/dev/null 2>&1 &&
     buildah inspect --type image localhost/debian:12-slim >/dev/null 2>&1; then
    echo "test-image: localhost/debian:12 and localhost/debian:12-slim in buildah's store"
    return 0
  fi
  mkdir -p "$cache"
  if [ ! -f "$cache/debian-12.tar" ] || [ ! -f "$cache/debian-12-slim.tar" ]; then
    local rootfs="$work/rootfs"
    mmdebstrap --quiet --mode=root --variant=minbase bookworm "$rootfs"
    tar -C "$rootfs" -cf "$cache/debian-12.tar.part" .
    slimify "$rootfs"
    tar -C "$rootfs" -cf "$cache/debian-12-slim.tar.part" .
    rm -rf "$rootfs"
    mv "$cache/debian-12.tar.part" "$cache/debian-12.tar"
    mv "$cache/debian-12-slim.tar.part" "$cache/debian-12-slim.tar"
  fi
  # The Dockerfile's FROM names, found in the local store (localhost/) when builds never pull.
  local name
  for name in debian:12 debian:12-slim; do
    if ! buildah inspect --type image "localhost/$name" >/dev/null 2>&1; then
      import_base "$cache/${name/:/-}.tar" "localhost/$name"
    fi
  done
}

build_image() {
  git -C "$root" archive --format=tar HEAD | tar -x -C "$work/src"
  # The docker format: the OCI one has no HEALTHCHECK.
  buildah bud --isolation chroot --pull=never --layers --quiet --build-arg "BUILD_JOBS=$jobs" \
    --format docker -f deploy/Dockerfile -t "$image" "$work/src"
}

image_config() {  # image_config KEY...: a field of the image's configuration, a list one a line
  buildah inspect --type image "$image" | "$python" -c 'import json, sys
value = json.load(sys.stdin)["Docker"]["config"]
for key in sys.argv[1:]:
    value = (value or {}).get(key)
print("\n".join(value if isinstance(value, list) else [] if value is None else [str(value)]))' "$@"
}

check_contents() {
  local c
  c="$(buildah from --pull=never "$image")"
  containers+=("$c")
  local mount size_mb
  mount="$(buildah mount "$c")"
  size_mb=$(( $(du -sb "$mount" | cut -f1) / 1000000 ))
  buildah umount "$c" >/dev/null
  echo "test-image: image size $size_mb MB (budget $max_mb MB)"
  check "image size $size_mb MB <= $max_mb MB" test "$size_mb" -le "$max_mb"
  local user
  user="$(image_config User)"
  check "image user $user is not root" test "${user%%:*}" != 0 -a "${user%%:*}" != root
  check "no compiler in the image" \
    buildah run --isolation chroot "$c" -- sh -c \
      'for t in cc gcc g++ c++ clang; do ! command -v "$t" || exit 1; done'
  check "no -dev package in the image" \
    buildah run --isolation chroot "$c" -- sh -c '! dpkg-query -W -f "\${Package}\n" | grep -e "-dev\$"'
  check "every library of the binaries found" \
    buildah run --isolation chroot "$c" -- sh -c '! ldd /usr/local/bin/* | grep "not found"'
  check "data volume writable by the image's user" \
    buildah run --isolation chroot --user "$user" "$c" -- sh -c \
      'touch /var/lib/iamri/.probe && rm /var/lib/iamri/.probe'
}

start_server() {  # start_server NAME LOG EXTRA-ARG...: starts it in the background
  local name="$1" log="$2" c
  shift 2
  c="$(buildah from --pull=never --name "iamri-test-$name-$$" "$image")"
  containers+=("$c")
  local user
  user="$(image_config User)"
  mapfile -t words < <(image_config Entrypoint; image_config Cmd)
  buildah run --isolation chroot --user "$user" "$c" -- "${words[@]}" "$@" > "$log" 2>&1 &
  server_pids+=("$!")
}

wait_serving() {  # wait_serving ADDRESS PID
  for _ in $(seq 1 240); do
    if "$cli" health --server "$1" --deadline 1 >/dev/null 2>&1; then return 0; fi
    kill -0 "$2" 2>/dev/null || return 1
    sleep 0.5
  done
  return 1
}

# The server's pid inside the buildah run process tree (buildah forks it).
server_pid() {  # server_pid BUILDAH-PID
  local pid="$1"
  for _ in $(seq 1 20); do
    local found
    found="$(ps -e -o pid=,ppid=,comm= | awk -v root="$pid" '
      { parent[$1] = $2; name[$1] = $3 }
      END {
        for (p in name) {
          if (name[p] != "iamri-server") continue
          for (q = p; q in parent && q > 1; q = parent[q]) if (q == root) { print p; exit }
        }
      }')"
    if [ -n "$found" ]; then echo "$found"; return 0; fi
    sleep 0.2
  done
  return 1
}

stop_server() {  # stop_server BUILDAH-PID GRACE-SECONDS: SIGTERM, stopped within the grace period
  local pid server start
  pid="$1"
  server="$(server_pid "$pid")" || fail "no iamri-server process under buildah run $pid"
  start=$(date +%s%N)
  kill -TERM "$server"
  local waited=0
  while kill -0 "$server" 2>/dev/null; do
    sleep 0.1
    waited=$((waited + 1))
    [ "$waited" -le $(($2 * 10 + 50)) ] || break
  done
  local ms=$(( ($(date +%s%N) - start) / 1000000 ))
  wait "$pid" || true
  echo "test-image: iamri-server stopped $ms ms after SIGTERM (grace period $2 s)"
  check "stopped on SIGTERM within the grace period ($ms ms)" test "$ms" -le $(($2 * 1000))
}

# buildah run shares the host's network: the image's ports are used when they are free on this
# machine, free ones otherwise (added to the entrypoint's flags and put in the HEALTHCHECK's).
serve_and_check() {
  local port=50051 metrics=9464
  if ! port_free "$port" || ! port_free "$metrics"; then
    port="$(free_port)"
    metrics="$(free_port)"
    echo "test-image: the image's ports are taken here; the server listens on $port and $metrics"
  fi
  local extra=()
  [ "$port" = 50051 ] || extra=("--port=$port" "--metrics-port=$metrics")
  local log="$work/server.log"
  start_server one "$log" "${extra[@]}"
  local pid="${server_pids[-1]}" c="${containers[-1]}" address="127.0.0.1:$port"
  wait_serving "$address" "$pid" || { cat "$log" >&2; fail "health SERVING at $address"; }
  check "iamri health: SERVING" sh -c "'$cli' health --server $address | grep -qx '$address: SERVING'"
  # The image's own HEALTHCHECK command, run in the container as the image's user.
  local user
  user="$(image_config User)"
  mapfile -t health < <(image_config Healthcheck Test | sed "s/^127.0.0.1:50051\$/$address/")
  check "the image has a HEALTHCHECK command" test "${health[0]:-}" = CMD
  health=("${health[@]:1}")
  check "HEALTHCHECK ${health[*]}" buildah run --isolation chroot --user "$user" "$c" -- "${health[@]}"
  check "template box registered" \
    "$cli" template add box "$photos/box.png" --server "$address"
  "$cli" identify --server "$address" --json "$photos/box_in_scene.png" > "$work/identify.json" ||
    true
  check "box_in_scene.png identified as box" "$python" -c 'import json, sys
frame = json.loads(open(sys.argv[1]).readline())
assert frame["ok"] and [d["template_id"] for d in frame["detections"]] == ["box"], frame' \
    "$work/identify.json"
  curl -fsS "http://127.0.0.1:$metrics/metrics" > "$work/metrics.txt" ||
    fail "/metrics at 127.0.0.1:$metrics"
  check "/metrics from outside counts the identified frame" \
    grep -Eq '^iamri_frames_total\{.*\} [1-9]' "$work/metrics.txt"
  check "the server runs as the image's user" \
    sh -c "grep -Eq '^Uid:\s+${user%%:*}\s' /proc/$(server_pid "$pid")/status"
  stop_server "$pid" 10
}

start_postgres() {
  local dir
  dir="$(mktemp -d /tmp/iamri-pg-XXXXXX)"
  chown postgres: "$dir"
  pg_data="$dir/data"
  pg_port="$(free_port)"
  runuser -u postgres -- "$pg_bin/initdb" -D "$pg_data" -U iamri --auth=trust --no-sync \
    --no-instructions > "$work/initdb.log"
  runuser -u postgres -- "$pg_bin/pg_ctl" -D "$pg_data" -l "$dir/server.log" -w -t 60 \
    -o "-p $pg_port -c listen_addresses=127.0.0.1 -c unix_socket_directories='' -c fsync=off" \
    start > /dev/null
  runuser -u postgres -- "$pg_bin/createdb" -h 127.0.0.1 -p "$pg_port" -U iamri iamri
}

replicas_share() {
  start_postgres
  local store="postgresql://iamri@127.0.0.1:$pg_port/iamri" a b
  a="$(free_port)"
  b="$(free_port)"
  start_server a "$work/a.log" "--store=$store" "--port=$a" "--metrics-port=-1"
  local pid_a="${server_pids[-1]}"
  start_server b "$work/b.log" "--store=$store" "--port=$b" "--metrics-port=-1"
  local pid_b="${server_pids[-1]}"
  wait_serving "127.0.0.1:$a" "$pid_a" || { cat "$work/a.log" >&2; fail "replica A serving"; }
  wait_serving "127.0.0.1:$b" "$pid_b" || { cat "$work/b.log" >&2; fail "replica B serving"; }
  # The project's Python client, both connections made before the clock starts: the delay from
  # replica A's answer to replica B serving the template, not a process start.
  local ms
  ms="$(PYTHONPATH="$root/python" "$python" - "127.0.0.1:$a" "127.0.0.1:$b" "$photos/box.png" <<'EOF'
import sys
import time

from iamri_client import Client, IamriError

with Client(sys.argv[1]) as a, Client(sys.argv[2]) as b:
    a.list_templates()
    b.list_templates()
    a.register_template("box", sys.argv[3])
    start = time.monotonic()
    while time.monotonic() - start < 5:
        try:
            b.get_template("box")
            print(round((time.monotonic() - start) * 1000))
            break
        except IamriError:
            time.sleep(0.002)
    else:
        print(-1)
EOF
)"
  echo "test-image: replica B served the template $ms ms after replica A answered"
  check "template box registered through replica A, served by replica B within 1 s ($ms ms)" \
    test "$ms" -ge 0 -a "$ms" -le 1000
  "$cli" identify --server "127.0.0.1:$b" --json "$photos/box_in_scene.png" > "$work/b.json" ||
    true
  check "replica B identifies box_in_scene.png as box" "$python" -c 'import json, sys
frame = json.loads(open(sys.argv[1]).readline())
assert frame["ok"] and [d["template_id"] for d in frame["detections"]] == ["box"], frame' \
    "$work/b.json"
  stop_server "$pid_a" 10
  stop_server "$pid_b" 10
}

mkdir -p "$work/src"
step "install tools, photographs, host client" install_tools
step "base images debian:12, debian:12-slim" base_images
step "buildah bud (BUILD_JOBS=$jobs)" build_image
step "image contents" check_contents
step "serve from the image, checks from outside" serve_and_check
step "two replicas on PostgreSQL" replicas_share

echo "test-image: times"
printf '  %s\n' "${timings[@]}"
echo "test-image: $passed passed, 0 failed"
