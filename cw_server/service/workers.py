"""Worker processes that do the slow work while the socket loop stays responsive.

A worker is a spawned process with a duplex pipe. It handles one request at a time and
answers each with a small header the server loop reads ({ok, done, t, closed}) and the
complete reply frame for the client, packed once, in the worker, with the protocol codec,
both in one message (worker_pipe.py: large frames through shared memory). Nothing is
pickled across the pipe: both directions carry msgpack frames of the wire format.
Spawning (not forking) keeps PyBullet and torch state out of the parent and lets a crashed
worker take down nothing but its own session.
"""
from __future__ import annotations

import multiprocessing
import os
import signal
import time
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection

import numpy as np

from cw_client.shared.errors import FailedPrecondition, Internal, InvalidArgument, NotFound, ProtocolError
from cw_client.shared.protocol import decode_values, pack, reply_error, reply_ok, unpack_frame
from cw_server.eval.backends.base import SINGLE_THREADED
from cw_server.service.limits import brief
from cw_server.service.worker_pipe import ReplyReader, ReplySender

_CONTEXT = multiprocessing.get_context("spawn")
# A session steps one simulation: thread pools in numpy's BLAS or open3d's OpenMP would only
# fight the other sessions for the cores. SINGLE_THREADED must be in the environment the
# child starts with, because the spawned interpreter imports numpy before any of our code runs.


class Worker:
    """The server's end of one worker process."""

    def __init__(self, handler: str) -> None:
        for name, value in SINGLE_THREADED.items():
            os.environ.setdefault(name, value)  # inherited by the spawned child
        parent, child = _CONTEXT.Pipe(duplex=True)
        self.process = _CONTEXT.Process(target=_worker_main, args=(child, handler), daemon=True)
        self.process.start()
        child.close()
        self.conn: Connection = parent
        self.replies = ReplyReader(parent.fileno())
        self.ready = False
        self.retired_at = 0.0

    def fileno(self) -> int:
        return self.conn.fileno()

    def send(self, message: dict) -> None:
        self.conn.send_bytes(pack(message))

    def receive(self) -> tuple[dict, bytes] | None:
        """(header, reply frame), the ready notice as ({"ready": True}, b""), or None when the
        worker has died (EOF on the pipe)."""
        received = self.replies.receive()
        if received is not None and received[0].get("ready"):
            self.ready = True
            return received[0], b""
        return received

    def retire(self) -> None:
        """Close the pipe without waiting: a worker exits on EOF. `finished()` reaps it later,
        so ending a session never blocks the server loop."""
        for end in (self.conn, self.replies):
            try:
                end.close()
            except OSError:
                pass
        self.retired_at = time.monotonic()

    def finished(self, grace_s: float = 5.0) -> bool:
        """True once a retired worker's process is gone (terminated after `grace_s`)."""
        if self.process.is_alive() and time.monotonic() - self.retired_at > grace_s:
            self.process.terminate()
        self.process.join(0)
        return not self.process.is_alive()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Retire and wait (shutdown only)."""
        self.retire()
        self.process.join(timeout_s)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout_s)


def _session_handler() -> Callable[[dict], tuple[dict, dict]]:
    """A practice session (`open`) or a scored run (`run_begin`): `cw_server.eval.stream`."""
    from pathlib import Path

    from cw_server.eval.stream import EpisodeOver, ResetRefused, ScoredRun, StreamEpisode
    from cw_server.sim.controller import ActionError

    played: list[StreamEpisode | ScoredRun] = []

    def handle(message: dict) -> tuple[dict, dict]:
        op, body = message["op"], message["body"]
        if op == "open":
            # a worker plays one session: `open` (or `run_begin`) is its first request, so the
            # new episode is played[0]
            episode = StreamEpisode(body["task"], body["offset"], body["pair"], tuple(body["modalities"]),
                                    seed=body["seed"], directory=Path(body["benchmark"]))
            played.append(episode)
            return {}, {"budget": episode.budget}
        if op == "run_begin":
            run = ScoredRun(body["task"], [tuple(p) for p in body["plan"]], tuple(body["modalities"]),
                            Path(body["folder"]), submission=body["submission"],
                            pairs_per_offset=body["pairs_per_offset"], store=Path(body["store"]), job=body["job"],
                            owner=body["owner"], directory=Path(body["benchmark"]))
            played.append(run)
            return {}, {"episodes": run.episodes}
        if not played:
            raise FailedPrecondition("the session is not open")
        current = played[0]
        try:
            if op == "reset":
                return {"t": 0, "done": False}, current.reset()
            if op == "step":
                result = current.step(wire_action(body["action"]))
                return {"t": result["t"], "done": result["done"],
                        "run_finished": bool(result.get("run_finished"))}, result
            if op == "close":
                return {"closed": True}, current.close()
        except ActionError as error:
            raise InvalidArgument(str(error)) from None
        except (EpisodeOver, ResetRefused) as error:
            raise FailedPrecondition(str(error)) from None
        raise NotFound(f"session workers do not handle {op!r}")

    return handle


def wire_action(value) -> np.ndarray:
    """A step's action as the protocol allows it: a list of numbers or a numeric array map
    (already decoded). Strings, bools and nested values are refused here, because numpy
    would happily parse "0.5" or True as numbers; shape and finiteness are checked later."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            raise InvalidArgument(f"action arrays must be numeric (i, u or f dtype); got {value.dtype.str}")
        return value
    if not isinstance(value, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise InvalidArgument(f"action must be a list of numbers or a numeric array; got {brief(value)}")
    return np.asarray(value, dtype=np.float64)


def check_checkpoint(path: str) -> dict:
    """The submission validator's verdict on the checkpoint archive at PATH: its facts
    {checkpoint_sha256, task, modalities, rollout_precisions}, or InvalidArgument naming
    the check that refused it ("UnsafeCheckpoint: ..."). The validator process and
    `cw-server validate` both call it, so a local check is the server's own."""
    from cw_server.model.checkpoint import CheckpointError
    from cw_server.model.kinds import load_world_model
    from cw_server.planning.precision import ROLLOUT_PRECISIONS

    try:
        loaded = load_world_model(path, validate_only=True)
    except CheckpointError as error:
        raise InvalidArgument(f"{type(error).__name__}: {error}") from None
    return {"checkpoint_sha256": loaded.sha256, "task": loaded.task, "modalities": list(loaded.config.modalities),
            "rollout_precisions": list(getattr(loaded, "rollout_precisions", ROLLOUT_PRECISIONS))}


def check_fit(checked: dict, task: str | None, rollout_precision: str) -> None:
    """InvalidArgument unless a checkpoint with these facts (`check_checkpoint`) may be
    scored on TASK (None: any) at ROLLOUT_PRECISION: `submit`'s last
    checks, after the validator's."""
    if task is not None and checked["task"] is not None and checked["task"] != task:
        raise InvalidArgument(f"the checkpoint was trained for task {checked['task']!r}, not {task!r}")
    if rollout_precision not in checked["rollout_precisions"]:
        raise InvalidArgument(f"this checkpoint plans at rollout precision {checked['rollout_precisions']}, "
                              f"not {rollout_precision!r}")


def _validator_handler() -> Callable[[dict], tuple[dict, dict]]:
    # torch, both loaders and onnxruntime, imported before the process says it is ready: the
    # validation's time limit (validators.py) then measures the validation alone
    import onnxruntime  # noqa: F401

    import cw_server.model.kinds  # noqa: F401
    import cw_server.model.onnx.runtime  # noqa: F401

    def handle(message: dict) -> tuple[dict, dict]:
        return {}, check_checkpoint(message["body"]["path"])

    return handle


HANDLERS = {"session": _session_handler, "validator": _validator_handler}


def _worker_main(conn: Connection, handler: str) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the server decides when workers stop
    handle = HANDLERS[handler]()
    replies = ReplySender(conn.fileno())
    replies.send({"ready": True})
    while True:
        try:
            frame = conn.recv_bytes()
        except (EOFError, OSError):
            return
        header: dict = {}
        request_id = None
        try:  # decoding is inside: a request the worker cannot read fails alone, the session lives on
            message = unpack_frame(frame)
            request_id = message["id"]
            message["body"] = decode_values(message["body"])
            header, body = handle(message)
            reply = reply_ok(request_id, body)
            header = {"ok": True, **header}
        except ProtocolError as error:
            reply = reply_error(request_id, error.to_wire())
            header = {"ok": False}
        except Exception as error:  # a bug or a simulator failure: report it, end the session
            traceback.print_exc()
            reply = reply_error(request_id, Internal(f"{type(error).__name__}: {error}").to_wire())
            header = {"ok": False, "closed": True}
        replies.send(header, reply)
        if header.get("closed"):
            return
