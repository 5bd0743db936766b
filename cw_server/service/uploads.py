"""Chunked checkpoint uploads: sequential chunks into a file, checked by size and sha256.

An upload lives in state_dir/uploads/<id>.part until a successful `submit` moves it into its job;
one whose checkpoint is refused, or that its client aborts (`upload_abort`), is deleted at
once, and one whose client vanished after the idle timeout. A chunk that fails a check is
not written, so a failed request changes nothing; one the disk cannot take (full or failing)
is cut back off the file (`cw_client.shared.atomic.append_whole`) and answered RESOURCE_EXHAUSTED or
UNAVAILABLE (disk.py), so the file always holds exactly the bytes acknowledged. Uploads
belong to the user who began them.

Slots are bounded for all users together (`max_uploads`) and per user (`user_uploads`), so
that one user's idle uploads cannot refuse everyone else's. An upload's lease (the idle
timeout) is renewed only by progress, an accepted chunk; requests that fail (a wrong offset,
say) keep nothing alive. A submitted upload does not expire while its validation waits or
runs (`validating`).
"""
from __future__ import annotations

import hashlib
import os
import re
import secrets
import time
from dataclasses import dataclass, field
from pathlib import Path

from cw_client.shared.atomic import append_to
from cw_client.shared.errors import FailedPrecondition, InvalidArgument, NotFound, ResourceExhausted
from cw_server.service.access import Caller, may_see
from cw_server.service.disk import disk_error
from cw_server.service.limits import brief, is_int

SHA256_PATTERN = re.compile(r"^[0-9a-f]{64}$")


@dataclass
class Upload:
    id: str
    path: Path
    size: int
    sha256: str
    owner: str | None = None
    received: int = 0
    digest: hashlib._Hash = field(default_factory=hashlib.sha256)
    touched: float = field(default_factory=time.monotonic)
    validating: bool = False  # submitted: with the validator until its job is queued or it is refused

    @property
    def complete(self) -> bool:
        return self.received == self.size


class UploadStore:
    def __init__(self, directory: Path, *, max_bytes: int, chunk_bytes: int, max_uploads: int = 16,
                 user_uploads: int | None = None) -> None:
        """`user_uploads`: uploads one user may hold at once (None: only `max_uploads`)."""
        self.directory = directory
        self.directory.mkdir(parents=True, exist_ok=True)
        for stale in self.directory.glob("*.part"):  # uploads do not survive a restart
            stale.unlink()
        self.max_bytes, self.chunk_bytes, self.max_uploads = max_bytes, chunk_bytes, max_uploads
        self.user_uploads = user_uploads
        self.uploads: dict[str, Upload] = {}

    def begin(self, body: dict, caller: Caller) -> dict:
        size, sha256 = body.get("size"), body.get("sha256")
        if not is_int(size) or size < 1:
            raise InvalidArgument(f"size must be a positive int; got {brief(size)}")
        if not isinstance(sha256, str) or not SHA256_PATTERN.match(sha256):
            raise InvalidArgument("sha256 must be 64 lower-case hex digits")
        if size > self.max_bytes:
            raise ResourceExhausted(f"upload of {size} bytes exceeds the {self.max_bytes}-byte limit", retryable=False)
        held = sum(1 for u in self.uploads.values() if u.owner == caller.user)
        if self.user_uploads is not None and held >= self.user_uploads:
            raise ResourceExhausted(f"user {caller.user!r} has {held} uploads in progress, the most one user may "
                                    "(max_user_uploads); finish or abort one", retry_after_s=None)
        if len(self.uploads) >= self.max_uploads:
            raise ResourceExhausted(f"{self.max_uploads} uploads are already in progress (max_uploads)")
        upload_id = f"u-{secrets.token_hex(8)}"
        path = self.directory / f"{upload_id}.part"
        try:
            path.write_bytes(b"")
        except OSError as error:
            path.unlink(missing_ok=True)
            raise disk_error(error, "a new upload's file") or error from None
        self.uploads[upload_id] = Upload(upload_id, path, size, sha256, caller.user)
        return {"upload": upload_id, "chunk_bytes": self.chunk_bytes}

    def get(self, upload_id: str, caller: Caller) -> Upload:
        """The upload, NOT_FOUND when it does not exist or belongs to another user (its lease
        is not renewed: only progress renews it)."""
        upload = self.uploads.get(upload_id)
        if upload is None or not may_see(caller, upload.owner):
            raise NotFound(f"no upload {brief(upload_id)} (finished, expired or never begun)")
        return upload

    def chunk(self, upload_id: str, body: dict, caller: Caller) -> dict:
        upload = self.get(upload_id, caller)
        offset, data = body.get("offset"), body.get("data")
        if not isinstance(data, (bytes, bytearray)):
            raise InvalidArgument("data must be msgpack bin")
        if not is_int(offset):
            raise InvalidArgument("offset must be an int")
        if len(data) > self.chunk_bytes or not data:
            raise InvalidArgument(f"a chunk holds 1 to {self.chunk_bytes} bytes; got {len(data)}")
        if offset != upload.received:
            raise FailedPrecondition(f"expected offset {upload.received}, got {offset}")
        if upload.received + len(data) > upload.size:
            raise InvalidArgument(f"chunk runs past the announced size {upload.size}")
        try:
            append_to(upload.path, data)
        except OSError as error:
            raise disk_error(error, f"a chunk of upload {upload.id}") or error from None
        upload.digest.update(data)
        upload.received += len(data)
        upload.touched = time.monotonic()
        return {"upload": upload.id, "received": upload.received}

    def abort(self, upload_id: str, caller: Caller) -> dict:
        """`upload_abort`: the client gives the upload up; its slot and bytes are freed now."""
        upload = self.get(upload_id, caller)
        self.discard(upload.id)
        return {"upload": upload.id, "aborted": True}

    def verify(self, upload_id: str, caller: Caller) -> Upload:
        """A complete upload whose bytes hash to the announced sha256 (it stays stored)."""
        upload = self.get(upload_id, caller)
        if not upload.complete:
            raise FailedPrecondition(f"upload incomplete: {upload.received} of {upload.size} bytes received")
        if upload.digest.hexdigest() != upload.sha256:
            raise FailedPrecondition("sha256 mismatch: the received bytes do not hash to the announced sha256")
        return upload

    def take(self, upload_id: str, destination: Path) -> None:
        """Move a verified upload to `destination` and forget it (NotFound if it expired
        meanwhile, e.g. while the validator was checking it)."""
        upload = self.uploads.pop(upload_id, None)
        if upload is None:
            raise NotFound(f"upload {upload_id} expired before it could be queued; upload again")
        destination.parent.mkdir(parents=True, exist_ok=True)
        os.replace(upload.path, destination)

    def discard(self, upload_id: str) -> None:
        upload = self.uploads.pop(upload_id, None)
        if upload is not None:
            upload.path.unlink(missing_ok=True)

    def reap(self, idle_s: float) -> None:
        cutoff = time.monotonic() - idle_s
        for upload in [u for u in self.uploads.values() if u.touched < cutoff and not u.validating]:
            self.discard(upload.id)
