"""Bounded onnxruntime sessions for validated graphs, and the model the CEM planner plans with.

Sessions run on the CPU provider only, with the configured intra-op threads (not spinning
when idle), one inter-op thread, the ONNX (never the ORT flatbuffer) loader, and every
allocation drawn from one arena per process whose size is capped (`SessionLimits.arena_bytes`: a graph that asks for
more fails its call instead of taking the machine's memory). No custom-op library is
ever registered. A forward pass that runs longer than `SessionLimits.timeout_s` is stopped
by onnxruntime's terminate flag, set from a timer thread, and raises `ForwardTimeout`.

`OnnxWorldModel` is a `cw_server.planning.cem.PlanningModel`: `encode` runs encoder.onnx
on a batch of observations, `rollout` runs rollout.onnx once (or predictor.onnx once per
step) on the whole candidate batch, `planning_latent` flattens and slices, and
`terminal_cost` is cost.onnx or the planner's squared distance. The planner itself is
unchanged; torch tensors go in and come out, numpy arrays cross into onnxruntime.
"""
from __future__ import annotations

import hashlib
import threading
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from cw_server.model.checkpoint import MalformedCheckpoint
from cw_server.model.checkpoint.errors import ModelRunError
from cw_server.model.onnx.format import (
    COST,
    DEFAULT_LIMITS,
    ENCODER,
    PREDICTOR,
    ROLLOUT,
    OnnxConfig,
    OnnxLimits,
    read_archive,
)
from cw_server.model.onnx.validate import check_graph

PRECISIONS = ("float32",)  # rollout precisions this model kind plans at
_ARENA: dict[str, int] = {}  # the process's registered arena size (onnxruntime keeps one per process)


class OnnxRunError(ModelRunError):
    """A forward pass failed, returned the wrong shape, or returned NaN / infinity."""


class ForwardTimeout(OnnxRunError):
    """A forward pass ran past SessionLimits.timeout_s and was terminated."""


class ProbeFailed(MalformedCheckpoint):
    """Graphs that passed the static checks but that onnxruntime refuses, or whose trial run fails."""


@dataclass(frozen=True)
class SessionLimits:
    threads: int = 1  # intra-op threads of every session
    arena_bytes: int = 2 * 2**30  # all sessions of the process together
    timeout_s: float = 30.0  # one forward pass (a whole candidate batch)

    def __post_init__(self) -> None:
        if self.threads < 1 or self.arena_bytes < 2**20 or not self.timeout_s > 0:
            raise ValueError(f"session limits need threads >= 1, arena >= 1 MiB and a positive timeout; got {self}")


def _register_arena(arena_bytes: int) -> None:
    """Register the capped CPU arena that every session of this process allocates from."""
    import onnxruntime as ort

    if "bytes" in _ARENA:
        if _ARENA["bytes"] != arena_bytes:
            raise ValueError(f"this process's onnxruntime arena is {_ARENA['bytes']} bytes; it cannot change to "
                             f"{arena_bytes}")
        return
    info = ort.OrtMemoryInfo("Cpu", ort.OrtAllocatorType.ORT_ARENA_ALLOCATOR, 0, ort.OrtMemType.DEFAULT)
    # max_mem, extend strategy (kSameAsRequested: no doubling past the cap), default chunk sizes
    ort.create_and_register_allocator(info, ort.OrtArenaCfg(arena_bytes, 1, -1, -1))
    _ARENA["bytes"] = arena_bytes


class Graph:
    """One validated graph in a bounded session; `run` enforces the timeout."""

    def __init__(self, member: str, data: bytes, limits: SessionLimits) -> None:
        import onnxruntime as ort

        _register_arena(limits.arena_bytes)
        options = ort.SessionOptions()
        options.intra_op_num_threads = limits.threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.log_severity_level = 4  # failures surface as exceptions, not stderr noise
        options.add_session_config_entry("session.use_env_allocators", "1")
        options.add_session_config_entry("session.load_model_format", "ONNX")
        # idle pool threads sleep instead of spinning: the job's simulator shares these cores
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.member, self.timeout_s = member, limits.timeout_s
        self.session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])

    def run(self, output: str, feeds: dict[str, np.ndarray]) -> np.ndarray:
        import onnxruntime as ort

        options = ort.RunOptions()
        timer = threading.Timer(self.timeout_s, lambda: setattr(options, "terminate", True))
        timer.daemon = True
        timer.start()
        try:
            result = self.session.run([output], feeds, options)[0]
        except Exception as error:  # noqa: BLE001 - onnxruntime raises its own exception types
            if options.terminate:
                raise ForwardTimeout(f"{self.member} ran longer than {self.timeout_s:g} s and was stopped") from None
            raise OnnxRunError(f"{self.member} failed: {str(error)[:300]}") from None
        finally:
            timer.cancel()
        if not isinstance(result, np.ndarray) or result.dtype != np.float32:
            raise OnnxRunError(f"{self.member} returned {type(result).__name__} "
                               f"{getattr(result, 'dtype', '')}, not a float32 array")
        if not np.isfinite(result).all():
            raise OnnxRunError(f"{self.member} returned NaN or infinity")
        return result


class OnnxWorldModel:
    """A validated ONNX checkpoint as a PlanningModel (see the module docstring)."""

    def __init__(self, config: OnnxConfig, graphs: dict[str, bytes], limits: SessionLimits = SessionLimits()) -> None:
        self.config = config
        self.encoder = Graph(ENCODER, graphs[ENCODER], limits)
        self.stepwise = PREDICTOR in graphs
        self.dynamics = Graph(PREDICTOR if self.stepwise else ROLLOUT, graphs[PREDICTOR if self.stepwise else ROLLOUT],
                              limits)
        self.cost = Graph(COST, graphs[COST], limits) if COST in graphs else None

    def _shaped(self, member: str, array: np.ndarray, shape: tuple[int, ...]) -> torch.Tensor:
        if array.shape != shape:
            raise OnnxRunError(f"{member} returned shape {array.shape}; expected {shape}")
        return torch.from_numpy(array)

    def encode(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        feeds = {key: np.ascontiguousarray(obs[key].numpy(), dtype=dtype)
                 for key, (_, dtype) in self.config.observations.items()}
        batch = next(iter(feeds.values())).shape[0]
        return self._shaped(ENCODER, self.encoder.run("latent", feeds), (batch, *self.config.latent_shape))

    def rollout(self, z0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """z0 (B, *L), actions (B, H, A) -> predicted latents (B, H, *L)."""
        batch, horizon = int(actions.shape[0]), int(actions.shape[1])
        latent = np.ascontiguousarray(z0.float().numpy())
        steps = np.ascontiguousarray(actions.float().numpy())
        if not self.stepwise:
            out = self.dynamics.run("latents", {"latent": latent, "actions": steps})
            return self._shaped(ROLLOUT, out, (batch, horizon, *self.config.latent_shape))
        latents = []
        for step in range(horizon):
            feeds = {"latent": latent, "action": np.ascontiguousarray(steps[:, step])}
            latent = self.dynamics.run("next_latent", feeds)
            self._shaped(PREDICTOR, latent, (batch, *self.config.latent_shape))
            latents.append(latent)
        return torch.from_numpy(np.stack(latents, axis=1))

    def planning_latent(self, z: torch.Tensor) -> torch.Tensor:
        flat = z.reshape(z.shape[0], -1)
        window = self.config.planning_slice
        return flat if window is None else flat[:, window[0]:window[1]]

    def terminal_cost(self, predicted: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Cost (n, S) of predicted planning latents (n, S, P) against goals (n, 1, P)."""
        if self.cost is None:
            return ((predicted - goal) ** 2).sum(-1)
        n, samples, size = predicted.shape
        feeds = {"predicted": np.ascontiguousarray(predicted.reshape(n * samples, size).numpy()),
                 "goal": np.ascontiguousarray(goal.expand(n, samples, size).reshape(n * samples, size).numpy())}
        return self._shaped(COST, self.cost.run("cost", feeds), (n * samples,)).reshape(n, samples)

    def probe(self, batch: int = 2, horizon: int = 2) -> None:
        """One call of every graph on a small batch of zeros: the declared shapes must hold at run time."""
        from cw_client.shared.modalities import MODALITY_SPECS

        obs = {key: torch.zeros((batch, *MODALITY_SPECS[key].shape), dtype=getattr(torch, dtype))
               for key, (_, dtype) in self.config.observations.items()}
        z = self.encode(obs)
        final = self.rollout(z, torch.zeros(batch, horizon, self.config.action_dim))[:, -1]
        goal = self.planning_latent(z)[:, None]
        self.terminal_cost(self.planning_latent(final)[:, None], goal)


@dataclass(frozen=True)
class LoadedOnnx:
    """What `load_onnx_checkpoint` returns: the same attributes evaluation reads from a LoadedCheckpoint."""

    model: OnnxWorldModel
    config: OnnxConfig
    metadata: dict  # the whole config.json
    sha256: str  # of the archive bytes
    graph_sha256: dict[str, str]  # member name -> sha256 of its bytes: the model's content identity

    @property
    def task(self) -> str | None:
        return self.config.task

    @property
    def rollout_precisions(self) -> tuple[str, ...]:
        return PRECISIONS


def load_onnx_checkpoint(path, *, limits: OnnxLimits = DEFAULT_LIMITS, session: SessionLimits = SessionLimits(),
                         expected_sha256: str | None = None, probe: bool = False) -> LoadedOnnx:
    """Read, validate (every graph, before any session exists), then load the ONNX checkpoint at PATH.
    PROBE runs every graph once on zeros, as the submission validator does."""
    config, members, digest = read_archive(path, limits, expected_sha256=expected_sha256)
    graphs = {name: data for name, data in members.items() if name.endswith(".onnx")}
    for name, data in graphs.items():
        check_graph(name, data, config, limits)
    _register_arena(session.arena_bytes)
    try:
        model = OnnxWorldModel(config, graphs, session)
    except Exception as error:  # noqa: BLE001 - onnxruntime's own exception types
        raise ProbeFailed(f"onnxruntime refuses the graphs: {str(error)[:300]}") from None
    if probe:
        try:
            model.probe()
        except OnnxRunError as error:
            raise ProbeFailed(f"a trial run on zeros failed: {error}") from None
    return LoadedOnnx(model=model, config=config, metadata=config.manifest, sha256=digest,
                      graph_sha256={name: hashlib.sha256(data).hexdigest() for name, data in sorted(graphs.items())})
