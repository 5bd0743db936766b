"""Checkpoint submissions: a verified upload is checked by a validator process, then queued.

The safe checkpoint loader needs torch and runs the submitter's graphs, so it runs in
validator processes (validators.py: killed past a wall-clock limit, fair across clients,
one checkpoint each) and the socket loop only waits for their answers. A malformed
checkpoint is refused with the loader's reason, its upload is deleted (its slot freed at
once, not after the idle timeout) and the job queue stays as it was; so is one whose job the
disk cannot take (jobs.py). Sizes (limits.py) are checked and the caller's quotas charged
before a validator is asked (quotas.py: a refusal refunds the charge), and the job belongs
to the caller.
"""
from __future__ import annotations

import logging
from collections.abc import Callable

from cw_client.shared.errors import FailedPrecondition, Internal, ProtocolError
from cw_client.shared.protocol import pack, reply_error, reply_ok, unpack
from cw_server.eval.spec import EvaluationSpec
from cw_server.service.access import Caller, object_id
from cw_server.service.catalogue import Catalogue
from cw_server.service.intake import Route
from cw_server.service.jobs import Job, JobQueue, episodes, spec_from_body
from cw_server.service.limits import JobLimits
from cw_server.service.quotas import Charge, Quotas
from cw_server.service.replies import Entry
from cw_server.service.uploads import UploadStore
from cw_server.service.validators import Validation, ValidatorPool
from cw_server.service.workers import check_fit

log = logging.getLogger("cw_server.service")

Complete = Callable[[Entry, Route, bytes], None]  # answer a request (and its parked retries)


class Submissions:
    def __init__(self, catalogue: Catalogue, uploads: UploadStore, jobs: JobQueue, *, job_threads: int,
                 limits: JobLimits, quotas: Quotas, complete: Complete, validators: int = 2,
                 validate_timeout_s: float = 60.0, benchmark: str | None = None) -> None:
        self.catalogue, self.uploads, self.jobs = catalogue, uploads, jobs
        self.benchmark = benchmark  # the pairs folder jobs are scored on (None: the shipped dev split)
        self.job_threads, self.limits, self.quotas = job_threads, limits, quotas
        self.complete = complete
        self.validators = ValidatorPool(validators, validate_timeout_s, self._validated)

    def submit(self, route: Route, request: dict, entry: Entry, caller: Caller) -> None:
        """Check what can be checked here, charge the caller's quotas, then hand the file to a validator."""
        body = request["body"]
        upload_id = object_id(body, "upload")
        task = self.catalogue.scored_task(body.get("task"))
        # refuse a bad spec before validating anything; the job is queued with this one
        spec = spec_from_body(body, task, self.job_threads, self.limits, benchmark=self.benchmark)
        upload = self.uploads.verify(upload_id, caller)
        if upload.validating:
            raise FailedPrecondition(f"upload {upload.id} is already being submitted")
        charge = self.quotas.charge_submission(caller.user, task, self.jobs.queued_by(caller.user))
        upload.validating = True
        message = {"id": request["id"], "op": "validate", "body": {"path": str(upload.path)}}
        self.validators.submit(Validation(caller.client, message,
                                          (route, request, entry, upload.id, caller, charge, spec)))

    def _validated(self, validation: Validation, ok: bool, frame: bytes) -> None:
        """A validator's verdict (or the pool's refusal): queue the job or pass the refusal on."""
        route, request, entry, upload_id, caller, charge, spec = validation.context
        if not ok:
            self._refused(charge, upload_id)  # a refused checkpoint holds no upload slot
            self.complete(entry, route, frame)
            return
        try:
            job = self._queue(spec, upload_id, unpack(frame)["body"], caller)
        except Exception as error:  # refused (a full disk too, jobs.add): no job, no upload; a bug: INTERNAL
            self._refused(charge, upload_id)
            if isinstance(error, ProtocolError):
                problem = error
            else:
                log.exception("queueing upload %s failed", upload_id)
                problem = Internal(f"{type(error).__name__}: {error}")
            self.complete(entry, route, pack(reply_error(request["id"], problem.to_wire())))
            return
        self.quotas.settle(charge)
        self.complete(entry, route, pack(reply_ok(request["id"], {"job": job.id, "state": job.state})))

    def _refused(self, charge: Charge, upload_id: str) -> None:
        self.quotas.refund(charge)
        self.uploads.discard(upload_id)

    def _queue(self, spec: EvaluationSpec, upload_id: str, checked: dict, caller: Caller) -> Job:
        task = spec.task
        check_fit(checked, task, spec.rollout_precision)
        job_id = self.jobs.new_id()
        self.uploads.take(upload_id, self.jobs.folder(job_id) / "checkpoint.tar")
        job = Job(id=job_id, name=spec.name or checked["checkpoint_sha256"][:12], task=task, spec=spec.to_dict(),
                  checkpoint_sha256=checked["checkpoint_sha256"], total=episodes(spec), owner=caller.user,
                  split=self.catalogue.split, benchmark_version=self.catalogue.benchmark_version)
        self.jobs.add(job)
        return job
