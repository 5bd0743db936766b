"""The results store as every evaluation's record and resume point: episodes read back in
the order they are played, a job's progress, an in-memory store, and several processes
writing one file at once (a server, its job processes and session processes do)."""
from __future__ import annotations

import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from cw_server.eval.store import MEMORY, STORE_FILE, ResultStore, Submission
from tests.eval.test_store import job, record

pytestmark = pytest.mark.timeout(300)

BASELINE = Submission(kind="baseline", name="zero")
ROOT = Path(__file__).resolve().parents[2]


def test_episodes_come_back_in_play_order_whatever_order_they_were_stored_in(tmp_path):
    with ResultStore(tmp_path / STORE_FILE) as store:
        store.open_job(job("j", {"24": [0, 1], "12": [0]}, seeds=(1, 0)), BASELINE, created="t")
        store.add_episodes("j", [record(12, 0, 0, True), record(24, 1, 1, False)])
        store.add_episodes("j", [record(24, 0, 0, False), record(24, 1, 0, True), record(12, 0, 1, False),
                                 record(24, 0, 1, True)])
        # by planner seed, then offset in the job's own order (24 before 12), then pair: chunks' order
        assert [(e["seed"], e["offset"], e["pair"]) for e in store.episodes("j")] == [
            (0, 24, 0), (0, 24, 1), (0, 12, 0), (1, 24, 0), (1, 24, 1), (1, 12, 0)]
        assert store.job_ids() == ["j"]


def test_progress_is_kept_per_job_and_replaced_as_it_moves():
    with ResultStore(MEMORY) as store:  # a store in memory: an evaluation that writes no folder
        assert store.progress("j") is None
        store.open_job(job("j", {"12": [0, 1]}), BASELINE, created="t")
        store.set_progress("j", {"done": 0, "total": 2, "eta_s": None})
        store.set_progress("j", {"done": 1, "total": 2, "eta_s": 3.5})
        assert store.progress("j") == {"done": 1, "total": 2, "eta_s": 3.5}
        with pytest.raises(Exception, match="FOREIGN KEY"):  # progress belongs to a job in the store
            store.set_progress("j-nowhere", {"done": 0, "total": 1})


WRITER = textwrap.dedent("""
    import sys
    from cw_server.eval.store import ResultStore
    from tests.eval.test_store import record
    path, job_id, seeds = sys.argv[1], sys.argv[2], int(sys.argv[3])
    with ResultStore(path) as store:
        for seed in range(seeds):  # one transaction per unit, and progress after each, as a job process does
            store.add_episodes(job_id, [record(12, 0, seed, seed % 2 == 0), record(12, 1, seed, False)])
            store.set_progress(job_id, {"done": 2 * (seed + 1), "total": 2 * seeds, "eta_s": 0.0})
""")


def test_job_processes_and_the_server_write_one_store_at_once(tmp_path):
    """Three writer processes (two jobs' and a stream run's) insert units into one file while
    this process (the server) reads their progress and writes its own: WAL lets the reads
    through, the busy timeout queues the writes, and nothing is lost or doubled."""
    seeds = 40
    path = tmp_path / STORE_FILE
    jobs = ["j-a", "j-b", "j-c"]
    with ResultStore(path) as server:
        for job_id in jobs:
            server.open_job(job(job_id, {"12": [0, 1]}, seeds=range(seeds)), BASELINE, created="t")
        writers = [subprocess.Popen([sys.executable, "-c", WRITER, str(path), job_id, str(seeds)],
                                    cwd=ROOT, stderr=subprocess.PIPE, text=True) for job_id in jobs]
        reads = 0
        while any(w.poll() is None for w in writers):
            for job_id in jobs:  # what job_status does while the jobs run
                progress = server.progress(job_id)
                assert progress is None or progress["done"] <= len(server.episode_keys(job_id))
                reads += 1
            server.set_published("j-a", reads % 2 == 0)  # the server's own writes in between
            time.sleep(0.001)
        for writer in writers:
            assert writer.wait() == 0, writer.stderr.read() if writer.stderr else ""
        for job_id in jobs:
            assert len(server.episode_keys(job_id)) == 2 * seeds
            assert server.progress(job_id) == {"done": 2 * seeds, "total": 2 * seeds, "eta_s": 0.0}
        assert server.db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0] == len(jobs) * 2 * seeds
        assert reads > 0
