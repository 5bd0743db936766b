"""What an execution backend is: the thing that plays a job's chunks somewhere and hands
their episode records back as each chunk finishes. There is one such type, `Backend`: the
one driver (cw_server.eval.driver) plays every job through it, a server's checkpoint job,
`cw-server evaluate` and each job of a batch (checkpoints and baselines) alike.

A job is split into units (`EvaluationSpec.chunks`): one planner seed and one lockstep
batch of `envs` consecutive pairs. A unit is the smallest piece of work that is played,
lost, retried and stored, so a resumed or retried job plans exactly the batches an
uninterrupted one does and ends with identical records. Every episode in it is keyed by
(job, offset, pair, seed) (`episode_key`): whoever collects results keeps one record per
key, so a retried unit can never count twice.

The checkpoint reaches a backend already validated (`Work.loaded`, loaded once by the
driver's process); a backend that plays elsewhere ships `Work.archive()`, the exact bytes
that were validated, and never opens the user's path again. A built-in baseline's work
(`Work.baseline`: its name) loads no model; every backend plays it in the driver's process.

This module imports nothing heavy: the server's socket loop and the session workers use
`SINGLE_THREADED` without pulling in torch.
"""
from __future__ import annotations

import hashlib
import tempfile
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from cw_server.eval.spec import EvaluationSpec

if TYPE_CHECKING:
    from cw_server.model.checkpoint import LoadedCheckpoint

# One simulator per process: BLAS and OpenMP thread pools would only fight the other workers
# for the cores. They must be in a process's environment before it imports numpy.
SINGLE_THREADED = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

EpisodeKey = tuple[str, int, int, int]


def episode_key(job: str, record: dict) -> EpisodeKey:
    """(job, offset, wire pair, planner seed): what makes an episode this one and no other."""
    return job, int(record["offset"]), int(record["pair"]), int(record["seed"])


@dataclass(frozen=True)
class Work:
    """One job's evaluation as a backend sees it: a loaded checkpoint (`loaded`, from
    `source`) or a built-in baseline (`baseline`, cw_server.eval.baselines), never both."""

    job: str  # the job id (a folder name, a batch's job id, or a checkpoint digest prefix)
    spec: EvaluationSpec
    loaded: LoadedCheckpoint | None = None  # validated by the driver's process
    source: Path | None = None  # where it was loaded from (a folder or an archive)
    baseline: str | None = None  # a baseline's name

    def __post_init__(self) -> None:
        if (self.baseline is None) == (self.loaded is None):
            raise ValueError("a job's work is a loaded checkpoint or a baseline's name, exactly one of them")

    def archive(self) -> bytes:
        """The checkpoint as one archive's bytes, checked to be those that were validated
        (same sha256), so a file replaced after validation is refused, not shipped."""
        from cw_server.model.checkpoint import ChecksumMismatch, pack_checkpoint

        if self.loaded is None or self.source is None:
            raise ValueError(f"job {self.job} plays a baseline: there is no checkpoint to ship")
        if self.source.is_dir():
            with tempfile.TemporaryDirectory(prefix="cw-ship-") as tmp:
                archive = Path(tmp) / "checkpoint.tar"
                pack_checkpoint(self.source, archive, validate=False)
                data = archive.read_bytes()
        else:
            data = self.source.read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        if digest != self.loaded.sha256:
            raise ChecksumMismatch(f"checkpoint {self.source.name} changed after validation "
                                   f"(sha256 {digest[:12]}, validated {self.loaded.sha256[:12]})")
        return data


@dataclass(frozen=True)
class ChunkResult:
    unit: int
    records: list[dict]  # wire episode records (cw_server.eval.records), in the unit's pair order
    attempts: int  # 1 unless the unit was retried after its worker died or failed
    worker_pid: int  # the process that played it (on whichever node)
    seconds: float  # how long that process spent playing it (what the backend adds is the rest)


class ChunkFailed(RuntimeError):
    """A unit failed on every one of its allowed attempts: the job fails with this reason."""

    def __init__(self, job: str, unit: int, attempts: int, reason: str) -> None:
        super().__init__(f"job {job}: chunk {unit} failed {attempts} times; last: {reason}")
        self.unit, self.attempts, self.reason = unit, attempts, reason


class BackendUnavailable(RuntimeError):
    """A backend's optional dependency is not installed or its cluster cannot be reached."""


class Backend(Protocol):
    """Plays units of jobs (checkpoints and baselines). `play` yields one ChunkResult per
    unit, in the order units finish (not necessarily the order asked), and raises
    ChunkFailed when a unit cannot be played.
    Closing the iterator early (a cancelled job) stops the work it started. `on_record`
    hears of each episode as it ends (in-process, or as a Ray actor reports it), at most
    once per episode, before the ChunkResult of its unit."""

    name: str

    def play(self, work: Work, units: Iterable[int],
             on_record: Callable[[dict], None] | None = None) -> Generator[ChunkResult, None, None]: ...

    def describe(self) -> dict:
        """What ran the work, for a summary's provenance."""
        ...

    def close(self) -> None: ...
