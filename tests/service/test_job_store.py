"""The job queue lands finished jobs in the results store: on finishing, and for a state
dir from before the store; `results` reads the store, with ownership and publishing."""
from __future__ import annotations

import json

from cw_client.shared.jsonfile import write_json
from cw_client.shared.metrics import ERROR_FIELDS, summarise_episodes
from cw_server.eval.store import ResultStore
from cw_server.service.access import Caller
from cw_server.service.jobs import DONE, Job, JobQueue

ALICE, BOB = Caller("alice", False, b"a"), Caller("bob", False, b"b")


def _finished_job_folder(jobs_dir, job_id: str, owner: str | None) -> dict:
    """A job folder as a finished evaluation process leaves it (with a job.json of the older
    format, which also held the rates)."""
    records = [{"task": "insertion_usb", "pair": p, "offset": 12, "budget": 15, "seed": 0, "steps": 15,
                "success": p == 0, "initial_errors": dict.fromkeys(ERROR_FIELDS, 0.03),
                "final_errors": dict.fromkeys(ERROR_FIELDS, 0.02), "hard": False, "sim_fault": None}
               for p in (0, 1)]
    summary = summarise_episodes(records, submission={"kind": "checkpoint", "name": "m", "content_hash": "c" * 64,
                                                      "modalities": ["pointcloud"], "latent_dim": 16,
                                                      "parameters": 1234},
                                 benchmark={"version": "cw-bench-2-x", "split": "dev", "task": "insertion_usb",
                                            "offsets": [12], "pairs_per_offset": 2, "pairs": {"12": [0, 1]}})
    summary["planner"] = {"seeds": [0]}
    folder = jobs_dir / job_id
    write_json(folder / "metrics_summary.json", summary)
    job = Job(id=job_id, name="m", task="insertion_usb", spec={}, checkpoint_sha256="a" * 64, total=2, state=DONE,
              finished="2026-01-01T00:00:00+00:00", owner=owner)
    write_json(folder / "job.json", {**job.__dict__, "success_rate": 0.5, "per_offset": {"12": 0.5}})
    return summary


def test_a_state_dir_from_before_the_store_is_imported_and_results_follow_ownership(tmp_path):
    summary = _finished_job_folder(tmp_path / "jobs", "j-old", "alice")
    with ResultStore(tmp_path / "results.sqlite") as store:
        queue = JobQueue(tmp_path / "jobs", store)
        (row,) = queue.results(ALICE)["results"]
        assert (row["job"], row["kind"], row["owner"], row["success_rate"]) == ("j-old", "checkpoint", "alice", 0.5)
        assert (row["content_hash"], row["checkpoint_sha256"], row["latent_dim"]) == ("c" * 64, "a" * 64, 16)
        assert (row["split"], row["offsets"], row["pairs"], row["full"]) == ("dev", [12], {"12": 2}, False)
        assert store.summary("j-old") == json.loads(json.dumps(summary))
        assert queue.results(BOB)["results"] == []  # unpublished: its owner's only
        queue.publish("j-old", ALICE, True)
        assert [r["job"] for r in queue.results(BOB)["results"]] == ["j-old"]
    with ResultStore(tmp_path / "results.sqlite") as store:  # publishing is kept, importing happens once
        queue = JobQueue(tmp_path / "jobs", store)
        assert [r["published"] for r in queue.results(BOB)["results"]] == [True]
        assert store.db.execute("SELECT COUNT(*) FROM submissions").fetchone()[0] == 1
