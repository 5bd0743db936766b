"""A benchmark pair played through a server session, in the shape of a Gymnasium environment.

`reset(seed=None, options=None)`, `step` returning (obs, reward, terminated, truncated,
info), `observation_space` / `action_space` (Box and Dict spaces of `cw_client.spaces`,
built from the open reply's spec) and `close`, without importing gymnasium, so a policy
written against the local environment runs remotely unchanged while this package stays
thin. The server keeps the episode (and scores it); the lease is renewed by every step,
so nothing here runs in the background.

The step tuple means what it means locally (`cw_server.env.ContactWorldEnv`): `terminated`
on success (reward 1.0), `truncated` when the episode stopped without it: the pair's step
budget ran out (the benchmark's time limit, as a local TimeLimit) or the simulator faulted.
`info` carries the local env's keys that the reply holds: `t`, `errors`, `success`, and
`sim_fault` when the simulator faulted (locally only then), plus `object_pose`/`ee_pose`
where a server sends them.
"""
from __future__ import annotations

from typing import Any

from cw_client.client import Client
from cw_client.errors import InvalidArgument, ProtocolError
from cw_client.replies import ArraySpec, Observation
from cw_client.spaces import Box, Dict

POSE_KEYS = ("object_pose", "ee_pose")  # the local info's poses, passed on where a reply holds them


class RemoteEnv:
    """One session: `open` in the constructor, `close` returns the episode record.

    `action_spec` and `observation_spec` are the `action` / `observation` maps of the open
    reply ({shape, dtype, low, high}), `action_space` / `observation_space` the same as
    spaces; `budget` is the pair's step budget."""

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
        self.action_spec: ArraySpec = opened["action"]
        self.observation_spec: dict[str, ArraySpec] = opened["observation"]
        self.action_space = Box.from_spec(self.action_spec)
        self.observation_space = Dict.from_spec(self.observation_spec)
        self.idle_timeout_s: float = opened["idle_timeout_s"]
        self.record: dict | None = None
        self.closed = False

    @property
    def action_shape(self) -> tuple[int, ...]:
        return tuple(self.action_spec["shape"])

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Observation, dict[str, Any]]:
        """Put the pair's initial state in place; info carries `goal_obs`, `budget` and `t`.

        The pair fixes the initial state and the goal, and the session's seed is fixed at
        `open`: SEED may only repeat it (or be None) and OPTIONS must be empty, else
        InvalidArgument before anything is sent (open another RemoteEnv to change them)."""
        if seed is not None and seed != self.seed:
            raise InvalidArgument(f"this session was opened with seed {self.seed}; reset cannot change it to "
                                  f"{seed} (open a new RemoteEnv with seed={seed})")
        if options:
            raise InvalidArgument(f"a benchmark pair's initial state and goal are the server's; reset takes no "
                                  f"options (got {sorted(options)})")
        body = self.client.reset(self.session)
        return body["obs"], {"goal_obs": body["goal_obs"], "budget": body["budget"], "t": body["t"]}

    def step(self, action: Any) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        """(obs, reward, terminated, truncated, info), as the module docstring says."""
        body = self.client.step(self.session, action)
        success = bool(body["success"])
        truncated = (bool(body["done"]) or bool(body["truncated"])) and not success
        info: dict[str, Any] = {"t": body["t"], "errors": body["errors"], "success": success}
        if body.get("sim_fault") is not None:
            info["sim_fault"] = body["sim_fault"]
        reply: dict[str, Any] = dict(body)
        info.update({key: reply[key] for key in POSE_KEYS if key in reply})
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
