"""The ops that describe the server and change nothing: hello (version negotiation, limits,
the caller's quota), ping, and the catalogue of tasks and benchmark pairs.

All are answered inline in the socket loop from what the server already holds, so they stay
cheap however often clients ask.
"""
from __future__ import annotations

import time

from cw_client import __version__
from cw_client.shared.errors import FailedPrecondition, InvalidArgument
from cw_client.shared.protocol import (
    MAX_MESSAGE_BYTES,
    MAX_NESTING,
    MAX_REQUEST_ELEMENTS,
    PROTOCOL_MAJOR,
    PROTOCOL_VERSION,
)
from cw_server.service.access import Caller
from cw_server.service.catalogue import Catalogue
from cw_server.service.config import ServerConfig
from cw_server.service.limits import brief
from cw_server.service.ops import Op, op
from cw_server.service.quotas import Quotas
from cw_server.service.routing import Router
from cw_server.service.sessions import Sessions

MAX_CLIENT_NAME = 100


class InfoOps:
    """hello, ping, list_tasks, task_spec and benchmark_info, on the scored catalogue."""

    def __init__(self, config: ServerConfig, catalogue: Catalogue, quotas: Quotas, sessions: Sessions,
                 router: Router, *, authenticated: bool) -> None:
        self.config, self.catalogue, self.quotas, self.sessions = config, catalogue, quotas, sessions
        self.router, self.authenticated = router, authenticated

    def ops(self) -> dict[str, Op]:
        catalogue = self.catalogue
        return {
            "hello": op(self.hello, "client protocol", read_only=True),
            "list_tasks": op(lambda r, c: catalogue.list_tasks(), read_only=True),
            "task_spec": op(lambda r, c: catalogue.task_spec(r["body"]), "task modalities", read_only=True),
            "benchmark_info": op(lambda r, c: catalogue.benchmark_info(), read_only=True),
            "ping": op(self.ping, read_only=True),
        }

    def hello(self, request: dict, caller: Caller) -> dict:
        """Version negotiation (same major version or FAILED_PRECONDITION), then what a client
        needs to stay within the server's limits and its own quota."""
        asked = request["body"].get("protocol", PROTOCOL_VERSION)
        if not isinstance(asked, str):
            raise InvalidArgument("protocol must be a version string such as '1.0'")
        client = request["body"].get("client", "")
        if not isinstance(client, str) or len(client) > MAX_CLIENT_NAME:
            raise InvalidArgument(f"client must be a string of at most {MAX_CLIENT_NAME} characters; "
                                  f"got {brief(client)}")
        major = asked.split(".")[0]
        if major != str(PROTOCOL_MAJOR):
            raise FailedPrecondition(f"protocol {brief(asked)} is not supported; this server speaks {PROTOCOL_VERSION}")
        c = self.config
        quota = self.quotas.of(caller.user)
        return {"server": "contactworld-pybullet", "server_version": __version__, "protocol": PROTOCOL_VERSION,
                "benchmark": self.catalogue.benchmark_version, "split": self.catalogue.split,
                "ops": self.router.ops, "user": caller.user, "admin": caller.admin,
                "authenticated": self.authenticated,
                "limits": {"max_message_bytes": MAX_MESSAGE_BYTES, "upload_chunk_bytes": c.upload_chunk_bytes,
                           "max_upload_bytes": c.max_upload_bytes, "max_sessions": c.max_sessions,
                           "idle_timeout_s": c.idle_timeout_s, "max_request_elements": MAX_REQUEST_ELEMENTS,
                           "max_nesting": MAX_NESTING, **c.limits.to_wire()},
                "quota": {"sessions": c.session_limit(caller.user), "queued_jobs": quota.queued_jobs,
                          "submissions_per_task_per_day": quota.submissions_per_task_per_day,
                          "upload_bytes_per_day": quota.upload_bytes_per_day}}

    def ping(self, request: dict, caller: Caller) -> dict:
        """The server's time; with a session, its step and state, and the session is kept alive."""
        body: dict = {"time": time.time()}
        if request["session"] is not None:
            session = self.sessions.get(request["session"], caller)
            session.touched = time.monotonic()
            body["session"] = {"t": session.t, "done": session.done, "idle_timeout_s": self.config.idle_timeout_s}
        return body
