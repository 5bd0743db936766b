"""The one atomic file write: whole new contents or the old file, fsynced file and folder."""
from __future__ import annotations

import os

import pytest

from cw_client.shared.atomic import atomic_path, atomic_write
from cw_client.shared.jsonfile import write_json


def test_atomic_write_replaces_the_file_and_syncs_file_and_folder(tmp_path, monkeypatch):
    target = tmp_path / "sub" / "data.bin"
    synced = []
    real_fsync = os.fsync

    def recording_fsync(fd):
        synced.append(os.path.realpath(f"/proc/self/fd/{fd}"))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    atomic_write(target, b"first")
    atomic_write(target, lambda f: f.write(b"second"))
    assert target.read_bytes() == b"second"
    assert oct(target.stat().st_mode & 0o777) == oct(0o644)
    assert str(target.parent) in synced  # the rename is made durable, not only the bytes
    assert sum(path.startswith(str(target.parent / ".data.bin.")) for path in synced) == 2
    assert sorted(p.name for p in target.parent.iterdir()) == ["data.bin"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "summary.json"
    write_json(target, {"a": 1})

    def broken(*args):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError, match="disk full"):
        write_json(target, {"a": 2})
    with pytest.raises(RuntimeError):
        atomic_write(target, lambda f: (_ for _ in ()).throw(RuntimeError("writer failed")))
    monkeypatch.undo()
    assert target.read_text() == '{\n  "a": 1\n}\n'
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]


def test_atomic_path_keeps_the_suffix_stays_private_while_written_and_keeps_the_old_file(tmp_path):
    target = tmp_path / "episode.mp4"
    target.write_bytes(b"old video")
    with pytest.raises(RuntimeError), atomic_path(target, mode=0o600) as temporary:
        assert temporary.parent == tmp_path and temporary.suffix == ".mp4"  # encoders pick the container by it
        assert temporary.stat().st_mode & 0o077 == 0  # never readable to others, even half-written
        temporary.write_bytes(b"half a vid")
        raise RuntimeError("encoder died")
    assert target.read_bytes() == b"old video"
    assert [p.name for p in tmp_path.iterdir()] == ["episode.mp4"]
    with atomic_path(target, mode=0o640) as temporary:
        temporary.write_bytes(b"new video")
    assert target.read_bytes() == b"new video" and oct(target.stat().st_mode & 0o777) == oct(0o640)
    assert [p.name for p in tmp_path.iterdir()] == ["episode.mp4"]
