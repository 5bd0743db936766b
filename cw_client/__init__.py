"""Thin ContactWorld client: the protocol v1 codec and `Client`, `RemoteEnv`, jobs, metrics,
observation specs, the canonical checkpoint archive and the `cw` command line.

Imports only numpy, pyzmq and msgpack, never torch or pybullet, so any policy process can
use it. Two parts: `cw_client.shared` (the codec, specs, metrics, archive: what both sides
share, and all the server imports) and the client itself (`Client`, jobs, settings, keys,
`RemoteEnv`, the command line). This file holds only the version and imports nothing.
"""
__version__ = "0.1.0"
