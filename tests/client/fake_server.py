"""Real ZeroMQ sockets standing in for a server whose misbehaviour a test chooses (dropped
or stale replies), so the client's retry logic is exercised over a real transport."""
from __future__ import annotations

import threading
from collections.abc import Callable

import msgpack
import zmq

from cw_client.shared.protocol import reply_ok

# (request, index) -> the reply map to send, or None for "leave this request unanswered".
Handler = Callable[[dict, int], "dict | None"]


def echo(request: dict, index: int) -> dict:
    """An ok reply echoing the op and body, so a test can see what arrived."""
    return reply_ok(request["id"], {"op": request["op"], "body": request.get("body", {})})


class FakeServer:
    """A socket bound on a random loopback port, served by a thread.

    With kind REP (which must answer before it can receive again), a request the handler
    leaves unanswered is answered only after `drop_s` seconds with `{dropped: true}`, by
    then to a REQ socket the client has closed, so ZeroMQ discards it: the request was
    dropped as far as the client can tell.
    With kind ROUTER nothing is ever answered; `requests` counts every arrival."""

    def __init__(self, handler: Handler = echo, *, kind: int = zmq.REP, drop_s: float = 0.0) -> None:
        self.handler = handler
        self.drop_s = drop_s
        self.requests: list[dict] = []
        self._stop = threading.Event()
        self._socket = zmq.Context.instance().socket(kind)
        self._socket.setsockopt(zmq.LINGER, 0)
        if kind == zmq.ROUTER:  # as the real server: a client reconnecting with its routing id takes it over
            self._socket.setsockopt(zmq.ROUTER_HANDOVER, 1)
        port = self._socket.bind_to_random_port("tcp://127.0.0.1")
        self.address = f"tcp://127.0.0.1:{port}"
        self._kind = kind
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self) -> None:
        while not self._stop.is_set():
            if not self._socket.poll(20):
                continue
            frames = self._socket.recv_multipart()
            request = msgpack.unpackb(frames[-1])
            self.requests.append(request)
            if self._kind != zmq.REP:
                continue
            reply = self.handler(request, len(self.requests) - 1)
            if reply is None:
                self._stop.wait(self.drop_s)
                reply = reply_ok(request["id"], {"dropped": True})
            self._socket.send(msgpack.packb(reply, use_bin_type=True))

    def __enter__(self) -> FakeServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self._socket.close()


def scripted(answers: dict[str, Callable[[dict], dict]]) -> Handler:
    """A handler answering each op with ANSWERS[op](body) as an ok reply (for client-side
    logic over a server state a test wants, e.g. a failed job); `ping` (the `cw` probe)
    is answered unless scripted."""
    answers = {"ping": lambda body: {"time": 0.0}, **answers}

    def handle(request: dict, index: int) -> dict:
        return reply_ok(request["id"], answers[request["op"]](request.get("body", {})))

    return handle
