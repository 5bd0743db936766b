"""RemoteEnv as a real `gymnasium.Env`: Gymnasium's own checker against a live server, the
`ContactWorldRemote/<task>-v0` ids, and a constructor (or `gymnasium.make`) that sends nothing
until the environment is used."""
from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from cw_client import gym_registration
from cw_client.client import Client
from cw_client.remote_env import RemoteEnv
from cw_client.shared.errors import FailedPrecondition
from tests.client.fake_server import FakeServer

TASK = "insertion_usb"
# check_env's only expected remarks: metres and newtons are unbounded by design (ModalitySpec).
UNBOUNDED = ("minimum value is -infinity", "maximum value is infinity")


def checked(env: gymnasium.Env, **options: bool) -> list[str]:
    """Run Gymnasium's env checker on ENV; the warnings it gave other than UNBOUNDED."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, **options)
    return [str(w.message) for w in caught if not any(text in str(w.message) for text in UNBOUNDED)]


def test_a_remote_env_is_a_gymnasium_env_that_passes_check_env(client):
    env = RemoteEnv(client, TASK, 12, 0, modalities=["pointcloud", "tactile_force_field_right"])
    try:
        assert isinstance(env, gymnasium.Env)
        assert isinstance(env.action_space, spaces.Box) and isinstance(env.observation_space, spaces.Dict)
        assert checked(env, skip_render_check=True) == []  # no spec to remake it in other render modes
    finally:
        env.close()


def test_every_task_has_a_remote_gymnasium_id():
    from cw_server.tasks.registry import TASKS

    assert set(gym_registration.TASK_IDS) == set(TASKS)  # the thin client's copy of the registry
    for task in TASKS:
        spec = gymnasium.spec(f"ContactWorldRemote/{task}-v0")
        assert spec.kwargs == {"task": task} and spec.entry_point == "cw_client.gym_registration:make_remote_env"


def test_a_made_remote_env_passes_check_env_with_its_spec(live_server):
    """Through `gymnasium.make` the checker also remakes the env from its spec and closes it twice."""
    env = gymnasium.make("cw_client.gym_registration:ContactWorldRemote/insertion_peg-v0",
                         address=live_server.address, offset=24, pair=3, modalities=["wrist"], timeout_s=60.0)
    try:
        remote = env.unwrapped
        assert isinstance(remote, RemoteEnv) and (remote.task, remote.offset, remote.pair) == ("insertion_peg", 24, 3)
        assert list(env.observation_space) == ["wrist"]
        assert checked(remote) == []
        obs, info = env.reset()
        obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
        assert info["t"] == 1 and not truncated
    finally:
        env.close()
    assert remote.record is not None and remote.record["steps"] == 1 and remote.record["pair"] == 3
    assert remote.client._socket is None  # the made env owned its Client and closed it


def test_constructing_sends_nothing_until_the_environment_is_used():
    with FakeServer() as server:
        client = Client(server.address, timeout_s=5.0)
        env = RemoteEnv(client, TASK, 12, 0)
        made = gymnasium.make("ContactWorldRemote/insertion_usb-v0", address=server.address,
                              disable_env_checker=True)  # the checker would read the spaces, which opens
        with pytest.raises(FailedPrecondition):
            env.step(np.zeros(6, np.float32))  # before reset: refused here, nothing sent
        made.close()
        env.close()  # never connected: nothing to close on the server
        client.ping()
        client.close()
        assert [request["op"] for request in server.requests] == ["ping"]
        assert env.record is None
        with pytest.raises(FailedPrecondition, match="closed"):
            env.reset()
