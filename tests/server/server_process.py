"""A real iamri-server process for the Python tests (tests/server, python/tests).

    with ServerProcess(binary, ["--log-format=json"]) as server:
        channel = grpc.insecure_channel(server.address)
        ...
        server.log_lines()

The server takes a free port itself (--port=0) and reports it in its "listening on" line, which
it writes once it serves: the constructor returns after that line. Its data is in a fresh
temporary folder. Leaving the `with` block stops it with SIGTERM, requires exit status 0 (unless
the block raised) and, if the block raised, prints the server's log to stderr.
"""
import re
import resource
import subprocess
import sys
import tempfile
import threading

_LISTENING = re.compile(r"listening on (?:127\.0\.0\.1|0\.0\.0\.0|\[::\]):(\d+)")


class ServerProcess:
    """iamri-server with --port=0 --metrics-port=-1 --workers=2 --data-dir=<temporary folder>,
    then `flags` (a later flag overrides an earlier one). `nofile`: its file descriptor limit
    (soft and hard, as `prlimit --nofile=N` sets it); None: this process's. `env`: its
    environment (None: this process's)."""

    def __init__(self, binary, flags=(), nofile=None, env=None):
        self._data = tempfile.TemporaryDirectory()
        self._lines = []
        self._lock = threading.Lock()
        self._process = subprocess.Popen(
            [binary, "--port=0", "--metrics-port=-1", "--workers=2",
             "--data-dir=" + self._data.name, *flags],
            stderr=subprocess.PIPE, text=True, errors="replace", env=env,
            preexec_fn=None if nofile is None else
            (lambda: resource.setrlimit(resource.RLIMIT_NOFILE, (nofile, nofile))))
        self.pid = self._process.pid
        self.port = None
        for line in self._process.stderr:
            self._add(line)
            match = _LISTENING.search(line)
            if match:
                self.port = int(match.group(1))
                break
        if self.port is None:
            self._process.wait(timeout=30)
            self._data.cleanup()
            raise RuntimeError("iamri-server did not start (exit status %s):\n%s" %
                               (self._process.returncode, "".join(self._lines)))
        self.address = "127.0.0.1:%d" % self.port
        # Keep reading its log so that it never blocks on a full pipe.
        self._reader = threading.Thread(target=self._read_rest, daemon=True)
        self._reader.start()

    def log_lines(self):
        """The lines the server has written to stderr so far."""
        with self._lock:
            return list(self._lines)

    def stop(self):
        """Stops it with SIGTERM; returns its exit status once its whole log is read."""
        self._process.terminate()  # nothing if it has already exited
        status = self._process.wait(timeout=60)
        self._reader.join(timeout=30)
        self._data.cleanup()
        return status

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, traceback):
        status = self.stop()
        if exc_type is not None:
            sys.stderr.write("iamri-server log (exit status %d):\n%s" %
                             (status, "".join(self.log_lines())))
            return False
        assert status == 0, "the server did not stop cleanly on SIGTERM (exit status %d)" % status
        return False

    def _read_rest(self):
        for line in self._process.stderr:
            self._add(line)

    def _add(self, line):
        with self._lock:
            self._lines.append(line)
