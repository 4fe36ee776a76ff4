"""A fault-injecting HTTP proxy for tests and benchmarks, in front of a storage emulator.

``FaultProxy(upstream, Faults(...))`` listens on 127.0.0.1 and forwards every request to the
upstream server (the GCS emulator or moto), after an added latency, and on the way injects the
faults a cloud bucket shows now and then:

- ``error_fraction``: the request is answered 503 or 429 (alternately) without reaching the server;
- ``drop_fraction``: the server's answer is cut in the middle of its body and the connection
  closed (a dropped connection mid-response);
- ``stall_fraction``: the answer waits ``stall_s`` more (a slow response);
- ``always_fail``: any request whose path contains one of these strings is answered 503, every
  time (a fault that persists past the retries).

Which request gets which fault is drawn from a seeded generator, in arrival order. Bounded:
after ``max_requests`` requests it injects nothing more, and after ``max_seconds`` it stops
serving by itself; ``stop()`` (or leaving the ``with`` block) stops it earlier. The counts of
what it did are in ``counts``.
"""

from __future__ import annotations

import collections
import dataclasses
import http.client
import http.server
import random
import socket
import threading
import time
import urllib.parse

HOP_BY_HOP = {"connection", "keep-alive", "transfer-encoding", "proxy-connection", "upgrade"}


@dataclasses.dataclass
class Faults:
    """What the proxy injects (see the module's docstring)."""

    latency_s: float = 0.0
    error_fraction: float = 0.0
    drop_fraction: float = 0.0
    stall_fraction: float = 0.0
    stall_s: float = 1.0
    always_fail: tuple[str, ...] = ()
    seed: int = 0
    max_requests: int = 100_000
    max_seconds: float = 600.0


class FaultProxy:
    """The proxy: ``url`` to point a client at; a context manager that stops it on exit."""

    def __init__(self, upstream: str, faults: Faults | None = None):
        target = urllib.parse.urlsplit(upstream)
        self.upstream = (target.hostname or "127.0.0.1", target.port or 80)
        self.faults = faults or Faults()
        self.counts: collections.Counter = collections.Counter()
        self._rng = random.Random(self.faults.seed)
        self._lock = threading.Lock()
        self._server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self._server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._timer = threading.Timer(self.faults.max_seconds, self.stop)
        self._timer.daemon = True

    def start(self) -> FaultProxy:
        self._thread.start()
        self._timer.start()
        return self

    def stop(self) -> None:
        self._timer.cancel()
        self._server.shutdown()
        self._server.server_close()

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def choose(self, path: str) -> str:
        """The fault for the next request: "error", "drop", "stall", "fail" or "none"."""
        f = self.faults
        with self._lock:
            self.counts["requests"] += 1
            if any(s in path for s in f.always_fail):
                fault = "fail"
            elif self.counts["requests"] > f.max_requests:
                fault = "none"
            else:
                u = self._rng.random()
                edges = (f.error_fraction, f.drop_fraction, f.stall_fraction)
                fault = "none"
                for name, edge in zip(("error", "drop", "stall"), edges, strict=True):
                    if u < edge:
                        fault = name
                        break
                    u -= edge
            self.counts[fault] += 1
            return fault

    def _handler(self):
        proxy = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args):  # quiet
                pass

            def _body(self) -> bytes:
                if self.headers.get("Transfer-Encoding", "").lower() == "chunked":
                    out = bytearray()
                    while True:
                        size = int(self.rfile.readline().split(b";")[0].strip() or b"0", 16)
                        if size == 0:
                            while self.rfile.readline() not in (b"\r\n", b"\n", b""):
                                pass
                            return bytes(out)
                        out += self.rfile.read(size)
                        self.rfile.readline()
                return self.rfile.read(int(self.headers.get("Content-Length") or 0))

            def _forward(self):
                try:
                    self._serve()
                except (BrokenPipeError, ConnectionResetError):  # the client gave up on it
                    self.close_connection = True

            def _serve(self):
                body = self._body()
                fault = proxy.choose(self.path)
                if proxy.faults.latency_s:
                    time.sleep(proxy.faults.latency_s)
                if fault in ("error", "fail"):
                    code = 429 if fault == "error" and proxy.counts["error"] % 2 == 0 else 503
                    return self._answer(code, b"injected fault", {"Retry-After": "0"})
                if fault == "stall":
                    time.sleep(proxy.faults.stall_s)
                headers = {k: v for k, v in self.headers.items() if k.lower() not in HOP_BY_HOP}
                if body or self.command in ("PUT", "POST", "PATCH"):
                    headers["Content-Length"] = str(len(body))
                conn = http.client.HTTPConnection(*proxy.upstream, timeout=60)
                try:
                    conn.request(self.command, self.path, body=body, headers=headers)
                    resp = conn.getresponse()
                    data = resp.read()
                    out = [(k, v) for k, v in resp.getheaders() if k.lower() not in HOP_BY_HOP]
                finally:
                    conn.close()
                if fault == "drop" and len(data) >= 2 and self.command != "HEAD":
                    return self._cut(resp.status, out, data)
                return self._answer(resp.status, data, dict(out), head=self.command == "HEAD")

            def _answer(self, code, data, headers, head=False):
                self.send_response(code)
                for k, v in headers.items():
                    if k.lower() != "content-length":
                        self.send_header(k, v)
                self.send_header(
                    "Content-Length",
                    headers.get("Content-Length", str(len(data))) if head else str(len(data)),
                )
                self.end_headers()
                if not head:
                    self.wfile.write(data)

            def _cut(self, code, headers, data):
                self.send_response(code)
                for k, v in headers:
                    if k.lower() != "content-length":
                        self.send_header(k, v)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data[: len(data) // 2])
                self.wfile.flush()
                self.close_connection = True
                try:
                    self.connection.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

            do_GET = do_PUT = do_POST = do_DELETE = do_HEAD = do_PATCH = _forward

        return Handler
