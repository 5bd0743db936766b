"""The ops that start, drive and end sessions: `open` (a practice episode on the public dev
split), `run_begin` (a scored action-stream run, stored as a job of kind "stream") and
`reset`, `step`, `close` on either.

The loop only checks and routes here: each session is played by its own worker process
(sessions.py), which answers the deferred request. Room is checked before a worker is
taken: the caller's session quota and the server's `max_sessions`; a run is also charged
to the caller's job and daily submission quotas (checked and counted at once, quotas.py).
When a session ends, its reply table is retired, the end is audited, and a run that ended
before its last episode is abandoned with the episodes it played kept.
"""
from __future__ import annotations

import logging
import secrets
import sqlite3

from cw_client.shared.errors import InvalidArgument, ResourceExhausted
from cw_client.shared.vocabulary import SubmissionKind
from cw_server.service.access import Caller
from cw_server.service.audit import AuditLog
from cw_server.service.catalogue import Catalogue, check_modalities, observation_spec
from cw_server.service.config import ServerConfig
from cw_server.service.intake import Route
from cw_server.service.jobs import Job, JobQueue, spec_from_body
from cw_server.service.limits import brief, is_int
from cw_server.service.ops import Op, op
from cw_server.service.outbox import Outbox
from cw_server.service.quotas import Quotas
from cw_server.service.replies import Entry, ReplyCache
from cw_server.service.sessions import Session, Sessions

log = logging.getLogger("cw_server.service")


class SessionOps:
    """open, run_begin, reset, step and close; owns the live sessions (`sessions`)."""

    def __init__(self, config: ServerConfig, *, practice: Catalogue, scored: Catalogue, jobs: JobQueue,
                 quotas: Quotas, audit: AuditLog, replies: ReplyCache, outbox: Outbox) -> None:
        self.config, self.practice, self.scored = config, practice, scored
        self.jobs, self.quotas, self.audit, self.replies = jobs, quotas, audit, replies
        self.benchmark = config.benchmark_folder()
        self.sessions = Sessions(outbox.complete, spare_workers=config.spare_workers, on_end=self._ended,
                                 on_run_finished=self._run_finished)

    def ops(self) -> dict[str, Op]:
        return {
            "open": op(self.open, "task offset pair modalities seed", replies_later=True),
            "run_begin": op(self.run_begin, "task modalities offsets pairs_per_offset name", "task modalities name",
                            replies_later=True),
            "reset": op(self.forward, session=True, replies_later=True),
            "step": op(self.forward, "action", "action", session=True, replies_later=True),
            "close": op(self.forward, session=True, replies_later=True),
        }

    def _check_room(self, caller: Caller) -> None:
        self.quotas.check_sessions(caller.user, self.sessions.held_by(caller.user),
                                   self.config.session_limit(caller.user))
        if len(self.sessions) >= self.config.max_sessions:
            raise ResourceExhausted(f"all {self.config.max_sessions} sessions are in use; close one or retry later")

    def open(self, route: Route, request: dict, entry: Entry, caller: Caller) -> None:
        """A practice session on one pair of the public dev split."""
        body = request["body"]
        task = self.practice.task(body.get("task"))
        offset, pair = self.practice.pair(task, body.get("offset"), body.get("pair"))
        modalities = check_modalities(body.get("modalities"))
        seed = body.get("seed", 0)
        if not is_int(seed) or not 0 <= seed < 2**32:
            raise InvalidArgument(f"seed must be an int in [0, 2**32); got {brief(seed)}")
        self._check_room(caller)
        token = f"s-{secrets.token_hex(12)}"
        info = {"session": token, "task": task, "offset": offset, "pair": pair, "modalities": list(modalities),
                "action": self.practice.action_spec(task), "observation": observation_spec(modalities),
                "idle_timeout_s": self.config.idle_timeout_s, "seed": seed, "split": self.practice.split,
                "benchmark": self.practice.benchmark_version}
        inner = {"id": request["id"], "op": "open", "body": {
            "task": task, "offset": offset, "pair": pair, "modalities": list(modalities), "seed": seed,
            "benchmark": str(self.practice.directory)}}
        self.sessions.start(token, info, caller.user, (route, inner, entry))

    def run_begin(self, route: Route, request: dict, entry: Entry, caller: Caller) -> None:
        """A scored action-stream run: the server fixes the pairs, records the episodes and
        stores the run as a job of kind "stream"."""
        body = request["body"]
        task = self.scored.scored_task(body.get("task"))
        if body.get("modalities") is None:
            raise InvalidArgument("run_begin needs modalities: the observation keys the policy consumes")
        modalities = check_modalities(body.get("modalities"))
        spec = spec_from_body(body, task, 1, self.config.limits, benchmark=self.benchmark)
        if spec.name is None:
            raise InvalidArgument("run_begin needs a name for the run")
        self._check_room(caller)
        charge = self.quotas.charge_submission(caller.user, task, self.jobs.queued_by(caller.user))
        plan = [[p.offset, p.pair] for p in spec.pairs()]
        job = Job(id=self.jobs.new_id(), name=spec.name, task=task, spec=spec.to_dict(), checkpoint_sha256=None,
                  total=len(plan), owner=caller.user, kind=SubmissionKind.STREAM, split=self.scored.split,
                  benchmark_version=self.scored.benchmark_version, modalities=list(modalities))
        try:
            self.jobs.begin_run(job)
        except Exception:
            self.quotas.refund(charge)
            raise
        self.quotas.settle(charge)
        token = f"s-{secrets.token_hex(12)}"
        info = {"session": token, "job": job.id, "task": task, "name": spec.name, "modalities": list(modalities),
                "offsets": list(spec.offsets), "pairs_per_offset": spec.pairs_per_offset,
                "action": self.scored.action_spec(task), "observation": observation_spec(modalities),
                "idle_timeout_s": self.config.idle_timeout_s, "split": self.scored.split,
                "benchmark": self.scored.benchmark_version}
        submission = {"kind": SubmissionKind.STREAM, "name": spec.name, "job": job.id, "modalities": list(modalities)}
        inner = {"id": request["id"], "op": "run_begin", "body": {
            "task": task, "plan": plan, "modalities": list(modalities), "folder": str(self.jobs.folder(job.id)),
            "store": str(self.jobs.store.path), "job": job.id, "owner": caller.user,
            "submission": submission, "pairs_per_offset": spec.pairs_per_offset,
            "benchmark": str(self.scored.directory)}}
        self.sessions.start(token, info, caller.user, (route, inner, entry), run=job.id)

    def forward(self, route: Route, request: dict, entry: Entry, caller: Caller) -> None:
        """reset, step or close: queued for the caller's session's worker (NOT_FOUND for
        another user's session or one that is gone)."""
        session = self.sessions.get(request["session"], caller)
        body = request["body"]
        self.sessions.forward(session, (route, {"id": request["id"], "op": request["op"], "body": body}, entry))

    def _run_finished(self, session: Session) -> None:
        """A scored run's last episode ended: its summary is in the results store; finish its
        job. When the disk cannot take that now, the job stays running and a restarted server
        finishes it from the store (jobs.py); the session goes on either way."""
        if session.run is not None:
            try:
                self.jobs.finish_run(session.run)
            except (OSError, sqlite3.Error):
                log.warning("run %s ended but its job could not be finished", session.run, exc_info=True)

    def _ended(self, session: Session, reason: str | None) -> None:
        if reason is not None:
            self.audit.record(session.owner, "session_end", reason, session=session.token)
        self.replies.retire_session(session.token)
        if session.run is not None and not session.run_finished:
            try:  # a full disk keeps the job running until a restarted server cancels it
                self.jobs.abandon_run(session.run, f"the run's session ended ({reason or 'closed'}) before its "
                                                   "last episode; the episodes played are kept in the results store")
            except (OSError, sqlite3.Error):
                log.warning("run %s ended but its job could not be cancelled", session.run, exc_info=True)
