"""Entries from the results store: finished jobs of every kind load with the store's
kind and modalities, unpublished ones can be left out, unfinished ones are not entries,
and a baseline is a column of its own whatever it observes."""
from __future__ import annotations

import pytest

from cw_client.shared.modalities import POINTCLOUD, tactile_force_field_key
from cw_server.eval.spec import full_slice
from cw_server.eval.store import JobRecord, ResultStore, Submission
from cw_server.leaderboard.store_entries import StoredEntryError, load_store, stored_entry
from tests.leaderboard.synthetic import summary

TASK = "insertion_usb"
MODEL = (POINTCLOUD, tactile_force_field_key("right"))


def record(store: ResultStore, job_id: str, kind: str, modalities: tuple[str, ...], solved: int, *,
           published: bool = False) -> dict:
    made = summary(job_id, TASK, {12: solved}, pairs=3, kind=kind, version="cw-bench-2-x")
    pairs = made["benchmark"]["pairs"]
    job = JobRecord(id=job_id, task=TASK, benchmark_version="cw-bench-2-x", offsets=(12,), pairs=pairs, seeds=(0,),
                    full=full_slice(TASK, pairs), pairs_per_offset=3, published=published)
    store.record_result(job, Submission(kind=kind, name=job_id, owner="alice", modalities=modalities), made,
                        created="2026-12-18T10:00:00+00:00", finished="2026-12-18T10:05:00+00:00")
    return made


def test_finished_jobs_of_every_kind_load_from_the_store(tmp_path):
    with ResultStore.in_state_dir(tmp_path) as store:
        record(store, "j-model", "checkpoint", MODEL, 1, published=True)
        record(store, "b-centroid", "baseline", (POINTCLOUD,), 2)
        unfinished = JobRecord(id="j-open", task=TASK, benchmark_version="cw-bench-2-x", offsets=(12,),
                               pairs={"12": [0]}, seeds=(0,), full=False)
        store.open_job(unfinished, Submission(kind="checkpoint", name="open"), created="2026-12-18T10:00:00+00:00")
    loaded = load_store(tmp_path)
    assert loaded.skipped == [] and sorted(e.id for e in loaded.entries) == ["b-centroid", "j-model"]
    model = next(e for e in loaded.entries if e.id == "j-model")
    assert model.modalities == MODEL and model.kind == "checkpoint" and model.column.label == "PointCloud+FF"
    assert model.per_offset[12].successes == 1 and model.per_offset[12].episodes == 3
    assert model.success_rate == pytest.approx(1 / 3)
    assert model.provenance["owner"] == "alice" and model.provenance["job"] == "j-model"
    baseline = next(e for e in loaded.entries if e.id == "b-centroid")
    assert baseline.column.label == "b-centroid"  # sees the point cloud, but is no PointCloud model
    assert [e.id for e in load_store(tmp_path, published_only=True).entries] == ["j-model"]


def test_an_entry_by_id_and_the_refusals(tmp_path):
    with pytest.raises(StoredEntryError, match="no results store"):
        load_store(tmp_path)
    with ResultStore.in_state_dir(tmp_path) as store:
        made = record(store, "j-model", "checkpoint", MODEL, 2)
    entry = stored_entry(tmp_path, "j-model")
    assert [r["pair"] for r in entry.episodes] == [r["pair"] for r in made["episodes"]]
    with pytest.raises(StoredEntryError, match="no finished job"):
        stored_entry(tmp_path, "j-none")
