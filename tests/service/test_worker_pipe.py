"""The way back from a worker (cw_server/service/worker_pipe.py): every reply frame arrives as
exactly the bytes `protocol.pack` makes of it, inline or through the shared region, and a
reply's frame is pinned to the bytes the codec made before issue 21 (the wire is unchanged).
"""
from __future__ import annotations

import hashlib
import socket
import threading

import numpy as np
import pytest

from cw_client.shared.protocol import FramePacker, pack, reply_ok, request, unpack
from cw_server.service.worker_pipe import SHARED_BYTES, ReplyReader, ReplySender
from tests.service.wire import Raw

SHAPES = {"wrist": ((256, 256, 3), "|u1"), "front": ((256, 256, 3), "|u1"), "pointcloud": ((1024, 6), "<f4"),
          "tactile_depth_right": ((320, 240), "<f4"), "tactile_rgb_right": ((320, 240, 3), "|u1"),
          "tactile_force_field_right": ((10, 14, 3), "<f4"), "tactile_depth_left": ((320, 240), "<f4"),
          "tactile_rgb_left": ((320, 240, 3), "|u1"), "tactile_force_field_left": ((10, 14, 3), "<f4")}
PC_FF = ("pointcloud", "tactile_force_field_right")
# sha256 of the frames below as protocol.pack made them before issue 21 (commit 08a8a64)
PINNED = {PC_FF: (26552, "d3e8c7d7188899f64b1fbd55b4b350a7e1275b9b7b8ebbc6c650bc64d5079877"),
          tuple(SHAPES): (1496992, "0ab8b4d7461f0c4f90908b6a4f692253ecbedb2c3ebea9607df65813b4695331")}


def pattern(shape: tuple[int, ...], dtype: str, salt: int) -> np.ndarray:
    """A fixed array (integer arithmetic, no random generator whose stream could change)."""
    n = int(np.prod(shape))
    ramp = (np.arange(n, dtype=np.uint64) * np.uint64(2654435761) + np.uint64(salt)) % np.uint64(1 << 20)
    if dtype == "|u1":
        return (ramp % np.uint64(256)).astype(np.uint8).reshape(shape)
    return (ramp.astype(np.float64) / 4096.0 - 128.0).astype(np.float32).reshape(shape)


def step_reply(keys: tuple[str, ...]) -> dict:
    """A fixed `step` reply with these observation keys."""
    obs = {key: pattern(*SHAPES[key], salt) for salt, key in enumerate(keys)}
    body = {"obs": obs, "t": 7, "done": False, "success": False, "truncated": False,
            "errors": {"object_position_m": 0.0123, "object_orientation_deg": 4.5, "ee_position_m": 0.031,
                       "ee_orientation_deg": 12.25}, "sim_fault": None}
    return reply_ok("0123456789abcdef-42", body)


@pytest.mark.parametrize("keys", list(PINNED), ids=["pointcloud+force_field", "all_six"])
def test_a_step_reply_packs_to_the_bytes_pinned_before_issue_21(keys):
    size, digest = PINNED[keys]
    frame = pack(step_reply(keys))
    assert (len(frame), hashlib.sha256(frame).hexdigest()) == (size, digest)
    assert bytes(FramePacker().view(step_reply(keys))) == frame


def test_the_frame_packer_reuses_its_buffer_and_packs_what_pack_packs():
    packer = FramePacker()
    values = [step_reply(tuple(SHAPES)), {"a": 1}, step_reply(PC_FF), [], None, {"x": np.zeros((0, 3), "<f4")},
              {"big": np.arange(300_000, dtype="<i8"), "s": "ü", "f": 1.5, "n": -7, "b": b"\x00\xff"}]
    for value in values:
        assert bytes(packer.view(value)) == pack(value)
    stale = packer.view({"a": 1})
    packer.view({"b": 2})
    with pytest.raises(ValueError):
        stale.tobytes()  # released by the next view: a stale frame cannot be read by mistake


class Pipe:
    """Both ends over a socket pair, as a Worker and its process hold them; the sender runs in a
    thread, since a frame sent inline can be larger than the socket's buffer."""

    def __init__(self, *, shared: bool) -> None:
        self.ours, self.theirs = socket.socketpair()
        self.reader = ReplyReader(self.ours.fileno())
        self.sender = ReplySender(self.theirs.fileno(), shared=shared)

    def round_trip(self, header: dict, reply: dict | None) -> tuple[dict, bytes] | None:
        failures: list[BaseException] = []

        def send() -> None:
            try:
                self.sender.send(header, reply)
            except BaseException as error:  # noqa: BLE001 - re-raised below
                failures.append(error)

        thread = threading.Thread(target=send)
        thread.start()
        received = self.reader.receive()
        thread.join(30)
        assert not failures, failures
        return received

    def close(self) -> None:
        for end in (self.reader, self.sender, self.ours, self.theirs):
            end.close()


SIZES = [0, 100, SHARED_BYTES - 200, SHARED_BYTES, 26_552, 1_496_992, 3_000_000, 200_000, 5_000_000, 70_000]


def reply_of(size: int, request_id: int) -> dict:
    """A reply whose frame is about `size` bytes (its data is the id, so frames differ)."""
    return reply_ok(request_id, {"obs": {"x": np.full(max(0, size - 80), request_id % 251, np.uint8)}, "t": request_id})


@pytest.mark.parametrize("shared", [True, False], ids=["shared_region", "inline"])
def test_every_frame_arrives_exactly_as_packed_with_its_header(shared):
    pipe = Pipe(shared=shared)
    try:
        assert pipe.round_trip({"ready": True}, None) == ({"ready": True}, b"")
        kept = []
        for number, size in enumerate(SIZES, start=1):
            reply = reply_of(size, number)
            header = {"ok": True, "t": number, "done": False}
            got_header, frame = pipe.round_trip(header, reply)
            assert got_header == header
            assert isinstance(frame, bytes) and frame == pack(reply)
            kept.append((frame, pack(reply)))
        for frame, expected in kept:  # a frame read from the region is a copy: later replies leave it alone
            assert frame == expected
        if shared:  # the region grew twice (1.5 MB, then 5 MB) and large frames never went inline
            assert pipe.reader.region is not None and len(pipe.reader.region) >= 5_000_000
        else:
            assert pipe.reader.region is None
    finally:
        pipe.close()


def test_a_worker_that_dies_mid_message_reads_as_gone():
    pipe = Pipe(shared=True)
    try:
        pipe.theirs.sendall(b"\x00\x00\x00\x10\x00")  # half a prefix, then the end
        pipe.theirs.close()
        pipe.sender.close()
        assert pipe.reader.receive() is None
    finally:
        pipe.reader.close()
        pipe.ours.close()


def test_a_closed_worker_reads_as_gone():
    pipe = Pipe(shared=False)
    try:
        pipe.sender.close()
        pipe.theirs.close()
        assert pipe.reader.receive() is None
    finally:
        pipe.reader.close()
        pipe.ours.close()


def test_replies_through_a_live_server_are_the_bytes_the_in_process_episode_packs(live_server):
    """open, reset and two steps of all six observations (3 and 1.5 MB frames: the shared
    region) and of the default pair (26 kB: inline), against the same calls in this process."""
    from cw_server.eval.stream import StreamEpisode

    actions = [np.zeros(6, np.float32), np.asarray([0.1, -0.2, 0.3, 0.0, 0.05, -0.5], np.float32)]  # as Client sends
    for modalities in (list(PC_FF), list(SHAPES)):
        episode = StreamEpisode("insertion_usb", 48, 0, tuple(modalities))
        raw = Raw(live_server.address)
        try:
            raw.send_bytes(pack(request("open", {"task": "insertion_usb", "offset": 48, "pair": 0,
                                                 "modalities": modalities}, request_id="pipe-open")))
            session = unpack(raw.receive_frame(120_000))["body"]["session"]
            expected = [reply_ok("pipe-reset", episode.reset())]
            expected += [reply_ok(f"pipe-step-{i}", episode.step(a)) for i, a in enumerate(actions)]
            calls = [("reset", {}, "pipe-reset")] + [("step", {"action": a}, f"pipe-step-{i}")
                                                     for i, a in enumerate(actions)]
            for (op, body, request_id), reply in zip(calls, expected, strict=True):
                raw.send_bytes(pack(request(op, body, request_id=request_id, session=session)))
                frame = raw.receive_frame(120_000)
                assert frame == pack(reply), f"{op} {request_id} of {len(modalities)} observations"
            raw.send_bytes(pack(request("close", {}, request_id="pipe-close", session=session)))
            assert unpack(raw.receive_frame(120_000))["ok"] is True
        finally:
            raw.close()
            episode.close()
