"""One simulator set and one loaded model playing units of one evaluation spec.

Every backend plays units with this class (in the job's process, or inside a Ray actor),
so a unit gets the same records wherever it runs: the same `envs` lockstep environments,
a planner seeded with the unit's seed, and each pair's stream seeded from its index
(cw_server.eval.runner). Torch runs `spec.threads` threads while a unit plays.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import cast

from cw_server.env import make_env
from cw_server.eval.records import wire_record
from cw_server.eval.runner import run_pairs_parallel
from cw_server.eval.spec import EvaluationSpec
from cw_server.model.kinds import load_world_model
from cw_server.planning.cem import CEMConfig, CEMPlanner, PlanningModel


class ChunkPlayer:
    def __init__(self, loaded, spec: EvaluationSpec) -> None:
        """`loaded`: what cw_server.model.kinds.load_world_model returns (either kind)."""
        self.model, self.spec = cast(PlanningModel, loaded.model), spec  # both kinds' models are one
        self.units = spec.chunks()
        self.wire = spec.wire_indices()
        total = sum(len(pairs) for _, pairs in self.units)
        modalities = loaded.model.config.modalities
        self.envs = [make_env(spec.task, modalities=modalities) for _ in range(min(spec.envs, total))]

    def play(self, unit: int) -> list[dict]:
        """The wire records of unit `unit` (spec.chunks()[unit]), in its pair order."""
        seed, pairs = self.units[unit]
        planner = CEMPlanner(self.model, CEMConfig(seed=seed, rollout_precision=self.spec.rollout_precision))
        played = run_pairs_parallel(self.envs, planner, pairs, threads=self.spec.threads)
        return [wire_record(r, seed=seed, pair=self.wire[p.index]) for r, p in zip(played, pairs, strict=True)]

    def close(self) -> None:
        for env in self.envs:
            env.close()


def load_shipped(archive: bytes, sha256: str, *, threads: int = 1):
    """A checkpoint shipped as archive bytes (Work.archive): written to a private
    temporary file and loaded by its kind with the full checks, refused unless its sha256 is
    `sha256`; THREADS sizes an ONNX model's sessions."""
    with tempfile.TemporaryDirectory(prefix="cw-shipped-") as tmp:
        path = Path(tmp) / "checkpoint.tar"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(archive)
        return load_world_model(path, threads=threads, expected_sha256=sha256)
