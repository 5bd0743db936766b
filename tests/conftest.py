"""Shared fixtures and helpers: small, seeded environments of the first task, a live server
and a client of it, and the replay of actions from a restored state."""
from __future__ import annotations

import numpy as np
import pytest

from cw_client.client import Client
from cw_client.shared.modalities import FINGERS, POINTCLOUD, tactile_depth_key, tactile_force_field_key, tactile_rgb_key
from cw_server import make_env

TASK = "insertion_usb"
TACTILE = tuple(k(f) for f in FINGERS for k in (tactile_depth_key, tactile_rgb_key, tactile_force_field_key))


@pytest.fixture
def tactile_env():
    env = make_env(TASK, modalities=TACTILE, seed=0)
    env.reset()
    yield env
    env.close()


@pytest.fixture
def pointcloud_env():
    env = make_env(TASK, modalities=(POINTCLOUD,), seed=0)
    env.reset()
    yield env
    env.close()


def hold(env, steps: int = 1) -> dict[str, np.ndarray]:
    """Step with zero actions; return the last observation."""
    obs = None
    for _ in range(steps):
        obs, *_ = env.step(np.zeros(env.action_space.shape))
    return obs


@pytest.fixture(scope="module")
def live_server(tmp_path_factory):
    """One real server per test module on a free loopback port (tests/live_server.py)."""
    from tests.live_server import LiveServer

    server = LiveServer(tmp_path_factory.mktemp("server_state"))
    server.start()
    yield server
    server.stop()


@pytest.fixture(scope="module")
def client(live_server):
    """A thin client of the module's live server (generous timeout: 2 busy cores)."""
    with Client(live_server.address, timeout_s=60.0) as client:
        yield client


def replay(env, state, actions, probe=None) -> tuple[np.ndarray, list]:
    """Restore STATE, then step ACTIONS: the state vector after every step and, with PROBE,
    `probe(env, obs)` after every step (what else a test compares between two replays)."""
    env.reset(options={"state": state})
    vectors, probed = [], []
    for action in actions:
        obs, *_ = env.step(action)
        vectors.append(env.get_state().to_vector())
        if probe is not None:
            probed.append(probe(env, obs))
    return np.array(vectors), probed
