"""Reliability runs against a real iamri-server process (issue 10, docs/reliability.md).

  sigkill  ROUNDS rounds of REGISTRATIONS registrations by WRITERS concurrent clients, each round
           on a fresh data folder: the server is killed with SIGKILL at a random moment, started
           again on the same folder, and every registration it had acknowledged must be there
           (templates lost must be 0); the unanswered ones are then retried (a retry of the same
           content must be OK) and the rest registered, until all REGISTRATIONS are held.
  probes   issue 10's probes that a client can send, against a fresh server: one line each with
           the answer (status, time, log lines and bytes the probe added).
  floods   issue 38's floods, each by 4 clients (processes of their own, over 127.0.0.1) for
           SECONDS beside a 5th, well-behaved client (over ::1: another peer address; the
           server listens on ::) identifying one frame after another over TLS with a reader's
           token: its p50 / p99 unloaded and under each flood (no token, a new TLS handshake per
           call, junk frames, malformed protobuf, a 4K PNG cut short by one byte, unknown
           template ids), the server's part of its latency (queue, decode, identification),
           the ratio to the unloaded p99 (same run), the flood's calls, the CPU the server got
           and its RSS after. --server-cpus / --client-cpus keep the server and the clients on
           CPUs of their own, --flood-nice lowers the flood clients' priority, so that what the
           server does under a flood is seen apart from the CPU the flood clients take.
  burst    BURST concurrent Identify calls with raw 3840 x 2160 gray frames (8.3 MB) over
           CONNECTIONS connections, against one registered template of noise: the answers by
           code, the server's RSS idle, its peak, SETTLE seconds after the burst, and 10 s
           after the client closed its connections.
  soak     CLIENTS `iamri load` streams for SECONDS while a churn client registers, replaces
           and deletes templates; reports calls, errors by code, p50 / p99 and the server's RSS
           at the start and the end.

usage: /usr/bin/python3 bench/reliability.py sigkill --server BUILD/server/iamri-server
           [--rounds 5] [--registrations 1000] [--writers 4] [--seed 1]
       /usr/bin/python3 bench/reliability.py probes --server BUILD/server/iamri-server
           --data .cache/opencv-doc/data
       /usr/bin/python3 bench/reliability.py floods --server BUILD/server/iamri-server
           --data .cache/opencv-doc/data [--seconds 8] [--only NAME] [--server-flag=--FLAG=V]
           [--server-cpus 0 --client-cpus 1 [--flood-nice 19]]
       /usr/bin/python3 bench/reliability.py burst --server BUILD/server/iamri-server
           [--burst 400] [--connections 8] [--settle 60] [--server-flag=--FLAG=VALUE ...]
       /usr/bin/python3 bench/reliability.py soak --server BUILD/server/iamri-server
           --cli BUILD/client/iamri --data .cache/opencv-doc/data [--clients 8] [--seconds 600]
Debian's python3-grpcio, python3-protobuf and python3-numpy (scripts/install-deps.sh).
"""
import argparse
import collections
import json
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "python"))

import grpc  # noqa: E402
import numpy  # noqa: E402

from iamri_client import Client, IamriError  # noqa: E402


class ServerProcess:
    """iamri-server on a free loopback port; its log goes to `log_path`."""

    def __init__(self, binary, data_dir, log_path, workers=2, metrics_port=-1, extra=(),
                 cpus=None):
        self.log_path = log_path
        self.log = open(log_path, "a", buffering=1)
        self.proc = subprocess.Popen(
            [binary, "--port=0", f"--metrics-port={metrics_port}", f"--workers={workers}",
             "--data-dir=" + data_dir, *extra], stderr=subprocess.PIPE, text=True,
            errors="replace", preexec_fn=on_cpus(cpus))
        self.port = None
        for line in self.proc.stderr:
            self.log.write(line)
            match = re.search(r"listening on \S+:(\d+) \(.*?metrics on \S+ port (-?\d+)", line)
            if match:
                self.port, self.metrics_port = int(match.group(1)), int(match.group(2))
                break
        if self.port is None:
            raise RuntimeError(f"iamri-server did not start (log {log_path})")
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self):
        for line in self.proc.stderr:
            self.log.write(line)

    def rss_kib(self):
        with open(f"/proc/{self.proc.pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
        return 0

    def peak_rss_kib(self):
        with open(f"/proc/{self.proc.pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
        return 0

    def kill(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()

    def stop(self):
        self.proc.terminate()
        self.proc.wait(timeout=60)


def on_cpus(cpus, niceness=0):
    """A preexec_fn that keeps the child on the CPUs `cpus` (None: any) at `niceness`."""
    def apply():
        if cpus is not None:
            os.sched_setaffinity(0, cpus)
        if niceness:
            os.nice(niceness)
    return apply if cpus is not None or niceness else None


def cpu_list(text):
    return {int(c) for c in text.split(",")} if text else None


def texture(rng, size=96, block=8):
    """A random block texture, gray, size x size: plenty of features, distinct per seed."""
    cells = rng.integers(0, 256, (size // block, size // block), dtype=numpy.uint8)
    return numpy.kron(cells, numpy.ones((block, block), dtype=numpy.uint8))


def sigkill_round(args, round_index, tmp):
    rng = random.Random(args.seed * 1000 + round_index)
    data_dir = os.path.join(tmp, f"round{round_index}")
    log_path = os.path.join(tmp, f"round{round_index}.log")
    ids = [f"r{round_index}-{i:04d}" for i in range(args.registrations)]
    images = {i: texture(numpy.random.default_rng(round_index * 100003 + n))
              for n, i in enumerate(ids)}
    kill_after = rng.randint(args.registrations // 10, args.registrations * 9 // 10)
    acked, unanswered, errors = set(), set(), collections.Counter()
    lock = threading.Lock()
    server = ServerProcess(args.server, data_dir, log_path)
    killed = threading.Event()

    def write(my_ids, target):
        with Client(target, timeout=30.0) as client:
            for template_id in my_ids:
                if killed.is_set():
                    with lock:
                        unanswered.add(template_id)
                    continue
                try:
                    client.register_template(template_id, images[template_id])
                    with lock:
                        acked.add(template_id)
                        if len(acked) == kill_after and not killed.is_set():
                            server.kill()
                            killed.set()
                except IamriError as e:
                    with lock:
                        unanswered.add(template_id)
                        errors[e.code.name] += 1

    target = f"127.0.0.1:{server.port}"
    writers = [threading.Thread(target=write, args=(ids[w::args.writers], target))
               for w in range(args.writers)]
    for t in writers:
        t.start()
    for t in writers:
        t.join()
    if not killed.is_set():
        server.kill()
    server = ServerProcess(args.server, data_dir, log_path)
    with Client(f"127.0.0.1:{server.port}") as client:
        held = {t.id for t in client.list_templates()}
        lost = sorted(acked - held)
        in_doubt_stored = len(unanswered & held)
        retry_errors = collections.Counter()
        for template_id in sorted(unanswered):
            try:
                client.register_template(template_id, images[template_id])
            except IamriError as e:
                retry_errors[e.code.name] += 1
        final = len(client.list_templates())
    server.stop()
    print(f"round {round_index + 1}: killed after {kill_after} acknowledged registrations; "
          f"{len(acked)} acknowledged, {len(unanswered)} unanswered "
          f"({in_doubt_stored} of them stored), errors before the kill {dict(errors)}; "
          f"after the restart {len(held)} held, lost {len(lost)}; retries failed "
          f"{dict(retry_errors)}; finally {final} of {args.registrations} held", flush=True)
    return len(lost) == 0 and not retry_errors and final == args.registrations


def run_sigkill(args):
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        start = time.time()
        for r in range(args.rounds):
            ok = sigkill_round(args, r, tmp) and ok
        print(f"sigkill: {args.rounds} rounds in {time.time() - start:.0f} s: "
              f"{'every acknowledged template kept' if ok else 'FAILED'}")
    return 0 if ok else 1


def churn(target, stop, counts, seconds_per_change=0.5):
    """Registers, replaces and deletes templates c0..c9 in turn until `stop` is set."""
    rng = numpy.random.default_rng(7)
    with Client(target, timeout=30.0) as client:
        step = 0
        while not stop.is_set():
            template_id = f"churn-{step % 10}"
            kind = ("register", "overwrite", "delete")[(step // 10) % 3]
            try:
                if kind == "delete":
                    client.delete_template(template_id)
                else:
                    client.register_template(template_id, texture(rng),
                                             overwrite=(kind == "overwrite"))
                counts[kind + " OK"] += 1
            except IamriError as e:
                counts[f"{kind} {e.code.name}"] += 1
            step += 1
            stop.wait(seconds_per_change)


def run_soak(args):
    with tempfile.TemporaryDirectory() as tmp:
        server = ServerProcess(args.server, os.path.join(tmp, "data"), os.path.join(tmp, "log"),
                               workers=args.workers)
        target = f"127.0.0.1:{server.port}"
        with Client(target) as client:
            with open(os.path.join(args.data, "box.png"), "rb") as f:
                client.register_template("box", f.read())
        rss_start = server.rss_kib()
        stop, counts = threading.Event(), collections.Counter()
        churner = threading.Thread(target=churn, args=(target, stop, counts))
        churner.start()
        load = subprocess.run(
            [args.cli, "load", "--server", target, "--clients", str(args.clients), "--fps",
             str(args.fps), "--duration", str(args.seconds), "--json",
             os.path.join(args.data, "box_in_scene.png")],
            capture_output=True, text=True)
        stop.set()
        churner.join()
        rss_end = server.rss_kib()
        alive = server.proc.poll() is None
        server.stop()
        print(load.stderr, end="")
        print(json.dumps({"load": json.loads(load.stdout) if load.stdout.strip() else None,
                          "load_exit": load.returncode, "churn": dict(counts),
                          "rss_start_kib": rss_start, "rss_end_kib": rss_end,
                          "server_alive_at_end": alive}, indent=1))
    return 0 if alive else 1


def log_growth(server, action):
    """Runs `action`; returns (its result, log lines and bytes it added)."""
    time.sleep(0.2)
    before = os.path.getsize(server.log_path)
    lines_before = open(server.log_path, "rb").read().count(b"\n")
    result = action()
    time.sleep(0.5)
    data = open(server.log_path, "rb").read()
    return result, data.count(b"\n") - lines_before, len(data) - before


def call_code(fn):
    start = time.time()
    try:
        fn()
        code, message = "OK", ""
    except grpc.RpcError as e:
        code, message = e.code().name, e.details() or ""
    except IamriError as e:
        code, message = e.code.name, e.message
    return f"{code} after {time.time() - start:.2f} s" + (f": {message[:90]!r}" if message else "")


def png_of_zeros(width, height):
    """A gray PNG of zeros, compressed with zlib (a decompression bomb's shape)."""
    import struct
    import zlib

    def chunk(kind, body):
        return (struct.pack(">I", len(body)) + kind + body +
                struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF))
    raw = zlib.compress(bytes(width + 1) * height, 9)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", raw) + chunk(b"IEND", b""))


def png_of_gray(pixels):
    """A gray PNG of `pixels` (rows of bytes), zlib level 1."""
    import struct
    import zlib

    def chunk(kind, body):
        return (struct.pack(">I", len(body)) + kind + body +
                struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF))
    height, width = pixels.shape
    rows = numpy.hstack([numpy.zeros((height, 1), numpy.uint8), pixels]).tobytes()
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows, 1)) + chunk(b"IEND", b""))


def run_probes(args):
    from iamri.v1 import frame_pb2
    from iamri.v1 import identification_service_pb2 as ident_pb2
    from iamri.v1 import identification_service_pb2_grpc as ident_grpc
    from iamri.v1 import template_service_pb2 as tmpl_pb2
    from iamri.v1 import template_service_pb2_grpc as tmpl_grpc
    import socket
    import urllib.request

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        server = ServerProcess(args.server, os.path.join(tmp, "data"), os.path.join(tmp, "log"),
                               metrics_port=0)
        target = f"127.0.0.1:{server.port}"
        channel = grpc.insecure_channel(target, options=[("grpc.max_send_message_length", -1)])
        templates = tmpl_grpc.TemplateServiceStub(channel)
        ident = ident_grpc.IdentificationServiceStub(channel)
        box = open(os.path.join(args.data, "box.png"), "rb").read()
        scene = open(os.path.join(args.data, "box_in_scene.png"), "rb").read()
        templates.RegisterTemplate(tmpl_pb2.RegisterTemplateRequest(
            id="box", image=frame_pb2.Image(encoded=box)), timeout=60)

        def identify(frame_bytes, ids=(), timeout=30):
            return ident.Identify(ident_pb2.IdentifyRequest(
                frame=frame_pb2.Image(encoded=frame_bytes),
                options=ident_pb2.IdentifyOptions(template_ids=list(ids))), timeout=timeout)

        def probe(name, fn):
            answer, lines, nbytes = log_growth(server, lambda: call_code(fn))
            rows.append((name, f"{answer}; log +{lines} line(s), +{nbytes} bytes"))

        probe("Identify, the same template id 2000 times, 2 s deadline",
              lambda: identify(scene, ["box"] * 2000, timeout=2))
        probe("Identify right after it, 10 s deadline", lambda: identify(scene, timeout=10))
        probe("GetTemplate with a 15 MiB id",
              lambda: templates.GetTemplate(tmpl_pb2.GetTemplateRequest(id="x" * (15 << 20)),
                                            timeout=30))
        probe("Identify with 200 000 unknown ids",
              lambda: identify(scene, [f"unknown-{i}" for i in range(200000)], timeout=30))
        forged = "x\n2026-12-16T00:00:00Z ERROR forged line \x1b[31m"
        probe("GetTemplate with an id holding a newline, a fake log line and an ANSI escape",
              lambda: templates.GetTemplate(tmpl_pb2.GetTemplateRequest(id=forged), timeout=10))
        log = open(server.log_path, "rb").read()
        rows.append(("  ... does the forged line start a log line?",
                     "yes" if b"\n2026-12-16T00:00:00Z ERROR forged" in log else "no"))
        malformed = channel.unary_unary("/iamri.v1.IdentificationService/Identify",
                                        request_serializer=lambda b: b,
                                        response_deserializer=lambda b: b)
        probe("a malformed protobuf on the wire (Identify)",
              lambda: malformed(b"\x0a\xff\xff\xff\xff\x0f", timeout=10))
        probe("a display name holding a NUL byte",
              lambda: templates.RegisterTemplate(tmpl_pb2.RegisterTemplateRequest(
                  id="nul", display_name="a\0b", image=frame_pb2.Image(encoded=box)), timeout=60))
        probe("physical size 1e308 mm",
              lambda: templates.RegisterTemplate(tmpl_pb2.RegisterTemplateRequest(
                  id="huge", image=frame_pb2.Image(encoded=box),
                  physical_size=frame_pb2.PhysicalSize(width_mm=1e308, height_mm=1e308)),
                  timeout=60))
        outline = [frame_pb2.Point(x=100 + 50 * numpy.cos(a), y=100 + 50 * numpy.sin(a))
                   for a in numpy.linspace(0, 2 * numpy.pi, 32000, endpoint=False)]
        probe("a template with a convex outline of 32 000 points",
              lambda: templates.RegisterTemplate(tmpl_pb2.RegisterTemplateRequest(
                  id="outline", image=frame_pb2.Image(encoded=box), outline=outline), timeout=60))
        bomb = png_of_zeros(6324, 6324)
        probe(f"a {len(bomb) // 1024} KB PNG of 6324 x 6324 zeros", lambda: identify(bomb))
        jpeg = open(os.path.join(args.data, "baboon.jpg"), "rb").read()
        probe("a JPEG (baboon.jpg) truncated to half its bytes", lambda: identify(jpeg[:len(jpeg) // 2]))
        for ms in (1, 3, 5):
            probe(f"RegisterTemplate with a {ms} ms deadline",
                  lambda ms=ms: templates.RegisterTemplate(tmpl_pb2.RegisterTemplateRequest(
                      id=f"deadline-{ms}", image=frame_pb2.Image(encoded=scene)),
                      timeout=ms / 1000))
            probe("  ... the same registration again",
                  lambda ms=ms: templates.RegisterTemplate(tmpl_pb2.RegisterTemplateRequest(
                      id=f"deadline-{ms}", image=frame_pb2.Image(encoded=scene)), timeout=60))
        # The metrics endpoint: a client that connects and sends nothing, then a normal GET.
        idle = socket.create_connection(("127.0.0.1", server.metrics_port))
        start = time.time()
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{server.metrics_port}/metrics",
                                   timeout=5).read()
            answer = f"answered in {time.time() - start:.2f} s"
        except Exception as e:  # noqa: BLE001 - any failure is the probe's answer
            answer = f"no answer ({e})"
        idle.close()
        rows.append(("metrics GET while another client holds a connection idle",
                     f"{answer}; endpoint on 127.0.0.1 port {server.metrics_port}, gRPC on "
                     f"{target}"))
        channel.close()
        server.stop()
        empty_dir = os.path.join(tmp, "empty")
        os.makedirs(empty_dir)
        open(os.path.join(empty_dir, "templates.sqlite3"), "wb").close()
        start = subprocess.run([args.server, "--port=0", "--metrics-port=-1",
                                "--data-dir=" + empty_dir], capture_output=True, text=True,
                               timeout=60)
        rows.append(("a zero-length store file",
                     f"exit {start.returncode}: {start.stderr.strip().splitlines()[-1][:150]!r}"))
    for name, answer in rows:
        print(f"| {name} | {answer} |")
    return 0


def percentile(values, q):
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float("nan")


def make_certificates(tmp):
    """A CA and a server certificate for 127.0.0.1, by openssl; returns (ca, cert, key)."""
    def run(*command):
        subprocess.run(command, cwd=tmp, check=True, capture_output=True)
    run("openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
        "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", "/CN=ca")
    run("openssl", "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
        "-keyout", "server.key", "-out", "server.csr", "-subj", "/CN=server")
    with open(os.path.join(tmp, "server.ext"), "w") as f:
        f.write("subjectAltName=IP:127.0.0.1,IP:::1\n")
    run("openssl", "x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-days", "2", "-extfile", "server.ext", "-out", "server.pem")
    return [os.path.join(tmp, n) for n in ("ca.pem", "server.pem", "server.key")]


# The floods of issue 38: name, whether the flood clients send the reader's token (None: a new
# channel, so a new TLS handshake, per call), what they send (built once by run_floods) and the
# calls' timeout in seconds.
FLOODS = [
    ("no token", False, "good", 10),
    ("new TLS handshake per call", None, "handshake", 10),
    ("junk frames (100 KB of noise)", True, "junk", 10),
    ("malformed protobuf", True, "malformed", 10),
    ("4K PNG cut short by one byte", True, "truncated_png", 30),
    ("unknown template ids", True, "unknown", 10),
]


def tls_channel(target, roots, token=None):
    creds = grpc.ssl_channel_credentials(roots)
    if token is not None:
        creds = grpc.composite_channel_credentials(creds, grpc.access_token_call_credentials(token))
    return grpc.secure_channel(target, creds, options=[
        ("grpc.use_local_subchannel_pool", 1), ("grpc.max_send_message_length", -1)])


def run_flood_client(args):
    """One flood client (a process of its own, as another machine's client would be): calls
    Identify with the request of --request for --seconds, one call after another, and prints how
    many calls it made."""
    roots = open(args.ca, "rb").read()
    request = open(args.request, "rb").read()
    token = args.token or None
    channel = None if args.channel_per_call else tls_channel(args.target, roots, token)
    calls = 0
    stop = time.monotonic() + args.seconds
    while time.monotonic() < stop:
        ch = channel or tls_channel(args.target, roots, token)
        try:
            ch.unary_unary("/iamri.v1.IdentificationService/Identify")(request,
                                                                      timeout=args.timeout)
        except grpc.RpcError:
            pass
        if channel is None:
            ch.close()
        calls += 1
    print(calls)
    return 0


def run_floods(args):
    import hashlib
    from iamri.v1 import frame_pb2
    from iamri.v1 import identification_service_pb2 as ident_pb2
    from iamri.v1 import template_service_pb2 as tmpl_pb2

    token = "reader-token-of-the-floods"
    with tempfile.TemporaryDirectory() as tmp:
        ca, cert, key = make_certificates(tmp)
        tokens = os.path.join(tmp, "tokens")
        with open(tokens, "w") as f:
            f.write("admin %s bench\n" % hashlib.sha256(token.encode()).hexdigest())
        os.chmod(tokens, 0o600)
        # On :: (IPv4 too): the good client comes over ::1, the floods over 127.0.0.1, two peer
        # addresses as two machines would be.
        server = ServerProcess(args.server, os.path.join(tmp, "data"), os.path.join(tmp, "log"),
                               workers=args.workers, cpus=cpu_list(args.server_cpus),
                               extra=["--listen=::", "--tls-cert=" + cert, "--tls-key=" + key,
                                      "--auth-tokens=" + tokens, *args.server_flag])
        roots = open(ca, "rb").read()
        if args.client_cpus:
            os.sched_setaffinity(0, cpu_list(args.client_cpus))

        def identify_bytes(image, ids=()):
            return ident_pb2.IdentifyRequest(
                frame=image, options=ident_pb2.IdentifyOptions(template_ids=list(ids))
            ).SerializeToString()

        box = open(os.path.join(args.data, "box.png"), "rb").read()
        scene = open(os.path.join(args.data, "box_in_scene.png"), "rb").read()
        good_channel = tls_channel(f"[::1]:{server.port}", roots, token)
        good_channel.unary_unary("/iamri.v1.TemplateService/RegisterTemplate")(
            tmpl_pb2.RegisterTemplateRequest(
                id="box", image=frame_pb2.Image(encoded=box)).SerializeToString(), timeout=60)
        rng = numpy.random.default_rng(1)
        png = png_of_gray(rng.integers(0, 256, (2160, 3840), dtype=numpy.uint8))
        requests = {
            "good": identify_bytes(frame_pb2.Image(encoded=scene)),
            "handshake": identify_bytes(frame_pb2.Image(encoded=b"x")),
            "junk": identify_bytes(frame_pb2.Image(encoded=rng.bytes(100_000))),
            "malformed": b"\x0a\xff\xff\xff\xff\x0f",
            "truncated_png": identify_bytes(frame_pb2.Image(encoded=png[:-1])),
            "unknown": identify_bytes(frame_pb2.Image(encoded=scene),
                                      [f"unknown-{i}" for i in range(100)]),
        }
        for name, request in requests.items():
            with open(os.path.join(tmp, name + ".request"), "wb") as f:
                f.write(request)

        def good_client(seconds):
            """Latencies (ms) of the good client's calls, and the server's part of each (queue,
            decode and identification, from the answer's timings)."""
            call = good_channel.unary_unary("/iamri.v1.IdentificationService/Identify")
            latencies, served = [], []
            stop = time.monotonic() + seconds
            while time.monotonic() < stop:
                start = time.monotonic()
                answer = ident_pb2.IdentifyResponse.FromString(call(requests["good"], timeout=60))
                latencies.append((time.monotonic() - start) * 1000)
                t = answer.timings
                served.append(t.queue_ms + t.decode_ms + t.total_ms)
            return latencies, served

        def server_cpu_seconds():
            with open(f"/proc/{server.proc.pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

        def row(name, latencies, served, base99, calls, cpu):
            p99 = percentile(latencies, 0.99)
            print(f"| {name} | {percentile(latencies, 0.5):.0f} / {p99:.0f} |"
                  f" {percentile(served, 0.5):.0f} / {percentile(served, 0.99):.0f} |"
                  f" {p99 / base99:.1f} | {calls} | {cpu / args.seconds:.2f} |"
                  f" {server.rss_kib() / 1024:.0f} |")

        print(f"| flood (4 clients) | good client p50 / p99 ms | its server part p50 / p99 ms |"
              f" p99 / unloaded p99 | flood calls | server CPU cores |"
              f" server RSS after MB |")
        print("|---|---|---|---|---|---|---|")
        cpu = server_cpu_seconds()
        unloaded, served = good_client(args.seconds)
        base99 = percentile(unloaded, 0.99)
        row("none", unloaded, served, base99, 0, server_cpu_seconds() - cpu)
        for name, with_token, request, timeout in FLOODS:
            if args.only and args.only not in name:
                continue
            flooders = [subprocess.Popen(
                [sys.executable, os.path.abspath(__file__), "flood-client",
                 "--target", f"127.0.0.1:{server.port}", "--ca", ca,
                 "--token", token if with_token is not False else "",
                 *(["--channel-per-call"] if with_token is None else []),
                 "--request", os.path.join(tmp, request + ".request"),
                 "--seconds", str(args.seconds + 1.5), "--timeout", str(timeout)],
                stdout=subprocess.PIPE, text=True,
                preexec_fn=on_cpus(cpu_list(args.client_cpus), args.flood_nice))
                for _ in range(4)]
            time.sleep(1.0)  # the clients started and connected
            cpu = server_cpu_seconds()
            loaded, served = good_client(args.seconds)
            cpu = server_cpu_seconds() - cpu
            calls = sum(int(f.communicate(timeout=120)[0] or 0) for f in flooders)
            row(name, loaded, served, base99, calls, cpu)
        server.stop()
    return 0


def run_burst(args):
    from iamri.v1 import frame_pb2
    from iamri.v1 import identification_service_pb2 as ident_pb2
    from concurrent.futures import ThreadPoolExecutor

    with tempfile.TemporaryDirectory() as tmp:
        server = ServerProcess(args.server, os.path.join(tmp, "data"), os.path.join(tmp, "log"),
                               workers=args.workers, extra=args.server_flag)
        # Connections of their own (a connection carries at most --max-concurrent-streams calls).
        channels = [grpc.insecure_channel(f"127.0.0.1:{server.port}", options=[
            ("grpc.max_send_message_length", -1), ("grpc.use_local_subchannel_pool", 1)])
            for _ in range(args.connections)]
        pixels = numpy.random.default_rng(1).integers(0, 256, 3840 * 2160, dtype=numpy.uint8)
        request = ident_pb2.IdentifyRequest(frame=frame_pb2.Image(raw=frame_pb2.RawImage(
            width=3840, height=2160, format=frame_pb2.PIXEL_FORMAT_GRAY8,
            data=pixels.tobytes()))).SerializeToString()
        # A template, so that each frame is identified (with none, a frame is only decoded).
        from iamri.v1 import template_service_pb2 as tmpl_pb2
        texture = numpy.random.default_rng(2).integers(0, 256, 200 * 200, dtype=numpy.uint8)
        channels[0].unary_unary("/iamri.v1.TemplateService/RegisterTemplate")(
            tmpl_pb2.RegisterTemplateRequest(id="noise", image=frame_pb2.Image(
                raw=frame_pb2.RawImage(width=200, height=200, format=frame_pb2.PIXEL_FORMAT_GRAY8,
                                       data=texture.tobytes()))).SerializeToString(), timeout=60)
        calls = [c.unary_unary("/iamri.v1.IdentificationService/Identify") for c in channels]
        time.sleep(2)
        idle = server.rss_kib()
        codes = collections.Counter()

        def one(i):
            try:
                calls[i % len(calls)](request, timeout=120)
                return "OK"
            except grpc.RpcError as e:
                return e.code().name
        with ThreadPoolExecutor(max_workers=args.burst) as pool:
            for code in pool.map(one, range(args.burst)):
                codes[code] += 1
        peak = server.peak_rss_kib()
        after_burst = server.rss_kib()
        time.sleep(args.settle)
        settled = server.rss_kib()
        # Then the client leaves: gRPC gives back its connections' buffers.
        for c in channels:
            c.close()
        time.sleep(10)
        gone = server.rss_kib()
        print(f"burst of {args.burst} raw 3840 x 2160 frames (8.3 MB each) over {args.connections} "
              f"connections, {args.workers} workers: "
              f"answers {dict(codes)}; RSS idle {idle / 1024:.0f} MB, peak {peak / 1024:.0f} MB, "
              f"right after {after_burst / 1024:.0f} MB, {args.settle:.0f} s later "
              f"{settled / 1024:.0f} MB (the client has not closed its connections), 10 s after "
              f"it closed them "
              f"{gone / 1024:.0f} MB")
        server.stop()
    return 0


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    kill = sub.add_parser("sigkill")
    kill.add_argument("--server", required=True)
    kill.add_argument("--rounds", type=int, default=5)
    kill.add_argument("--registrations", type=int, default=1000)
    kill.add_argument("--writers", type=int, default=4)
    kill.add_argument("--seed", type=int, default=1)
    probes = sub.add_parser("probes")
    probes.add_argument("--server", required=True)
    probes.add_argument("--data", required=True)
    soak = sub.add_parser("soak")
    soak.add_argument("--server", required=True)
    soak.add_argument("--cli", required=True)
    soak.add_argument("--data", required=True)
    soak.add_argument("--clients", type=int, default=8)
    soak.add_argument("--fps", type=float, default=5.0)
    soak.add_argument("--seconds", type=float, default=600.0)
    soak.add_argument("--workers", type=int, default=2)
    floods = sub.add_parser("floods")
    floods.add_argument("--server", required=True)
    floods.add_argument("--data", required=True)
    floods.add_argument("--seconds", type=float, default=8.0)
    floods.add_argument("--workers", type=int, default=2)
    floods.add_argument("--only", help="only the floods whose name holds this")
    floods.add_argument("--server-cpus", help="the CPUs the server runs on, e.g. 0 (default any)")
    floods.add_argument("--client-cpus",
                        help="the CPUs the good client and the flood clients run on, e.g. 1")
    floods.add_argument("--flood-nice", type=int, default=0,
                        help="the flood clients' niceness (e.g. 19: they take what the good "
                             "client leaves of the client CPUs)")
    floods.add_argument("--server-flag", action="append", default=[],
                        help="a flag for the server (repeatable), e.g. --server-flag=--workers=2")
    flood_client = sub.add_parser("flood-client")
    flood_client.add_argument("--target", required=True)
    flood_client.add_argument("--ca", required=True)
    flood_client.add_argument("--token", default="")
    flood_client.add_argument("--channel-per-call", action="store_true")
    flood_client.add_argument("--request", required=True)
    flood_client.add_argument("--seconds", type=float, required=True)
    flood_client.add_argument("--timeout", type=float, required=True)
    burst = sub.add_parser("burst")
    burst.add_argument("--server", required=True)
    burst.add_argument("--burst", type=int, default=400)
    burst.add_argument("--settle", type=float, default=60.0)
    burst.add_argument("--workers", type=int, default=2)
    burst.add_argument("--connections", type=int, default=8)
    burst.add_argument("--server-flag", action="append", default=[],
                       help="a flag for the server (repeatable)")
    args = parser.parse_args()
    return {"sigkill": run_sigkill, "probes": run_probes, "soak": run_soak,
            "floods": run_floods, "flood-client": run_flood_client,
            "burst": run_burst}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
