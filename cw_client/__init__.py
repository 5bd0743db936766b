"""Thin ContactWorld client: the protocol v1 codec and `Client`, `RemoteEnv`, jobs, metrics,
observation specs, the canonical checkpoint archive and the `cw` command line.

Imports only numpy, pyzmq and msgpack, never torch or pybullet, so any policy process can
use it; the server imports the parts both sides share (codec, specs, metrics, archive).
"""
__version__ = "0.1.0"
