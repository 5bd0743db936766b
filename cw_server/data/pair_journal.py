"""A pair build's journal: every finished candidate episode on disk, so a build stopped at
any moment resumes with the candidates still missing instead of starting the task again.

A task's build runs 100-400 candidate episodes (10-40 minutes on 2 cores); a session that
ends, a kill or a reboot used to lose all of it. Each candidate is a pure function of the
task, its split's draw and the simulation code, so a journalled one can stand in for a
rerun only while all three are unchanged: every entry records the build's fingerprint
(the source of the stages that decide a candidate, the robot and tactile assets, the
benchmark generation, the split's draw and the contact search's tries; the source is that
of the loaded modules of those stages, as code without its comments and docstrings, so a
module added beside them that the build never imports, such as a dataset exporter, or a
corrected docstring leaves a journal valid) and entries of
another fingerprint are ignored (and overwritten). Entries are npz files without pickles,
written atomically, one per candidate (`<folder>/<task>/<index>.npz`); a test split's
entries hold secret-derived states, so its folder is private (0700, files 0600) like the
split itself. The journal of a task is deleted once that task's pair file is written.
"""
from __future__ import annotations

import ast
import hashlib
import io
import json
import shutil
import sys
from pathlib import Path

import numpy as np

from cw_client.shared.atomic import atomic_write
from cw_server.data.pair_builder import CandidateEpisode, ContactSearch, PairCandidate, PairDraw
from cw_server.data.pairs import BENCHMARK_MAJOR

_PACKAGE = Path(__file__).resolve().parents[1]
# What a candidate episode depends on: the simulation, the tasks and their experts, the
# pair and reach code, the environment wrapper, and the assets the simulation loads.
_STAGES = ("cw_server.sim", "cw_server.tasks", "cw_server.data", "cw_server.env")
_ASSETS = ("robots", "tactile")
_ARRAYS = ("initial_state", "goal_state", "goal_object_pose", "goal_ee_pose", "actions")


def code_fingerprint() -> str:
    """sha256 over the loaded source of the stages that decide a candidate episode (this
    module imports the pair builder, so all of its dependencies are loaded) and the
    assets the simulation reads."""
    digest = hashlib.sha256(f"major={BENCHMARK_MAJOR}".encode())
    loaded = [getattr(module, "__file__", None) for name, module in list(sys.modules.items())
              if name.startswith(_STAGES)]
    sources = sorted(Path(file) for file in loaded if file)
    assets = _PACKAGE.parent / "assets"
    files = sources + sorted(p for name in _ASSETS for p in (assets / name).rglob("*") if p.is_file())
    for path in files:
        digest.update(str(path.relative_to(_PACKAGE.parent)).encode())
        digest.update(_code(path) if path.suffix == ".py" else path.read_bytes())
    return digest.hexdigest()


def _code(path: Path) -> bytes:
    """A Python source's code: its syntax tree without docstrings (comments never reach it)."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree).encode()


def _draw_identity(draw: PairDraw) -> str:
    """The split's draw, without its secret."""
    secret = "" if draw.secret is None else hashlib.sha256(draw.secret).hexdigest()
    return f"{draw.split}:{secret}"


class CandidateJournal:
    """The journalled candidates of one task's build."""

    def __init__(self, folder: Path, task_id: str, draw: PairDraw, contact_tries: int,
                 fingerprint: str | None = None) -> None:
        self.folder = Path(folder) / task_id
        self.private = not draw.public
        self.key = {"task": task_id, "draw": _draw_identity(draw), "contact_tries": contact_tries,
                    "code": fingerprint or code_fingerprint()}

    def load(self) -> dict[int, CandidateEpisode]:
        """The candidates journalled under this build's fingerprint; unreadable or foreign
        entries are skipped (they are rerun and overwritten)."""
        results: dict[int, CandidateEpisode] = {}
        for path in sorted(self.folder.glob("*.npz")) if self.folder.is_dir() else []:
            try:
                episode = self._read(path)
            except (OSError, ValueError, KeyError, json.JSONDecodeError):
                continue
            if episode is not None:
                results[episode.index] = episode
        return results

    def record(self, episode: CandidateEpisode) -> None:
        mode = 0o600 if self.private else 0o644
        self.folder.mkdir(parents=True, exist_ok=True)
        if self.private:
            self.folder.chmod(0o700)
            self.folder.parent.chmod(0o700)
        atomic_write(self.folder / f"{episode.index}.npz", _encode(episode, self.key), mode=mode)

    def discard(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
        if self.folder.parent.is_dir() and not any(self.folder.parent.iterdir()):
            self.folder.parent.rmdir()

    def _read(self, path: Path) -> CandidateEpisode | None:
        with np.load(path, allow_pickle=False) as stored:
            meta = json.loads(stored["meta"].tobytes())
            if meta["key"] != self.key:
                return None
            arrays = {name: stored[name] for name in stored.files if name != "meta"}
        return _decode(meta, arrays)


def _candidate_meta(candidate: PairCandidate) -> dict:
    return {"start": candidate.start, "solved_at_start": candidate.solved_at_start, "contact": candidate.contact}


def _encode(episode: CandidateEpisode, key: dict) -> bytes:
    arrays: dict[str, np.ndarray] = {}

    def put(prefix: str, candidate: PairCandidate) -> dict:
        for name in _ARRAYS:
            arrays[f"{prefix}_{name}"] = getattr(candidate, name)
        return _candidate_meta(candidate)

    meta = {"key": key, "index": episode.index, "seed": episode.seed, "completed": episode.completed,
            "steps": episode.steps,
            "pairs": {str(o): put(f"pair{o}", c) for o, c in episode.pairs.items()},
            "contact": {str(o): {"tried": s.tried, "reach_solved": s.reach_solved,
                                 "pair": None if s.pair is None else put(f"contact{o}", s.pair)}
                        for o, s in episode.contact.items()}}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds as its bool flag
    return buffer.getvalue()


def _decode(meta: dict, arrays: dict[str, np.ndarray]) -> CandidateEpisode:
    def get(prefix: str, fields: dict) -> PairCandidate:
        stored = {name: arrays[f"{prefix}_{name}"] for name in _ARRAYS}
        return PairCandidate(fields["start"], solved_at_start=fields["solved_at_start"], contact=fields["contact"],
                             **stored)

    pairs = {int(o): get(f"pair{o}", fields) for o, fields in meta["pairs"].items()}
    contact = {int(o): ContactSearch(None if s["pair"] is None else get(f"contact{o}", s["pair"]),
                                     s["tried"], s["reach_solved"])
               for o, s in meta["contact"].items()}
    return CandidateEpisode(meta["index"], meta["seed"], meta["completed"], meta["steps"], pairs, contact)
