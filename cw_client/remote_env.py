"""A benchmark pair played through a server session, as a Gymnasium environment.

Where gymnasium is installed `RemoteEnv` is a `gymnasium.Env` with `gymnasium.spaces`, so
Gymnasium's wrappers and `gymnasium.utils.env_checker.check_env` run on it; where it is
not (the thin install: numpy, pyzmq, msgpack), it has the same methods over the stand-in
spaces of `cw_client.spaces`, so a policy written against the local environment runs
remotely unchanged either way. The server keeps the episode (and scores it); the lease is
renewed by every step, so nothing here runs in the background.

Constructing one sends nothing: the session opens on the first `connect()`, `reset()` or
read of a space (the spaces are the server's `open` reply; `gymnasium.make`'s env checker
reads them, so a made environment has its session open). `close()` ends the session and
leaves the server's episode record in `record`.

The step tuple means what it means locally (`cw_server.env.ContactWorldEnv`) and on the
wire (docs/protocol.md, `step`): `terminated` on success (reward 1.0), `truncated` when the
episode was cut off without success, by the pair's step budget (the benchmark's time
limit, as a local TimeLimit) or a simulator fault. `info` carries the local env's keys
that the reply holds: `t`, `errors`, `success`, and `sim_fault` when the simulator faulted
(locally only then), plus `object_pose`/`ee_pose` where a server sends them.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

from cw_client.client import Client
from cw_client.replies import ArraySpec, Observation, OpenReply
from cw_client.shared.errors import FailedPrecondition, InvalidArgument, ProtocolError
from cw_client.spaces import Box, Dict, box_from_spec, dict_from_spec

if TYPE_CHECKING:
    from gymnasium import Env, spaces
else:
    try:
        from gymnasium import Env
    except ImportError:  # the thin install: the same methods, without the base class
        Env = object

POSE_KEYS = ("object_pose", "ee_pose")  # the local info's poses, passed on where a reply holds them


class RemoteEnv(Env):
    """One practice session on pair PAIR of offset OFFSET of TASK.

    `seed` is the session's seed (the episode record's repetition index, docs/protocol.md
    `open`); it does not change the episode, which starts from the pair's stored state.
    With `owns_client` (as `gymnasium.make` builds it) `close` also closes CLIENT.
    `action_spec` and `observation_spec` are the `action` / `observation` maps of the open
    reply ({shape, dtype, low, high}), `action_space` / `observation_space` the same as
    spaces; `budget` is the pair's step budget."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, client: Client, task: str, offset: int, pair: int,
                 modalities: list[str] | tuple[str, ...] | None = None, seed: int = 0, *,
                 owns_client: bool = False) -> None:
        """Remember what to open; nothing is sent until the session is first needed."""
        self.client = client
        self.task = task
        self.offset = int(offset)
        self.pair = int(pair)
        self.seed = int(seed)
        self.owns_client = owns_client
        self._requested = None if modalities is None else list(modalities)
        self._opened: OpenReply | None = None
        self._spaces: tuple[Box | spaces.Box, Dict | spaces.Dict] | None = None
        self.record: dict | None = None  # the server's episode record, once closed (None: never reset)
        self.closed = False

    def connect(self) -> OpenReply:
        """Open the session and return the open reply (once: later calls, also after
        `close`, return the same reply, so the properties below stay readable). Raises
        FailedPrecondition when closed before it opened, and the server's errors (NotFound
        for an unknown task, InvalidArgument for a bad offset, pair or modality)."""
        if self._opened is not None:
            return self._opened
        if self.closed:
            raise FailedPrecondition("this RemoteEnv is closed; make a new one to play again")
        opened = self.client.open_session(self.task, self.offset, self.pair, modalities=self._requested,
                                          seed=self.seed)
        self._spaces = (box_from_spec(opened["action"]), dict_from_spec(opened["observation"]))
        self._opened = opened
        return opened

    @property
    def session(self) -> str:
        """The session token (opens the session if it is not open yet)."""
        return self.connect()["session"]

    @property
    def budget(self) -> int:
        """The pair's step budget: the episode is cut off after this many steps."""
        return self.connect()["budget"]

    @property
    def modalities(self) -> list[str]:
        """The observation keys the server sends, as the open reply lists them."""
        return list(self.connect()["modalities"])

    @property
    def idle_timeout_s(self) -> float:
        """Seconds without a request after which the server reaps the session."""
        return self.connect()["idle_timeout_s"]

    @property
    def action_spec(self) -> ArraySpec:
        """The action's {shape, dtype, low, high}, from the open reply."""
        return self.connect()["action"]

    @property
    def observation_spec(self) -> dict[str, ArraySpec]:
        """{key: {shape, dtype, low, high}} of the observation, from the open reply."""
        return self.connect()["observation"]

    # Read-only properties over Env's attributes: the server's open reply fixes the spaces.
    @property
    def action_space(self) -> Box | spaces.Box:  # type: ignore[override]
        """The action space (a `gymnasium.spaces.Box` where gymnasium is installed)."""
        self.connect()
        assert self._spaces is not None
        return self._spaces[0]

    @property
    def observation_space(self) -> Dict | spaces.Dict:  # type: ignore[override]
        """The observation space: a Dict of Boxes by observation key."""
        self.connect()
        assert self._spaces is not None
        return self._spaces[1]

    @property
    def action_shape(self) -> tuple[int, ...]:
        """The action's shape, e.g. (6,) or (7,)."""
        return tuple(self.action_spec["shape"])

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Observation, dict[str, Any]]:
        """Put the pair's initial state in place; info carries `goal_obs`, `budget` and `t`.

        The pair fixes the initial state and the goal, so OPTIONS must be empty
        (InvalidArgument before anything is sent). SEED seeds `np_random`, as in any
        Gymnasium environment; the episode draws nothing from it (the pair has no
        randomness) and the record's seed stays the session's."""
        if options:
            raise InvalidArgument(f"a benchmark pair's initial state and goal are the server's; reset takes no "
                                  f"options (got {sorted(options)})")
        if Env is not object:
            super().reset(seed=seed)
        body = self.client.reset(self.connect()["session"])
        return body["obs"], {"goal_obs": body["goal_obs"], "budget": body["budget"], "t": body["t"]}

    def step(self, action: Any) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        """(obs, reward, terminated, truncated, info), as the module docstring says."""
        if self._opened is None:
            raise FailedPrecondition("reset the environment before stepping it")
        body = self.client.step(self._opened["session"], action)
        success = bool(body["success"])
        info: dict[str, Any] = {"t": body["t"], "errors": body["errors"], "success": success}
        if body.get("sim_fault") is not None:
            info["sim_fault"] = body["sim_fault"]
        reply: dict[str, Any] = dict(body)
        info.update({key: reply[key] for key in POSE_KEYS if key in reply})
        return body["obs"], 1.0 if success else 0.0, success, bool(body["truncated"]), info

    def close(self) -> None:
        """End the session; the server's episode record is then `record` (None when the
        session was never reset, so no episode was played). Closing again does nothing."""
        if self.closed:
            return
        self.closed = True
        try:
            if self._opened is not None:
                self.record = self.client.close_session(self._opened["session"])["record"]
        finally:
            if self.owns_client:
                self.client.close()

    def __enter__(self) -> RemoteEnv:
        """The environment itself; leaving the `with` block closes it."""
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> Literal[False]:
        """Close the session; when the block raised, a failure to close is swallowed so the
        block's own exception is the one reported."""
        if exc_type is None:
            self.close()
            return False
        try:
            self.close()  # free the server's worker even though the episode failed
        except ProtocolError:
            pass  # the exception already in flight is the one worth seeing
        return False
