"""Entry point of one evaluation job process: `python -m cw_server.service.job_worker FOLDER`.

Reads FOLDER/job.json, evaluates FOLDER/checkpoint.tar with its spec (resuming from
FOLDER/episodes.jsonl), writes progress.json ({done, total, eta_s}) after every episode
and metrics_summary.json at the end. Exit status 0 only with a summary written. An exclusive lock on FOLDER/.lock
keeps two processes from ever writing the same job.
"""
from __future__ import annotations

import fcntl
import json
import sys
from pathlib import Path

from cw_client.jsonfile import write_json
from cw_server.eval.evaluation import evaluate_checkpoint
from cw_server.eval.progress import Progress
from cw_server.eval.spec import EvaluationSpec


def main(folder: str) -> int:
    root = Path(folder)
    lock = open(root / ".lock", "w")
    fcntl.flock(lock, fcntl.LOCK_EX)  # an older process of this job (if any) finishes or dies first
    job = json.loads((root / "job.json").read_text())
    spec = EvaluationSpec(**{**job["spec"], "offsets": tuple(job["spec"]["offsets"]),
                             "seeds": tuple(job["spec"]["seeds"])})
    total = sum(len(pairs) for _, pairs in spec.chunks())

    def progress(p: Progress) -> None:
        write_json(root / "progress.json", p.to_dict())
        print(f"{p.done}/{p.total} episodes", flush=True)

    write_json(root / "progress.json", Progress(done=0, total=total).to_dict())
    evaluate_checkpoint(root / "checkpoint.tar", spec, root, on_progress=progress)
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
