"""CURVE keys for a client: the server's public key and the client's own key pair.

Keys are the files `cw-server keys new NAME` writes (ZeroMQ's certificate format,
zmq.auth): NAME.key holds the public key, NAME.key_secret both halves. A server key may
also be given as its 40-character z85 text.
"""
from __future__ import annotations

import os
from pathlib import Path

import zmq.auth

Z85_KEY_CHARS = 40


def server_public_key(value: str | bytes | os.PathLike) -> bytes:
    """The server's z85 public key from its text or from a .key / .key_secret file."""
    if isinstance(value, (str, bytes)) and len(value) == Z85_KEY_CHARS and not Path(os.fsdecode(value)).exists():
        return value.encode("ascii") if isinstance(value, str) else value
    public, _ = zmq.auth.load_certificate(os.fsdecode(value))
    return public


def client_key_pair(value: str | os.PathLike | tuple[bytes, bytes]) -> tuple[bytes, bytes]:
    """(public, secret) z85 keys from a NAME.key_secret file (or a ready pair)."""
    if isinstance(value, tuple):
        return value
    public, secret = zmq.auth.load_certificate(os.fspath(value))
    if secret is None:
        raise ValueError(f"{value} holds no secret key: pass the NAME.key_secret file")
    return public, secret


def make_curve_client(sock: zmq.Socket, server_key: bytes, pair: tuple[bytes, bytes]) -> None:
    """Socket options of a CURVE client (set before connect)."""
    sock.curve_serverkey = server_key
    sock.curve_publickey, sock.curve_secretkey = pair
