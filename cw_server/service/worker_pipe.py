"""The way back from a worker process: each reply in one write, large frames through shared memory.

A worker (workers.py) answers every request with a small header the server loop reads
({ok, t, done, closed, ...}) and the complete reply frame for the client, packed once in the
worker with the protocol codec. Both travel in **one** message on the worker's socket (the
duplex pipe multiprocessing made, a Unix socket pair), so the loop, woken by its first
byte, reads the whole reply without blocking: sent as two messages, a loop that woke
between them (it does, on 2 busy cores, as soon as the first is written) blocked on the
second and was woken again, one more trip through the run queue per step.

A frame of `SHARED_BYTES` or more (observations: the six modalities make 1.5 MB a step)
does not go through the socket at all, whose buffer (about 200 kB) would make the worker
and the loop take turns many times per reply (a wake-up each). The worker writes it into a
shared memory region (a memfd, handed to the server over the socket with the first message
that needs it, and again whenever it has to grow) and the message says how long it is; the
loop copies it out before it sends the worker anything else, and a worker writes the region
only while it handles a request, so the one region is never read and written at once.
Where memfd_create is missing the frame travels inline, as do all smaller ones.

A message: the prefix `_PREFIX` (header bytes, inline frame bytes, shared frame bytes), the
header (msgpack), then the inline frame; a region's file descriptor rides on the prefix
(SCM_RIGHTS). The bytes of a frame are exactly `protocol.pack` of the reply, whichever
way it travels (tests/service/test_worker_pipe.py).
"""
from __future__ import annotations

import array
import mmap
import os
import socket
import struct

from cw_client.shared.protocol import FramePacker, pack, unpack

SHARED_BYTES = 64 * 1024  # frames this large go through the shared region
_PREFIX = struct.Struct("!III")  # header bytes, inline frame bytes, shared frame bytes


def _memfd_supported() -> bool:
    return hasattr(os, "memfd_create")


class ReplySender:
    """The worker's end: `send(header, reply)` for every answer, `send(header)` for notices."""

    def __init__(self, fd: int, *, shared: bool | None = None) -> None:
        self.sock = socket.socket(fileno=os.dup(fd))
        self.packer = FramePacker()
        self.shared = _memfd_supported() if shared is None else shared
        self.region: mmap.mmap | None = None

    def send(self, header: dict, reply: dict | None = None) -> None:
        head = pack(header)
        frame = self.packer.view(reply) if reply is not None else memoryview(b"")
        fds: list[int] = []
        inline, shared = frame, 0
        if self.shared and len(frame) >= SHARED_BYTES:
            fd = self._room(len(frame))
            if self.region is not None and len(self.region) >= len(frame):
                self.region[:len(frame)] = frame
                inline, shared = memoryview(b""), len(frame)
                fds = [] if fd is None else [fd]
        try:
            _send_all(self.sock, [_PREFIX.pack(len(head), len(inline), shared), head, inline], fds)
        finally:
            for fd in fds:
                os.close(fd)  # the message holds its own copy of the descriptor

    def _room(self, size: int) -> int | None:
        """A region of at least `size` bytes: the new region's descriptor when it had to be
        made (to go with the next message), None when the current one is large enough or
        none can be made (the frame then goes inline, and so do all later ones)."""
        if self.region is not None and len(self.region) >= size:
            return None
        capacity = max(size + size // 2, 4 * SHARED_BYTES)
        capacity = -(-capacity // mmap.PAGESIZE) * mmap.PAGESIZE
        try:
            fd = os.memfd_create("cw-reply", os.MFD_CLOEXEC)
            try:
                os.ftruncate(fd, capacity)
                region = mmap.mmap(fd, capacity)
            except OSError:
                os.close(fd)
                raise
        except OSError:
            self.shared = False
            return None
        if self.region is not None:
            self.region.close()
        self.region = region
        return fd

    def close(self) -> None:
        self.sock.close()
        if self.region is not None:
            self.region.close()


class ReplyReader:
    """The server's end: `receive()` after the worker's socket polled readable."""

    def __init__(self, fd: int) -> None:
        self.sock = socket.socket(fileno=os.dup(fd))
        self.region: mmap.mmap | None = None

    def receive(self) -> tuple[dict, bytes] | None:
        """(header, reply frame) of the next message; None at EOF (the worker has died, or
        closed its end) or on anything that is no message (a worker is ours: the same)."""
        try:
            prefix, fds, flags, _ = socket.recv_fds(self.sock, _PREFIX.size, 1)
            for fd in fds:
                self._map(fd)
            if not prefix or flags & socket.MSG_CTRUNC:
                return None
            if len(prefix) < _PREFIX.size:
                prefix += _read_exact(self.sock, _PREFIX.size - len(prefix))
            head_bytes, inline_bytes, shared_bytes = _PREFIX.unpack(prefix)
            header = unpack(_read_exact(self.sock, head_bytes))
            if shared_bytes:
                if self.region is None or shared_bytes > len(self.region):
                    return None
                return header, self.region[:shared_bytes]  # a copy: the worker reuses the region
            return header, _read_exact(self.sock, inline_bytes)
        except (EOFError, OSError, ValueError):
            return None

    def _map(self, fd: int) -> None:
        try:
            region = mmap.mmap(fd, 0, prot=mmap.PROT_READ)
        finally:
            os.close(fd)
        if self.region is not None:
            self.region.close()
        self.region = region

    def close(self) -> None:
        self.sock.close()
        if self.region is not None:
            self.region.close()
            self.region = None


def _send_all(sock: socket.socket, parts: list, fds: list[int]) -> None:
    """All of `parts` in one sendmsg (the rest after a partial send: a signal, a full buffer)."""
    ancillary = [(socket.SOL_SOCKET, socket.SCM_RIGHTS, array.array("i", fds))] if fds else []
    views = [memoryview(part).cast("B") for part in parts if len(part)]
    sent = sock.sendmsg(views, ancillary)
    for view in views:
        if sent >= len(view):
            sent -= len(view)
            continue
        sock.sendall(view[sent:])
        sent = 0


def _read_exact(sock: socket.socket, size: int) -> bytes:
    """`size` bytes from the socket; EOFError when it closes first."""
    if size == 0:
        return b""
    data = sock.recv(size, socket.MSG_WAITALL)
    if len(data) == size:
        return data
    parts, got = [data], len(data)
    while got < size:
        more = sock.recv(size - got, socket.MSG_WAITALL)
        if not more:
            raise EOFError("the worker closed its socket in the middle of a message")
        parts.append(more)
        got += len(more)
    return b"".join(parts)
