"""Under CURVE a routing id is the client's choice, so bob can present alice's: her replies
must still reach only her (cw_server/service/outbox.py, server.py), over real sockets."""
from __future__ import annotations

import os

import pytest
import zmq
import zmq.auth

from cw_client.keys import make_curve_client
from cw_client.shared.protocol import pack, request, unpack
from tests.live_server import LiveServer
from tests.service.wire import OFFSET, OPEN_TIMEOUT_MS, TASK, new_id

pytestmark = pytest.mark.timeout(300)

TRIALS = 25
QUIET_MS = 300


@pytest.fixture(scope="module")
def server(keys, tmp_path_factory):
    with LiveServer(tmp_path_factory.mktemp("state"), "--auth", str(keys["auth"]), "--spare-workers", "0",
                    curve=(keys["server"], keys["alice"])) as live:
        yield live


class Dealer:
    """A DEALER socket of `user` with the given routing id; every reply it ever reads is kept."""

    def __init__(self, server, keys, user: str, routing_id: bytes) -> None:
        self.socket: zmq.Socket = zmq.Context.instance().socket(zmq.DEALER)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.ROUTING_ID, routing_id)
        make_curve_client(self.socket, keys["server"], keys[user])
        self.socket.connect(server.address)
        self.replies: list[dict] = []

    def send(self, op: str, body: dict | None = None, *, request_id: str, session: str | None = None) -> None:
        self.socket.send_multipart([b"", pack(request(op, body, request_id=request_id, session=session))])

    def read(self, timeout_ms: int) -> None:
        """Keep every reply that comes within timeout_ms (whatever its framing)."""
        while self.socket.poll(timeout_ms):
            self.replies.append(unpack(self.socket.recv_multipart()[-1]))
            timeout_ms = QUIET_MS

    def wait_for(self, request_id: str, timeout_ms: int = 30_000) -> dict:
        while not any(reply.get("id") == request_id for reply in self.replies):
            assert self.socket.poll(timeout_ms), f"no reply to {request_id} within {timeout_ms} ms"
            self.replies.append(unpack(self.socket.recv_multipart()[-1]))
        return next(reply for reply in self.replies if reply.get("id") == request_id)

    def ids(self) -> set:
        return {reply.get("id") for reply in self.replies}

    def close(self) -> None:
        self.socket.close()


def test_bob_with_alices_routing_id_never_gets_her_replies(server, keys):
    for _ in range(TRIALS):
        routing_id = b"cw-" + os.urandom(12)
        alice = Dealer(server, keys, "alice", routing_id)
        bob = None
        try:
            first = new_id("alice")
            alice.send("ping", request_id=first)
            assert alice.wait_for(first)["ok"]  # her connection holds the routing id
            bob = Dealer(server, keys, "bob", routing_id)  # then bob presents it (connected with her,
            bob.send("ping", request_id=new_id("bob"))   # either may hold it: see protocol.md)
            mine = [new_id("alice") for _ in range(3)]
            for request_id in mine:
                alice.send("ping", request_id=request_id)
            for request_id in mine:
                assert alice.wait_for(request_id)["ok"]  # alice keeps working
            bob.read(QUIET_MS)
            assert not any(str(i).startswith("alice") for i in bob.ids()), bob.replies
        finally:
            alice.close()
            if bob is not None:
                bob.close()


def test_alices_open_reply_reaches_her_while_bob_connects_with_her_routing_id(server, keys):
    """The audited case: bob's DEALER connects while alice's `open` is being worked out."""
    routing_id = b"cw-" + os.urandom(12)
    alice = Dealer(server, keys, "alice", routing_id)
    bobs = []
    try:
        hello = new_id("alice")
        alice.send("hello", request_id=hello)
        assert alice.wait_for(hello)["body"]["user"] == "alice"
        opened = new_id("alice")
        alice.send("open", {"task": TASK, "offset": OFFSET, "pair": 0}, request_id=opened)
        for _ in range(3):
            bob = Dealer(server, keys, "bob", routing_id)
            bobs.append(bob)
            bob.send("ping", request_id=new_id("bob"))
        token = alice.wait_for(opened, OPEN_TIMEOUT_MS)["body"]["session"]
        closed = new_id("alice")
        alice.send("close", request_id=closed, session=token)
        assert alice.wait_for(closed)["ok"]
        for bob in bobs:
            bob.read(QUIET_MS)
            assert not any(str(i).startswith("alice") for i in bob.ids()), bob.replies
    finally:
        alice.close()
        for bob in bobs:
            bob.close()
