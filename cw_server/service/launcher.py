"""Start and stop a real `cw-server serve` process: used by the demo, the tests and the benchmarks.

The server runs as a subprocess on a free loopback port with its own state folder; its
output goes to state_dir/server.log. Readiness is a `ping` over a fresh REQ socket, built
with the wire codec (`cw_client.shared.protocol`), without the client's retries; for a server run
with `--auth`, `curve` gives the keys that ping uses.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import zmq

from cw_client.shared.protocol import pack, request, unpack


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProcess:
    """Starts the server as a subprocess and stops it with SIGTERM (graceful shutdown).

    stdout/stderr go to state_dir/server.log; `log()` reads it."""

    def __init__(self, state_dir: Path, *extra: str, port: int | None = None, curve: tuple | None = None) -> None:
        self.state_dir = Path(state_dir)
        self.port = port or free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.extra = extra
        self.curve = curve  # (server public key, (client public, client secret))
        self.process: subprocess.Popen | None = None

    def start(self, timeout_s: float = 60.0) -> ServerProcess:
        self.state_dir.mkdir(parents=True, exist_ok=True)
        out = open(self.state_dir / "server.log", "ab")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "cw_server.cli.main", "serve", "--bind", self.address,
             "--state-dir", str(self.state_dir), *self.extra],
            stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        out.close()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log()}")
            if self.ping():
                return self
            time.sleep(0.2)
        raise RuntimeError(f"server did not answer within {timeout_s} s:\n{self.log()}")

    def ping(self, timeout_ms: int = 500) -> bool:
        """True when one `ping` on a fresh REQ socket gets an ok reply within TIMEOUT_MS."""
        context: zmq.Context = zmq.Context.instance()
        sock = context.socket(zmq.REQ)
        sock.setsockopt(zmq.LINGER, 0)
        if self.curve is not None:  # a CURVE client's socket options (zmq's own), set before connect
            sock.curve_serverkey = self.curve[0]
            sock.curve_publickey, sock.curve_secretkey = self.curve[1]
        sock.connect(self.address)
        try:
            sock.send(pack(request("ping", request_id=f"live-{os.getpid()}-{time.monotonic_ns()}")))
            if sock.poll(timeout_ms):
                return unpack(sock.recv()).get("ok") is True
            return False
        finally:
            sock.close()

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def log(self) -> str:
        path = self.state_dir / "server.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def stop(self, timeout_s: float = 30.0) -> int:
        """SIGTERM, wait; returns the exit status (SIGKILL if it hangs, then -9)."""
        if self.process is None or self.process.poll() is not None:
            return self.process.returncode if self.process else 0
        self.process.send_signal(signal.SIGTERM)
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            return -9

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
