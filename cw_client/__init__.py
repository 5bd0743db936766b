"""Thin ContactWorld client: observation specs now, the wire codec and server client later.

Imports only numpy, pyzmq and msgpack, never torch or pybullet, so any policy process can
use it.
"""
__version__ = "0.1.0"
