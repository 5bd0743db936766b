"""The audit log: one JSON line per state-changing request, appended to state_dir/audit.jsonl.

Who (the user, null without authentication), what (op and the object: session, upload or
job id), when (UTC ISO time) and the outcome ("ok" or the error code). Steps and pings are
not logged: they change nothing anyone owns and would drown the rest. Each line is
appended whole or not at all and the file rotates at its configured size (disk.py), so a
crash or a full disk never leaves a torn line and no client can fill the disk through it;
ids longer than any the server makes are never written.

A full disk must not mean unaudited work: an op that takes resources (NEEDS_ROOM) is
refused with RESOURCE_EXHAUSTED before it runs while less than ROOM_BYTES are free. Ops
that give resources back (close, upload_abort, cancel) still run, since refusing them
would keep the disk full; when their line cannot be written it is lost, the server log
says so, and nothing of it stays in the file. A failed write never raises to the caller:
the reaper and the loop go on.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import msgpack

from cw_client.shared.errors import ResourceExhausted
from cw_client.shared.protocol import MAX_ID_CHARS
from cw_server.provenance import now
from cw_server.service.disk import RotatingFile, free_bytes

log = logging.getLogger("cw_server.service")

AUDITED = frozenset(("open", "run_begin", "close", "upload_begin", "upload_abort", "submit", "cancel", "publish",
                     "unpublish"))
NEEDS_ROOM = frozenset(("open", "run_begin", "upload_begin", "submit", "publish", "unpublish"))
OBJECT_FIELDS = ("session", "upload", "job")
ROOM_BYTES = 64 * 1024  # hundreds of audit lines, and a job record or two


class AuditLog:
    def __init__(self, path: Path, *, max_bytes: int, backups: int) -> None:
        self.file = RotatingFile(path, max_bytes=max_bytes, backups=backups)
        self.lost = 0  # lines that could not be written (full or failing disk)

    def check_room(self) -> None:
        """RESOURCE_EXHAUSTED while the disk has less than ROOM_BYTES free (the module's
        docstring says why)."""
        free = free_bytes(self.file.path.parent)
        if free < ROOM_BYTES:
            raise ResourceExhausted(f"the server's disk is full ({free} bytes free): nothing that takes space or "
                                    "needs an audit line is done until there is room; retry later")

    def record(self, user: str | None, op: str, outcome: str, **details: str) -> bool:
        """Append one line; False (and a server log line) when the disk refused it."""
        line = {"time": now(), "user": user, "op": op, "outcome": outcome}
        line.update({k: v for k, v in details.items() if v is not None})
        try:
            self.file.append((json.dumps(line, sort_keys=True) + "\n").encode())
        except OSError:
            self.lost += 1
            log.warning("audit line of %s (%s) lost, %d so far", op, outcome, self.lost, exc_info=True)
            return False
        return True

    def reply(self, user: str | None, op: str, request: dict, frame: bytes) -> None:
        """Record a request from its reply frame (audited replies are small maps)."""
        reply = msgpack.unpackb(frame, raw=False)
        body = reply.get("body") if isinstance(reply.get("body"), dict) else {}
        asked = request["body"] if isinstance(request["body"], dict) else {}
        where = {f: body.get(f, asked.get(f)) for f in OBJECT_FIELDS}
        where["session"] = where["session"] or request.get("session")
        outcome = "ok" if reply.get("ok") else reply.get("error", {}).get("code", "UNKNOWN")
        self.record(user, op, outcome, **{k: v for k, v in where.items()
                                          if isinstance(v, str) and len(v) <= MAX_ID_CHARS})

    def close(self) -> None:
        self.file.close()
