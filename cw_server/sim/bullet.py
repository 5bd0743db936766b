"""PyBullet without its banners: the import and the DIRECT connection, with C output silenced.

pybullet's C code prints "pybullet build time: ..." when the module loads and "argv[0]="
on every connection, straight to file descriptor 1, past Python's sys.stdout. Every
command (cw-server, cw-train, and the session workers whose output is the server's)
would show them, so both happen here with descriptors 1 and 2 pointed at /dev/null.
`cw_server/__init__.py` imports this module first, so any later `import pybullet` finds
the module loaded and prints nothing.
"""
from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager


def _flush_c_stdio() -> None:
    """Flush C's stdio buffers (a banner still buffered would appear after the redirect ends)."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library to ask (not Linux/macOS): nothing buffered to lose
        pass


@contextmanager
def silenced_native_output() -> Iterator[None]:
    """Point descriptors 1 and 2 at /dev/null for the duration; Python's own streams are
    flushed first and the descriptors restored afterwards, also on error."""
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        _flush_c_stdio()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


with silenced_native_output():
    import pybullet

from pybullet_utils.bullet_client import BulletClient  # noqa: E402 - after the silenced import


def direct_client() -> BulletClient:
    """A headless (DIRECT) PyBullet client, connected without the "argv[0]=" line."""
    with silenced_native_output():
        return BulletClient(connection_mode=pybullet.DIRECT)
