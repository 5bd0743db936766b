"""A benchmark pair played through a server session, with the Gymnasium call shape.

It mirrors `reset`/`step`/`close` of a Gymnasium environment without importing gymnasium,
so a policy written against the local environment runs remotely unchanged while this
package stays thin. The server keeps the episode (and scores it); the lease is renewed by
every step, so nothing here runs in the background.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from cw_client.client import Client
from cw_client.errors import ProtocolError


class RemoteEnv:
    """One session: `open` in the constructor, `close` returns the episode record.

    `action_spec` and `observation_spec` are the `action` / `observation` maps of the open
    reply ({shape, dtype, low, high}); `budget` is the pair's step budget."""

    def __init__(self, client: Client, task: str, offset: int, pair: int,
                 modalities: list[str] | tuple[str, ...] | None = None, seed: int = 0) -> None:
        self.client = client
        opened = client.open_session(task, offset, pair, modalities=modalities, seed=seed)
        self.session: str = opened["session"]
        self.task: str = opened["task"]
        self.offset: int = opened["offset"]
        self.pair: int = opened["pair"]
        self.seed = seed
        self.budget: int = opened["budget"]
        self.modalities: list[str] = list(opened["modalities"])
        self.action_spec: dict = opened["action"]
        self.observation_spec: dict = opened["observation"]
        self.idle_timeout_s: float = opened["idle_timeout_s"]
        self.record: dict | None = None
        self.closed = False

    @property
    def action_shape(self) -> tuple[int, ...]:
        return tuple(self.action_spec["shape"])

    def reset(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Put the pair's initial state in place; info carries `goal_obs`, `budget` and `t`."""
        body = self.client.reset(self.session)
        return body["obs"], {"goal_obs": body["goal_obs"], "budget": body["budget"], "t": body["t"]}

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """(obs, reward, terminated, truncated, info): reward 1.0 and terminated on success,
        truncated when the budget ran out without it; info has `t`, `errors`, `success`."""
        body = self.client.step(self.session, action)
        success = bool(body["success"])
        truncated = bool(body["done"]) and not success
        info = {"t": body["t"], "errors": body["errors"], "success": success}
        return body["obs"], 1.0 if success else 0.0, success, truncated, info

    def close(self) -> dict | None:
        """End the session and return its episode record (again on a second call); None
        when the session was never reset, so no episode was played."""
        if not self.closed:
            self.record = self.client.close_session(self.session)["record"]
            self.closed = True
        return self.record

    def __enter__(self) -> RemoteEnv:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if exc_type is None:
            self.close()
            return
        try:
            self.close()  # free the server's worker even though the episode failed
        except ProtocolError:
            pass  # the exception already in flight is the one worth seeing
