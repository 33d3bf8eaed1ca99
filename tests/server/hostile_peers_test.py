#!/usr/bin/env python3
"""Hostile peers against real iamri-server processes (issue 38; docs/reliability.md):

- descriptor exhaustion: under `prlimit --nofile=1024`, 1 100 idle TCP connections from one
  address, then from eleven, never take the server to its descriptor limit; a client of another
  address is served during the first, and every client within a second after the attacker
  leaves (gRPC 1.51 alone never accepted again);
- clients without a token: the log stays bounded (a rate limit per peer and reason, with the
  count of lines left out), and the metrics count every rejected call;
- the metrics endpoint answers a scrape while 50 idle connections are open to it;
- a connection without a call for --max-connection-idle is closed (its buffers given back), and
  its client's next call is served on a new one;
- --reflection=false serves no reflection; tokens over plaintext on a non-loopback address are
  warned about;
- what libraries write to stderr (gRPC at debug verbosity here) is in the log's format;
- SIGTERM with open IdentifyStreams (one idle, one with a 4K frame sent just before): both end
  at once UNAVAILABLE (not when the grace period is over), the frame answered first, the process
  gone soon after, each stream logged with the code its client saw; a stream that ends on its
  deadline is logged DEADLINE_EXCEEDED, one its client cancels CANCELLED;
- fair shares: a client address with 20 heavy Identify calls at once holds more than its
  --max-jobs-per-peer only while as many places of the work queue are left (the rest
  RESOURCE_EXHAUSTED at once), so a client of another address (::1 beside 127.0.0.1, the server
  on ::) is admitted and served meanwhile (before: "work queue full").

Each check prints its figure. Run by ctest (tests/server/CMakeLists.txt)."""
import argparse
import collections
import json
import os
import re
import resource
import socket
import shutil
import signal
import sys
import tempfile
import threading
import time
import urllib.request

import grpc

from server_process import ServerProcess

HEALTH = "/grpc.health.v1.Health/Check"
SERVING = b"\x08\x01"  # HealthCheckResponse{status: SERVING}
LIST_TEMPLATES = "/iamri.v1.TemplateService/ListTemplates"
REFLECTION = "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo"
# grpc.reflection.v1alpha.ServerReflectionRequest{list_services: ""}
LIST_SERVICES = b"\x3a\x00"
_METRICS_PORT = re.compile(r"metrics on \S+ port (\d+)")


def raw(channel, method):
    return channel.unary_unary(method, request_serializer=None, response_deserializer=None)


def channel_to(address):
    # Its own connection: Python's gRPC shares subchannels between channels unless told not to.
    return grpc.insecure_channel(address, options=[("grpc.use_local_subchannel_pool", 1)])


def served(address, timeout=1.0):
    """True when a new connection to `address` gets SERVING within `timeout` seconds."""
    channel = channel_to(address)
    try:
        return raw(channel, HEALTH)(b"", timeout=timeout, wait_for_ready=True) == SERVING
    except grpc.RpcError:
        return False
    finally:
        channel.close()


def open_descriptors(pid):
    return len(os.listdir("/proc/%d/fd" % pid))


def idle_connections(port, count, sources):
    """`count` TCP connections to 127.0.0.1:port, bound in turn to the addresses `sources`;
    each is opened and left silent. Connections the server closes at once are kept too."""
    held = []
    for i in range(count):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.bind((sources[i % len(sources)], 0))
        s.settimeout(5)
        try:
            s.connect(("127.0.0.1", port))
        except OSError:
            s.close()
            continue
        held.append(s)
    return held


def metrics_port(server):
    for line in server.log_lines():
        match = _METRICS_PORT.search(line)
        if match:
            return int(match.group(1))
    raise AssertionError("no metrics port in the log")


def scrape(port, timeout=10):
    with urllib.request.urlopen("http://127.0.0.1:%d/metrics" % port, timeout=timeout) as r:
        return r.read().decode()


def metric(text, name, labels=""):
    pattern = re.compile(r"^%s%s (\S+)$" % (re.escape(name), re.escape(labels)), re.M)
    found = pattern.search(text)
    return float(found.group(1)) if found else 0.0


def settle(port, reason, refused, seconds=20):
    """The metrics once the server has refused `refused` connections for `reason` (it takes
    the waiting connections off the kernel's queue one by one), or after `seconds`."""
    give_up = time.monotonic() + seconds
    while True:
        text = scrape(port)
        done = metric(text, "iamri_connections_refused_total", '{reason="%s"}' % reason)
        if done >= refused or time.monotonic() > give_up:
            return text
        time.sleep(0.1)


def check_descriptor_exhaustion(binary):
    nofile = 1024
    with ServerProcess(binary, ["--metrics-port=0"], nofile=nofile) as server:
        assert served(server.address), "not served before the attack"
        most = 0
        # 1 100 idle connections from one address: the per-peer limit holds them; another
        # address is served meanwhile.
        port = metrics_port(server)
        held = idle_connections(server.port, 1100, ["127.0.0.2"])
        settle(port, "per_peer", 1100 - 192)
        most = max(most, open_descriptors(server.pid))
        during = served(server.address, timeout=2.0)
        for s in held:
            s.close()
        # Then from eleven addresses: the total limit holds them.
        held = idle_connections(server.port, 1100, ["127.0.0.%d" % i for i in range(2, 13)])
        text = settle(port, "total", 1100 - 768)
        most = max(most, open_descriptors(server.pid))
        print("attacker holds %d connections (server side: %d open)"
              % (len(held), metric(text, "iamri_connections_open")))
        for s in held:
            s.close()
        left = time.monotonic()
        recovered = None
        while time.monotonic() - left < 10:
            if served(server.address, timeout=1.0):
                recovered = time.monotonic() - left
                break
        print("descriptor exhaustion (nofile %d, 1 100 idle connections from 1 then 11 "
              "addresses): most descriptors open %d; another address served during the first: "
              "%s; served again %s after the attacker left; refused per peer %d, total %d"
              % (nofile, most, during,
                 "never (10 s)" if recovered is None else "%.0f ms" % (recovered * 1000),
                 metric(text, "iamri_connections_refused_total", '{reason="per_peer"}'),
                 metric(text, "iamri_connections_refused_total", '{reason="total"}')))
        assert most < nofile, most
        assert during, "a client of another address was not served during the attack"
        assert recovered is not None and recovered < 1.0, recovered
        assert metric(text, "iamri_connections_refused_total", '{reason="per_peer"}') > 0
        assert metric(text, "iamri_connections_refused_total", '{reason="total"}') > 0


def check_rejections_bounded(binary, data):
    tokens = os.path.join(data, "hostile-tokens")
    with open(tokens, "w") as f:
        f.write("admin " + "ab" * 32 + "\n")
    os.chmod(tokens, 0o600)
    clients, seconds = 4, 3.0
    with ServerProcess(binary, ["--metrics-port=0", "--auth-tokens=" + tokens]) as server:
        before = len(server.log_lines())
        calls = [0] * clients
        stop = time.monotonic() + seconds

        def flood(i):
            channel = channel_to(server.address)
            call = raw(channel, LIST_TEMPLATES)
            while time.monotonic() < stop:
                try:
                    call(b"", timeout=5)
                except grpc.RpcError as error:
                    assert error.code() == grpc.StatusCode.UNAUTHENTICATED, error
                calls[i] += 1
            channel.close()

        threads = [threading.Thread(target=flood, args=(i,)) for i in range(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        time.sleep(0.5)
        lines = server.log_lines()[before:]
        text = scrape(metrics_port(server))
        counted = metric(text, "iamri_rpc_calls_total",
                         '{method="ListTemplates",code="UNAUTHENTICATED"}')
        suppressed = metric(text, "iamri_log_lines_suppressed_total")
        print("%d clients without a token, %.0f s: %d calls, %d log lines (%d bytes), %d left out "
              "and counted; metrics count %d rejected calls"
              % (clients, seconds, sum(calls), len(lines), sum(len(l) for l in lines), suppressed,
                 counted))
        assert counted == sum(calls), (counted, sum(calls))
        # At most 50 lines a second in all (LogRateLimiter), over the flood's seconds.
        assert len(lines) <= 50 * (seconds + 2), len(lines)
        assert any("suppressed=" in l for l in lines), lines[:5]
        assert suppressed + len(lines) >= sum(calls) - clients, (suppressed, len(lines))


def check_metrics_with_idle_connections(binary):
    with ServerProcess(binary, ["--metrics-port=0"]) as server:
        port = metrics_port(server)
        held = idle_connections(port, 50, ["127.0.0.1"])
        time.sleep(0.3)
        start = time.monotonic()
        try:
            text = scrape(port, timeout=4)
        except OSError as error:
            text, ms = "", None
            print("metrics scrape with 50 idle connections open: failed (%s)" % error)
        else:
            ms = (time.monotonic() - start) * 1000
            print("metrics scrape with 50 idle connections open: %.0f ms" % ms)
        for s in held:
            s.close()
        assert "iamri_connections_open" in text
        # A scrape that waits for idle connections to time out takes seconds.
        assert ms is not None and ms < 2000, ms


def check_idle_connections_closed(binary):
    """--max-connection-idle: a connection without a call for that long is closed by the server
    (an HTTP/2 GOAWAY; gRPC keeps buffers per connection until then), and its client's next call
    connects again and is served."""
    with ServerProcess(binary, ["--metrics-port=0", "--max-connection-idle=1s"]) as server:
        port = metrics_port(server)
        channel = channel_to(server.address)
        health = raw(channel, HEALTH)
        assert health(b"", timeout=5, wait_for_ready=True) == SERVING
        held = metric(scrape(port), "iamri_connections_open")
        start = time.monotonic()
        left = held
        while left > 0 and time.monotonic() < start + 10:
            time.sleep(0.1)
            left = metric(scrape(port), "iamri_connections_open")
        closed_after = time.monotonic() - start
        again = health(b"", timeout=5, wait_for_ready=True)
        channel.close()
    print("--max-connection-idle=1s: %d connection(s) open after a call, %d left %.1f s later; "
          "the next call on the same channel: %s" % (held, left, closed_after,
                                                     "SERVING" if again == SERVING else again))
    assert held >= 1, held
    assert left == 0, "the idle connection was not closed within 10 s"
    assert again == SERVING


def check_reflection_and_plaintext_tokens(binary, data):
    request = iter([LIST_SERVICES])
    with ServerProcess(binary, []) as server:
        channel = channel_to(server.address)
        answers = list(channel.stream_stream(REFLECTION)(request, timeout=5))
        assert answers, "reflection served nothing"
        channel.close()
    with ServerProcess(binary, ["--reflection=false"]) as server:
        channel = channel_to(server.address)
        try:
            list(channel.stream_stream(REFLECTION)(iter([LIST_SERVICES]), timeout=5))
            raise AssertionError("reflection answered with --reflection=false")
        except grpc.RpcError as error:
            assert error.code() == grpc.StatusCode.UNIMPLEMENTED, error
        channel.close()
    tokens = os.path.join(data, "plaintext-tokens")
    with open(tokens, "w") as f:
        f.write("admin " + "cd" * 32 + "\n")
    os.chmod(tokens, 0o600)
    with ServerProcess(binary, ["--listen=0.0.0.0", "--auth-tokens=" + tokens]) as server:
        assert any("role tokens over plaintext" in l for l in server.log_lines())
    print("--reflection=false: UNIMPLEMENTED; tokens over plaintext on 0.0.0.0: warned")


_LOG_LINE = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z (DEBUG|INFO|WARNING|ERROR) ")


def check_library_output_in_log_format(binary):
    """gRPC told to log verbosely writes to stderr itself: every line must still be the log's."""
    env = dict(os.environ, GRPC_VERBOSITY="debug", GRPC_TRACE="server_channel")
    with ServerProcess(binary, [], env=env) as server:
        assert served(server.address)
        time.sleep(0.5)
        lines = [l.rstrip("\n") for l in server.log_lines()]
    foreign = [l for l in lines if not _LOG_LINE.match(l)]
    library = [l for l in lines if "library output" in l]
    print("gRPC at debug verbosity: %d stderr lines, %d of them library output in the log "
          "format, %d outside it" % (len(lines), len(library), len(foreign)))
    assert library, "gRPC wrote nothing (GRPC_VERBOSITY=debug)"
    assert not foreign, foreign[:5]


IDENTIFY_STREAM = "/iamri.v1.IdentificationService/IdentifyStream"


class OpenStream:
    """An IdentifyStream whose requests are sent when given (send) and whose answers are
    collected on a thread; `ended` is set with `code` and `request_id` once the call is over."""

    def __init__(self, channel, timeout=60):
        self._requests = []
        self._more = threading.Condition()
        self._closed = False
        self.answers = []
        self.code = self.details = self.request_id = None
        self.ended = threading.Event()
        self.ended_at = None
        self._call = channel.stream_stream(IDENTIFY_STREAM)(self._iterate(), timeout=timeout)
        threading.Thread(target=self._read, daemon=True).start()

    def send(self, request):
        with self._more:
            self._requests.append(request)
            self._more.notify()

    def close(self):
        with self._more:
            self._closed = True
            self._more.notify()

    def cancel(self):
        self._call.cancel()

    def _iterate(self):
        while True:
            with self._more:
                while not self._requests and not self._closed:
                    self._more.wait()
                if not self._requests:
                    return
                request = self._requests.pop(0)
            yield request

    def _read(self):
        try:
            for answer in self._call:
                self.answers.append(answer)
            self.code = grpc.StatusCode.OK
        except grpc.RpcError as error:
            self.code, self.details = error.code(), error.details()
        self.ended_at = time.monotonic()
        ids = [v for k, v in (self._call.trailing_metadata() or ()) if k == "x-request-id"]
        self.request_id = ids[0] if ids else None
        self.close()
        self.ended.set()


def logged_code(server, request_id):
    """The code of the call log line (--log-format=json) of `request_id`; waits up to 10 s."""
    for _ in range(100):
        for line in server.log_lines():
            if line.startswith("{") and request_id in line:
                fields = json.loads(line)
                if fields.get("message") == "rpc" and fields.get("request_id") == request_id:
                    return fields["code"]
        time.sleep(0.1)
    return None


def check_streams_at_shutdown(binary, stubs):
    sys.path.insert(0, stubs)
    from iamri.v1 import frame_pb2, identification_service_pb2 as ident_pb2
    width, height = 3840, 2160
    frame = frame_pb2.Image(raw=frame_pb2.RawImage(
        width=width, height=height, format=frame_pb2.PIXEL_FORMAT_GRAY8,
        data=os.urandom(width * height)))
    grace = 10.0
    server = ServerProcess(binary, ["--log-format=json", "--grace-period=%gs" % grace])
    try:
        idle = OpenStream(channel_to(server.address))
        busy = OpenStream(channel_to(server.address))
        time.sleep(0.5)
        busy.send(ident_pb2.IdentifyStreamRequest(frame_id=1, frame=frame).SerializeToString())
        time.sleep(0.5)  # read, and being identified (or answered already)
        signalled = time.monotonic()
        os.kill(server.pid, signal.SIGTERM)
        idle.ended.wait(grace + 5)
        busy.ended.wait(grace + 5)
        status = server._process.wait(timeout=grace + 30)
        exited = time.monotonic() - signalled
    finally:
        status = server.stop()
    ended = [(s.ended_at - signalled) * 1000 if s.ended_at else None for s in (idle, busy)]
    codes = [logged_code(server, s.request_id) if s.request_id else None for s in (idle, busy)]
    print("SIGTERM with 2 open streams (grace %.0f s): ended after %s ms, %s (%r); the busy one "
          "answered %d frame(s) first; logged %s; exit status %d after %.0f ms"
          % (grace, ", ".join("never" if e is None else "%.0f" % e for e in ended),
             "/".join(str(s.code) for s in (idle, busy)), idle.details, len(busy.answers),
             "/".join(str(c) for c in codes), status, exited * 1000))
    for stream, code, ms in zip((idle, busy), codes, ended):
        assert stream.code == grpc.StatusCode.UNAVAILABLE, (stream.code, stream.details)
        assert "shutting down" in stream.details, stream.details
        assert code == "UNAVAILABLE", code
        # Before, the streams were cut when the grace period was over.
        assert ms is not None and ms < grace * 1000 / 2, ms
    assert len(busy.answers) == 1, len(busy.answers)
    assert status == 0, status
    assert exited < grace / 2, exited

    with ServerProcess(binary, ["--log-format=json"]) as server:
        # Neither call gets metadata back (nothing was sent on them): their lines are found by
        # method, one call at a time.
        expired = OpenStream(channel_to(server.address), timeout=0.3)
        expired.ended.wait(10)
        expired_code = stream_codes(server, 1)
        cancelled = OpenStream(channel_to(server.address))
        time.sleep(0.5)
        cancelled.cancel()
        cancelled.ended.wait(10)
        cancelled_code = stream_codes(server, 2)[1:]
    print("stream with a 300 ms deadline: client %s, logged %s; a stream its client cancels "
          "after 500 ms (deadline 60 s): client %s, logged %s"
          % (expired.code, expired_code, cancelled.code, cancelled_code))
    assert expired.code == grpc.StatusCode.DEADLINE_EXCEEDED, expired.code
    assert expired_code == ["DEADLINE_EXCEEDED"], expired_code
    assert cancelled.code == grpc.StatusCode.CANCELLED, cancelled.code
    assert cancelled_code == ["CANCELLED"], cancelled_code


def stream_codes(server, count):
    """The codes of the IdentifyStream log lines, once there are `count` (up to 10 s)."""
    for _ in range(100):
        lines = [json.loads(l) for l in server.log_lines() if l.startswith("{")]
        codes = [l["code"] for l in lines
                 if l.get("message") == "rpc" and l.get("method") == "IdentifyStream"]
        if len(codes) >= count:
            return codes
        time.sleep(0.1)
    return codes


def tiled_png(width, height, tile=64):
    """A gray PNG of one tile of noise repeated: a 4K frame with features everywhere that zlib
    packs into about 180 KB, so that many such calls arrive within milliseconds, long before one
    of them can be decoded and identified."""
    import struct
    import zlib
    block = os.urandom(tile * tile)
    rows = b"".join(b"\x00" + block[(y % tile) * tile:(y % tile + 1) * tile] * (width // tile)
                    for y in range(height))

    def chunk(kind, body):
        return (struct.pack(">I", len(body)) + kind + body
                + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF))
    return (b"\x89PNG\r\n\x1a\n"
            + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows, 9)) + chunk(b"IEND", b""))


def check_fair_shares(binary, stubs):
    sys.path.insert(0, stubs)
    from iamri.v1 import frame_pb2, identification_service_pb2 as ident_pb2
    from iamri.v1 import template_service_pb2 as tmpl_pb2

    def raw(width, height):
        return frame_pb2.Image(raw=frame_pb2.RawImage(
            width=width, height=height, format=frame_pb2.PIXEL_FORMAT_GRAY8,
            data=os.urandom(width * height)))

    # 1 worker and a queue of 8: 9 places, of which the flood's address may hold 9 - 2 = 7. The
    # 20 calls are small on the wire and all arrive before the worker can have finished 13 of
    # them on any machine, so refusals naming the share are certain.
    flags = ["--listen=::", "--workers=1", "--queue-depth=8", "--max-jobs-per-peer=2"]
    with ServerProcess(binary, flags) as server:
        other = grpc.insecure_channel("[::1]:%d" % server.port)
        register = other.unary_unary("/iamri.v1.TemplateService/RegisterTemplate")
        register(tmpl_pb2.RegisterTemplateRequest(id="noise", image=raw(200, 200))
                 .SerializeToString(), timeout=30)
        heavy = ident_pb2.IdentifyRequest(
            frame=frame_pb2.Image(encoded=tiled_png(3840, 2160))).SerializeToString()
        flooder = grpc.insecure_channel("127.0.0.1:%d" % server.port)
        grpc.channel_ready_future(flooder).result(timeout=10)
        identify = flooder.unary_unary("/iamri.v1.IdentificationService/Identify")
        floods = [identify.future(heavy, timeout=120) for _ in range(20)]
        time.sleep(0.2)  # the flood's calls are in
        start = time.monotonic()
        code, details = grpc.StatusCode.OK, ""
        try:
            other.unary_unary("/iamri.v1.IdentificationService/Identify")(
                ident_pb2.IdentifyRequest(frame=raw(640, 480)).SerializeToString(), timeout=120)
        except grpc.RpcError as error:
            code, details = error.code(), error.details()
        ms = (time.monotonic() - start) * 1000
        codes = collections.Counter()
        refusals = collections.Counter()
        for future in floods:
            try:
                future.result()
                codes["OK"] += 1
            except grpc.RpcError as error:
                codes[error.code().name] += 1
                if error.code() == grpc.StatusCode.RESOURCE_EXHAUSTED:
                    refusals[error.details()] += 1
        other.close()
        flooder.close()
    print("20 Identify calls with 4K frames at once from 127.0.0.1 (1 worker, queue depth 8, a "
          "share of 2 jobs per peer): %s (%s); meanwhile a call from ::1: %s after %.0f ms %s"
          % (dict(codes), dict(refusals), code.name, ms, details))
    assert code == grpc.StatusCode.OK, (code, details)
    assert any("--max-jobs-per-peer" in r for r in refusals), refusals
    # The share keeps the flood's address below the pool's places: the queue is never full.
    assert not any("work queue full" in r for r in refusals), refusals


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--server", required=True)
    parser.add_argument("--stubs")
    parser.add_argument("--data")
    parser.add_argument("--only", help="run only the checks whose name holds this")
    args = parser.parse_args()
    # The attacker's own descriptors.
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    work = tempfile.mkdtemp(prefix="iamri-hostile-")
    checks = [
        ("descriptor_exhaustion", lambda: check_descriptor_exhaustion(args.server)),
        ("rejections_bounded", lambda: check_rejections_bounded(args.server, work)),
        ("metrics_idle", lambda: check_metrics_with_idle_connections(args.server)),
        ("idle_connections", lambda: check_idle_connections_closed(args.server)),
        ("reflection_plaintext", lambda: check_reflection_and_plaintext_tokens(args.server, work)),
        ("library_output", lambda: check_library_output_in_log_format(args.server)),
        ("streams_at_shutdown", lambda: check_streams_at_shutdown(args.server, args.stubs)),
        ("fair_shares", lambda: check_fair_shares(args.server, args.stubs)),
    ]
    failed = 0
    for name, check in checks:
        if args.only and args.only not in name:
            continue
        try:
            check()
            print("PASS", name)
        except (AssertionError, RuntimeError, grpc.RpcError, OSError) as error:
            failed += 1
            print("FAIL", name, error)
    shutil.rmtree(work, ignore_errors=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
