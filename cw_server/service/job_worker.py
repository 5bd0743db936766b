"""Entry point of one evaluation job process:
`python -m cw_server.service.job_worker FOLDER --store RESULTS.sqlite [--backend ray --ray-address ADDRESS]`.

Reads FOLDER/job.json and evaluates FOLDER/checkpoint.tar with its spec through the one
pipeline (cw_server.eval.evaluation.evaluate_checkpoint, cw_server.eval.driver): its units
are played by the backend (cw_server.eval.backends) and written into the server's results
store (RESULTS.sqlite, WAL: this process writes beside the server and its other job
processes) as each finishes, which is also what a restarted process resumes from; the
job's progress ({done, total, eta_s}) goes into the store after every episode (on Ray too:
actors report each), and its summary, computed from the stored episodes, into the store
and then, from the store, to FOLDER/metrics_summary.json. Exit status 0 only with the
summary stored; EXIT_CHUNK_FAILED when a chunk failed on all the backend's retries (the
queue then fails the job without restarting it: the retries were spent already);
EXIT_MODEL_FAILED when the model itself failed (NaN out, a wrong shape, a refused
checkpoint): that fails the same way on every try, so the queue fails the job at once
with the reason printed last. An exclusive lock on FOLDER/.lock keeps two processes from
ever writing the same job.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cw_server.eval.backends import BACKENDS, make_backend
from cw_server.eval.backends.base import ChunkFailed
from cw_server.eval.evaluation import evaluate_checkpoint
from cw_server.eval.job_folder import JobFolder
from cw_server.eval.progress import Progress
from cw_server.eval.spec import EvaluationSpec
from cw_server.eval.store import ResultStore
from cw_server.model.checkpoint import CheckpointError
from cw_server.model.checkpoint.errors import ModelRunError
from cw_server.service.jobs import EXIT_CHUNK_FAILED, EXIT_MODEL_FAILED


def main(folder: str, store_path: str, backend_name: str = "local", address: str | None = None) -> int:
    root = JobFolder(Path(folder))
    with root.lock():  # an older process of this job (if any) finishes or dies first
        job = root.read_job()
        spec = EvaluationSpec(**job["spec"])
        backend = make_backend(backend_name, address)
        try:
            with ResultStore(store_path) as store:
                def progress(p: Progress) -> None:
                    store.set_progress(job["id"], p.to_dict())
                    if p.last is not None:  # an episode ended (not the count a run starts from)
                        print(f"{p.done}/{p.total} episodes", flush=True)

                evaluate_checkpoint(root.checkpoint, spec, root.path, store=store, backend=backend, job=job["id"],
                                    owner=job.get("owner"), published=bool(job.get("published")),
                                    on_progress=progress)
        except ChunkFailed as error:
            print(f"ChunkFailed: {error}", flush=True)
            return EXIT_CHUNK_FAILED
        except (ModelRunError, CheckpointError) as error:
            print(f"{type(error).__name__}: {error}", flush=True)
            return EXIT_MODEL_FAILED
        finally:
            backend.close()
        print("done", flush=True)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m cw_server.service.job_worker")
    parser.add_argument("folder")
    parser.add_argument("--store", required=True, help="the server's results store (results.sqlite)")
    parser.add_argument("--backend", choices=BACKENDS, default="local")
    parser.add_argument("--ray-address", default=None)
    args = parser.parse_args()
    sys.exit(main(args.folder, args.store, args.backend, args.ray_address))
