"""Fixtures shared by the simulation tests."""
from __future__ import annotations

import pytest

from cw_server import make_env


@pytest.fixture
def env():
    """A reset insertion_usb environment without observations (the plug in the grasp)."""
    env = make_env("insertion_usb", seed=0)
    env.reset()
    yield env
    env.close()
