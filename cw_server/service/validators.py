"""Checkpoint validation in killable processes, fair across clients.

Validating a checkpoint runs the submitter's graphs (an ONNX model's trial run), and
onnxruntime's own terminate flag is only read between nodes, so one slow node can outlast
any timeout it sets. Each validation therefore runs in a validator process (workers.py)
that the server kills when the validation passes its wall-clock limit (`limit_s`); the
submit is then refused with the limit named. A process validates one checkpoint and is
replaced, so whatever a large model made it allocate goes with it (fresh processes are
started ahead, `size` of them, and get a validation only once their imports are done: the
limit measures the validation, not torch's import).

Waiting validations are queued per client and served round-robin, and a client has at most
one validation running while a process is free for the others: with `size` >= 2 one
client's slow (or many) validations never hold up another client's.
"""
from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Hashable, Iterator
from dataclasses import dataclass, field
from typing import Any

from cw_client.shared.errors import Internal, InvalidArgument, ProtocolError
from cw_client.shared.protocol import pack, reply_error
from cw_server.service.workers import Worker


@dataclass
class Validation:
    """One checkpoint to validate: `client` is whose turn it takes, `message` what the
    validator process is sent (its `id` names the reply), `context` the caller's."""

    client: Hashable
    message: dict
    context: Any
    started: float = field(default=0.0)


Answer = Callable[[Validation, bool, bytes], None]  # (validation, ok, the reply frame)


class ValidatorPool:
    """`size` validator processes; `answer` hears each validation's verdict exactly once."""

    def __init__(self, size: int, limit_s: float, answer: Answer) -> None:
        self.size, self.limit_s, self.answer = size, limit_s, answer
        self.idle: list[Worker] = []
        self.running: dict[Worker, Validation] = {}
        self.retired: list[Worker] = []
        self.queues: dict[Hashable, deque[Validation]] = {}  # insertion order is the round-robin order

    def start(self) -> None:
        self.idle = [Worker("validator") for _ in range(self.size)]

    def workers(self) -> list[Worker]:
        """The processes whose pipes the server loop polls."""
        return self.idle + list(self.running)

    def owns(self, worker: Worker) -> bool:
        return worker in self.running or worker in self.idle

    def validations(self) -> Iterator[Validation]:
        """Every validation waiting or running."""
        yield from self.running.values()
        for queue in self.queues.values():
            yield from queue

    def submit(self, validation: Validation) -> None:
        self.queues.setdefault(validation.client, deque()).append(validation)
        self._dispatch()

    def on_worker(self, worker: Worker) -> None:
        """The worker said it is ready, answered its validation, or died."""
        received = worker.receive()
        if received is not None and received[0].get("ready"):
            self._dispatch()
            return
        validation = self.running.pop(worker, None)
        if worker in self.idle:  # died before it was given anything
            self.idle.remove(worker)
        self._replace(worker)
        if validation is not None:
            if received is None:
                self._refuse(validation, Internal("the checkpoint validator died (out of memory?); submit again"))
            else:
                self.answer(validation, bool(received[0].get("ok")), received[1])
        self._dispatch()

    def tick(self) -> None:
        """Kill validations past the limit; reap retired processes (called a few times a second)."""
        now = time.monotonic()
        for worker, validation in list(self.running.items()):
            if now - validation.started > self.limit_s:
                del self.running[worker]
                worker.process.kill()
                self._replace(worker)
                self._refuse(validation, InvalidArgument(
                    f"ValidationTimeout: validating the checkpoint took longer than the server's {self.limit_s:g} s "
                    "limit (validate_timeout_s) and was stopped"))
        self.retired = [worker for worker in self.retired if not worker.finished()]
        self._dispatch()

    def _replace(self, worker: Worker) -> None:
        """Retire a used (or dead) process and start a fresh one in its place."""
        worker.retire()
        self.retired.append(worker)
        self.idle.append(Worker("validator"))

    def _refuse(self, validation: Validation, error: ProtocolError) -> None:
        self.answer(validation, False, pack(reply_error(validation.message["id"], error.to_wire())))

    def _dispatch(self) -> None:
        """Give ready idle processes the next validations, a client at a time, in turn."""
        busy = {validation.client for validation in self.running.values()}
        for worker in [w for w in self.idle if w.ready]:
            client = next((c for c in self.queues if c not in busy), None)
            if client is None:
                return
            queue = self.queues.pop(client)
            validation = queue.popleft()
            if queue:
                self.queues[client] = queue  # to the back of the turn order
            self.idle.remove(worker)
            validation.started = time.monotonic()
            self.running[worker] = validation
            busy.add(client)
            worker.send(validation.message)

    def stop(self) -> None:
        for worker in self.workers():
            worker.stop(timeout_s=0.5)
        for worker in self.retired:
            worker.finished(grace_s=0.0)
