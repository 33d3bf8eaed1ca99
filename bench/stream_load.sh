#!/usr/bin/env bash
# Streams under load (issue 12's target): `iamri load --clients 4 --fps 30` through a real
# iamri-server (2 workers) on loopback, over the tracking bench's ordered 180-frame sequence
# (iamri_bench_tracking --write_sequence) with its two templates registered at their physical
# size: the PNG frames with the whole frames deferred (load's default) and inline, their JPEG
# copies (quality 95) deferred, all with the streams' frames spread over each period (load's
# default), and the PNG frames deferred with every stream sending at the same instants
# (--aligned); then one stream with no tracking, every frame identified whole (issue 9's
# one-stream target), with each frame split over the idle worker (the server's default) and
# with --nosplit-frames. Writes OUT/stream_load_<name>.json (deferred, inline, deferred_jpg,
# deferred_aligned, untracked_one, untracked_one_unsplit): the load command's JSON summary plus
# the server's CPU seconds and whether frames were split.
#
# usage: bench/stream_load.sh BUILD_DIR SEQUENCE_DIR OUT_DIR   (IAMRI_LOAD_SECONDS, default 20)
set -euo pipefail
build="$1"
sequence="$2"
out="$3"
seconds="${IAMRI_LOAD_SECONDS:-20}"
# The server's background threads run at SCHED_IDLE (server/identification/worker_pool.cc), below its workers
# even when this script runs niced; the client then runs niced too, beside a normal-priority
# load on the machine, which the latency shows.
if [[ "$(nice)" -ne 0 ]]; then
  echo "stream_load: note: running at nice $(nice) (server and client)" >&2
fi

# name:full-frames mode (untracked: no tracking, every frame identified whole):frame files
# (the PNG frames, and their JPEG copies as a camera sends):streams:extra load flag:extra
# server flag.
for run in deferred:deferred:png:4:: inline:inline:png:4:: deferred_jpg:deferred:jpg:4:: \
  deferred_aligned:deferred:png:4:--aligned: untracked_one:untracked:png:1:: \
  untracked_one_unsplit:untracked:png:1::--nosplit-frames; do
  IFS=: read -r name mode ext clients extra server_extra <<<"$run"
  if [[ "$mode" == untracked ]]; then
    frames_flags=(--no-tracking)
  else
    frames_flags=(--full-frames "$mode")
  fi
  data="$(mktemp -d)"
  log="$out/stream_load_$name.log"
  "$build/server/iamri-server" --port=0 --metrics-port=-1 --workers=2 --data-dir="$data" \
    ${server_extra:+"$server_extra"} >"$log" 2>&1 &
  pid=$!
  port=""
  for _ in $(seq 1 100); do
    port="$(sed -n 's/.*listening on 127\.0\.0\.1:\([0-9]*\) .*/\1/p' "$log" | head -1)"
    [[ -n "$port" ]] && break
    kill -0 "$pid" 2>/dev/null || { cat "$log" >&2; exit 1; }
    sleep 0.1
  done
  [[ -n "$port" ]] || { echo "stream_load: the server did not start" >&2; cat "$log" >&2; exit 1; }
  export IAMRI_SERVER="127.0.0.1:$port"
  for t in box starry_night; do
    "$build/client/iamri" template add "$t" "$sequence/$t.png" --size-mm 425 270 >/dev/null
  done
  status=0
  "$build/client/iamri" load --clients "$clients" --fps 30 --duration "$seconds" "${frames_flags[@]}" \
    ${extra:+"$extra"} --json "$sequence"/frame_*."$ext" >"$out/stream_load_$name.summary" || status=$?
  # The server's CPU seconds (user + system) from /proc, before it stops.
  read -r utime stime < <(awk '{print $14, $15}' "/proc/$pid/stat")
  cpu_s="$(awk -v u="$utime" -v s="$stime" -v hz="$(getconf CLK_TCK)" \
    'BEGIN {printf "%.1f", (u + s) / hz}')"
  kill "$pid"
  wait "$pid" || true
  rm -rf "$data"
  if [[ $status -ne 0 ]]; then
    echo "stream_load: iamri load ($name) failed" >&2
    cat "$out/stream_load_$name.summary" >&2
    exit 1
  fi
  /usr/bin/python3 - "$out/stream_load_$name.summary" "$out/stream_load_$name.json" \
    "$mode" "$cpu_s" "$ext" "${server_extra:-}" <<'PY'
import json, sys
summary = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
summary["full_frames"] = sys.argv[3]
summary["server_cpu_s"] = float(sys.argv[4])
summary["frame_format"] = sys.argv[5]
summary["split_frames"] = sys.argv[6] != "--nosplit-frames"
json.dump(summary, open(sys.argv[2], "w"), indent=1)
PY
  echo "stream_load ($name): $(cat "$out/stream_load_$name.json" | tr -d '\n' | cut -c1-300)"
done
