"""The reply cache is bounded in bytes, over real sockets: with a budget of about three
observation replies, a session's oldest replies are dropped by size (long before the count
limit of 16) while its newest stays, so a retry of the last step is still answered from the
cache and never advances the simulation, and a retry of an evicted one is REPLY_EVICTED."""
from __future__ import annotations

import numpy as np
import pytest

from cw_client.shared.modalities import POINTCLOUD
from tests.live_server import LiveServer
from tests.service.wire import Episode

BUDGET = 100_000  # bytes; a point-cloud step reply is about 25 kB (1024 x 6 float32)


@pytest.fixture(scope="module")
def small_cache_server(tmp_path_factory):
    server = LiveServer(tmp_path_factory.mktemp("state"), "--reply-cache-bytes", str(BUDGET)).start()
    yield server
    server.stop()


def test_old_replies_go_by_size_and_the_newest_stays(small_cache_server):
    episode = Episode(small_cache_server.address, modalities=[POINTCLOUD])
    try:
        episode.reset()
        zero = np.zeros(6, dtype=np.float32)
        replies = []
        for k in range(8):  # 8 x 25 kB: twice the budget, half the count limit
            reply = episode.call("step", {"action": zero}, request_id=f"step-{k}")
            assert reply["ok"]
            replies.append(reply["body"])
        assert [r["t"] for r in replies] == list(range(1, 9))
        # The newest reply is kept: its retry is the cached answer, t does not move.
        again = episode.call("step", {"action": zero}, request_id="step-7")
        assert again["body"]["t"] == 8 and episode.server_t() == 8
        np.testing.assert_array_equal(again["body"]["obs"][POINTCLOUD], replies[-1]["obs"][POINTCLOUD])
        # The oldest was evicted by size: its retry is refused, not run a second time.
        evicted = episode.call("step", {"action": zero}, request_id="step-0")
        assert evicted["error"]["code"] == "REPLY_EVICTED" and episode.server_t() == 8
    finally:
        episode.close()
